"""How evaluation episodes fail: each collision by what was hit and where the team stood.

Plays episodes like `dacoop eval` (same seeds) and, for every episode that ends in a
collision, counts what the colliding pursuers hit (obstacle or teammate), whether that
teammate had captured, how many pursuers had captured, and whether the pursuer was within
0.5 m of the evader. A pursuer that hit a teammate while it was wall-following a real
obstacle (its nearest obstacle point was a wall, not a captured teammate) is counted apart:
a captured teammate is an obstacle point at its centre, so along a wall, whose surface is
nearer, it never becomes the nearest point before the two touch.

It also counts where the colliding pursuers were, in squares of --cell metres: in arena (b)
most of them are in or beside the dead-end corner left of the wall o6. And it says how each
colliding pursuer chose its last heading: by the field, or by wall following with the side
chosen by its heading or by F_in (and whether that side was to the left, -x).

For every time-out it counts how many pursuers had captured, whether the ones still hunting
ended within 0.5 m of the evader (stuck beside a stopped evader, as the safety shield's
time-outs are) or farther, and whether the captured ones had left room for them on the
capture ring (below) at the end: an evader in a corner, with its first captor across the
diagonal, leaves none.

It breaks the outcomes down by where the spawn row began (the first pursuer's x, in
--spawn-bins equal bins): in arena (b) a row that starts beside the gap still ends in the
corner at the other end in most episodes.

It also says whether the team could fit where the evader stopped (at the first capture):
the pursuers still hunting end on the capture ring (0.3 m from the evader's centre), at
least 0.2 m from each other and from the pursuers already captured, and 0.1 m clear of
obstacles, each with --margin to spare (with none, a sliver of ring that only a robot
touching a wall and a teammate at once could take would count as room). Usage:

    python scripts/failures.py --policy default --arena training --pursuers 4 --episodes 100 --seed 1000
    python scripts/failures.py --policy default --arena validation --episodes 1000 --seed 1000 --plot docs/collisions-b.png
    python scripts/failures.py --controller modified-apf --pursuers 4 --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from dacoop import PursuitEnv
from dacoop.arguments import add_shared
from dacoop.control.controllers import add_controller_arguments, spec_from_args
from dacoop.control.endgame import ring_capacity
from dacoop.control.evaluate import episode_seed
from dacoop.learning.report import arena_map


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_controller_arguments(parser, "policy", "default: the learned policy given by --policy")
    add_shared(parser, "--arena", "--pursuers", "--episodes", "--seed", episodes=100, seed=1000)
    parser.add_argument("--margin", type=float, default=0.01,
                        help="room on the capture ring counts where a robot keeps this much (m) from obstacles "
                             "and the others beyond contact (default 0.01, the shield's)")
    parser.add_argument("--cell", type=float, default=0.25, help="side of the squares collisions are counted in (m)")
    parser.add_argument("--places", type=int, default=5, help="how many of the commonest squares to print")
    parser.add_argument("--spawn-bins", type=int, default=4, help="bins of the spawn row's start for the outcomes")
    parser.add_argument("--plot", metavar="PNG", help="also draw where the pursuers collided on the arena")
    args = parser.parse_args()
    spec = spec_from_args(args)
    controller = spec.build()
    env = PursuitEnv(args.arena, args.pursuers, mode="eval", action_space=spec.action_space())
    outcomes, hits, cramped, stuck, places, steering = (Counter() for _ in range(6))
    spots: dict[str, list[np.ndarray]] = {}
    starts, ends = [], []  # per episode: the row's start x; the outcome and the squares collided in
    for k in range(args.episodes):
        obs, _ = env.reset(seed=episode_seed(args.seed, k))
        starts.append(env.physics.positions[0, 0])
        room = None
        while True:
            before = env.snapshot()
            obs, _, terminated, truncated, info = controller.step(env, obs)
            if room is None and info["captured"].any():
                s = env.snapshot()
                room = ring_room(env, s.evader_position, s.pursuer_positions[s.captured], args.margin)
                cramped[room < env.n] += 1
            if terminated or truncated:
                break
        outcomes[info["outcome"]] += 1
        s = env.snapshot()
        ends.append((info["outcome"], {_square(s.pursuer_positions[i], args.cell) for i in np.flatnonzero(s.collided)}))
        if info["outcome"] == "timeout":
            hunting = s.pursuer_positions[~s.captured]
            near = (np.linalg.norm(hunting - s.evader_position, axis=1) < 0.5).all()
            closed = s.captured.any() and ring_room(env, s.evader_position, s.pursuer_positions[s.captured],
                                                    args.margin) < env.n
            stuck[(int(s.captured.sum()), "within 0.5 m of the evader" if near else "some farther",
                   "the ring closed to them" if closed else "room on the ring")] += 1
        if info["outcome"] != "collision":
            continue
        gaps = np.linalg.norm(s.pursuer_positions[:, None] - s.pursuer_positions[None], axis=2) + np.diag(
            np.full(env.n, np.inf))
        for i in np.flatnonzero(s.collided):
            hit_teammate = info["reward_terms"]["teammate"][i] < 0
            if hit_teammate:
                what = "a captured teammate" if s.captured[gaps[i].argmin()] else "an active teammate"
                if s.wall_following[i] and not _is_virtual(before.nearest_obstacle_points[i], before.virtual_obstacles):
                    what += " while wall-following a wall"
            else:
                what = "an obstacle"
            near = np.linalg.norm(s.pursuer_positions[i] - s.evader_position) < 0.5
            hits[(what, int(s.captured.sum()), "near the evader" if near else "away from it")] += 1
            places[_square(s.pursuer_positions[i], args.cell)] += 1
            spots.setdefault("hit a teammate" if hit_teammate else "hit an obstacle", []).append(s.pursuer_positions[i])
            steering[_steering(s, i)] += 1
    print(", ".join(f"{o} {n}" for o, n in outcomes.most_common()), f"in {args.episodes} episodes")
    print(f"the evader stopped where fewer than {env.n} pursuers fit on its capture ring in {cramped[True]} "
          f"of the {cramped[True] + cramped[False]} episodes with a capture")
    print("colliding pursuers, by what they hit, pursuers captured, and distance to the evader (0.5 m):")
    for (what, captured, where), n in sorted(hits.items(), key=lambda x: -x[1]):
        print(f"  {n:4d}  {what}, {captured} captured, {where}")
    print(f"where they collided, the {args.places} commonest {args.cell:g} m squares:")
    for (cx, cy), n in places.most_common(args.places):
        x0, y0 = cx * args.cell, cy * args.cell
        print(f"  {n:4d}  x {x0:.2f}-{x0 + args.cell:.2f} m, y {y0:.2f}-{y0 + args.cell:.2f} m")
    if places:
        _by_start(np.array(starts), ends, places.most_common(1)[0][0], args.cell, args.spawn_bins)
    print("colliding pursuers, by their last decision: " + ", ".join(f"{n} {how}" for how, n in steering.most_common()))
    print("time-outs, by pursuers captured, where the ones still hunting ended, and whether the captured "
          "ones had left them room on the capture ring:")
    for (captured, where, room), n in sorted(stuck.items(), key=lambda x: -x[1]):
        print(f"  {n:4d}  {captured} captured, {where}, {room}")
    if args.plot:
        title = (f"{spec.label}, arena {env.arena.name}, {env.n} pursuers\nwhere pursuers collided, in "
                 f"{outcomes['collision']} of {args.episodes} episodes (seed {args.seed})")
        arena_map(env.arena, {k: np.array(v) for k, v in sorted(spots.items())}, title, Path(args.plot))
        print(f"wrote {args.plot}")


def ring_room(env: PursuitEnv, evader: np.ndarray, captured: np.ndarray, margin_m: float,
              step_deg: float = 0.25) -> int:
    """How many pursuers fit around the stopped evader: the captured ones, and as many more as
    the free arcs of the capture ring hold, each keeping margin_m from obstacles and from the
    others beyond contact."""
    world, rewards = env.world, env.reward_params
    ring_m, gap_m = world.capture_distance_after_first_m, rewards.teammate_collision_distance_m + margin_m
    angles = np.radians(np.arange(0.0, 360.0, step_deg))
    ring = evader + ring_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    # (Signed: a ring point outside the arena or inside an obstacle is no room.)
    free = env.physics.nearest_obstacles(ring, signed=True)[1] >= rewards.collision_distance_m + margin_m
    for teammate in captured:
        free &= np.linalg.norm(ring - teammate, axis=1) >= gap_m
    return len(captured) + ring_capacity(free, 2.0 * np.arcsin(gap_m / (2.0 * ring_m)))


def _square(position: np.ndarray, cell_m: float) -> tuple[int, int]:
    return tuple(np.floor(position / cell_m).astype(int))


def _by_start(starts: np.ndarray, ends: list, top: tuple[int, int], cell_m: float, bins: int) -> None:
    """Outcomes by where the spawn row began, and how often a pursuer collided in the square top."""
    edges = np.linspace(starts.min(), starts.max(), bins + 1)
    which = np.clip(np.searchsorted(edges, starts, side="right") - 1, 0, bins - 1)
    x0, y0 = top[0] * cell_m, top[1] * cell_m
    print(f"by the spawn row's start (the first pursuer's x): success, collision, and a collision in the "
          f"commonest square (x {x0:.2f}-{x0 + cell_m:.2f} m, y {y0:.2f}-{y0 + cell_m:.2f} m):")
    for b in range(bins):
        mine = [end for end, w in zip(ends, which) if w == b]
        n = len(mine)
        if not n:
            continue
        success = sum(outcome == "success" for outcome, _ in mine)
        collision = sum(outcome == "collision" for outcome, _ in mine)
        there = sum(top in squares for _, squares in mine)
        print(f"  x {edges[b]:.2f}-{edges[b + 1]:.2f} m: {n:4d} episodes, success {100 * success / n:.1f} %, "
              f"collision {100 * collision / n:.1f} %, in that square {100 * there / n:.1f} %")


def _steering(s, i: int) -> str:
    """How pursuer i chose its last heading: the field, or wall following and what chose the side."""
    if not s.wall_following[i]:
        return "following the field"
    side = "F_in" if s.wall_follow_by_teammates[i] else "its heading"
    left = " (to the left)" if s.pursuer_headings[i][0] < -0.7 else ""
    return f"wall-following, side by {side}{left}"


def _is_virtual(point: np.ndarray, virtual_obstacles: np.ndarray) -> bool:
    return bool(len(virtual_obstacles)) and bool(np.isclose(virtual_obstacles, point).all(axis=1).any())


if __name__ == "__main__":
    main()
