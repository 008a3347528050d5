"""Environment steps per second: 3 pursuers, training arena, random actions, one process.

Prints the overall rate and what each part of a step costs, timed in isolation on the
states the run visited. Usage: python benchmarks/env_speed.py [--steps 20000] [--pursuers 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dacoop import PursuitEnv
from dacoop.arguments import add_shared
from dacoop.sim.arena import load_arena
from dacoop.sim.evader import evader_step
from dacoop.sim.forces import decide
from dacoop.sim.obstacle_points import arena_index
from dacoop.sim.params import N_ACTIONS, action_parameters


def per_call_us(fn, repeat: int) -> float:
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    add_shared(parser, "--pursuers", "--arena", pursuers=3)
    args = parser.parse_args()

    env = PursuitEnv(args.arena, n_pursuers=args.pursuers, mode="train")
    rng = np.random.default_rng(0)
    actions = rng.integers(0, N_ACTIONS, (args.steps, args.pursuers))
    env.reset(seed=0)
    episodes = 1
    start, start_cpu = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    print(f"arena {args.arena}, {args.pursuers} pursuers, {args.steps} steps, {episodes} episodes")
    # On a busy machine wall time includes waiting for a core; CPU time is what the step costs.
    print(f"per CPU second: {args.steps / cpu:.0f} steps ({cpu / args.steps * 1e6:.1f} us/step)")
    print(f"env_steps_per_s {args.steps / elapsed:.0f}  ({elapsed / args.steps * 1e6:.1f} us/step wall, incl. resets)")

    # Per-part costs, each timed on the state the run ended in.
    env.reset(seed=1)
    for a in actions[:50]:
        env.step(a)
    n = env.n
    phys = env.physics
    positions = phys.positions.copy()
    samples = arena_index(env.arena)
    (ex, ey), evader_m = positions[n].tolist(), samples.nearest(*positions[n].tolist())[2]
    evader_points = samples.k_nearest(ex, ey)
    snap = env.snapshot()
    zs = [complex(*p) for p in snap.pursuer_positions] + [complex(*snap.evader_position)]
    hs = [complex(*h) for h in snap.pursuer_headings]
    zo = [complex(*p) for p in snap.nearest_obstacle_points]
    etas, lams = action_parameters(actions[0])
    etas, lams = etas.tolist(), lams.tolist()
    velocities = np.zeros((n + 1, 2))
    pursuer_xy = positions[:n].tolist()
    parts = {
        "physics step (pymunk)": lambda: phys.step(velocities, 0.1),
        f"exact nearest points ({n + 1} pymunk queries, shield only)": lambda: phys.nearest_obstacles(positions),
        f"nearest sample points ({n} pursuers)": lambda: [samples.nearest(x, y) for x, y in pursuer_xy],
        "the evader's 10 nearest sample points": lambda: samples.k_nearest(ex, ey),
        "potential field + wall following": lambda: decide(zs[:n], hs, zs[n], zo, etas, lams, env.apf),
        "evader policy, 10-point average": lambda: evader_step(
            positions[n], env.evader_state, positions[:n], evader_points, env.evader_params, env.rng),
        "evader policy, nearest point only": lambda: evader_step(
            positions[n], env.evader_state, positions[:n], evader_points[:1], env.evader_params, env.rng),
        "snapshot (on demand only)": env.snapshot,
    }
    print(f"  (the evader is {evader_m:.2f} m from its nearest sample)")
    for name, fn in parts.items():
        print(f"  {name:<36} {per_call_us(fn, 5000):7.1f} us")
    # Every environment loads its arena once; the reachability check is most of that.
    print(f"arena_load_ms {per_call_us(lambda: load_arena(args.arena), 50) / 1e3:.2f}  (read, parse and check it)")


if __name__ == "__main__":
    main()
