"""The pursuit environment: N pursuers choose potential-field parameters, one evader escapes.

Array-based and seeded through one random generator, in the manner of Gymnasium's API but
multi-agent: one row per pursuer.

>>> env = PursuitEnv(arena="training", n_pursuers=3, mode="eval")
>>> obs, info = env.reset(seed=0)
>>> obs.shape
(3, 9)
>>> obs, rewards, terminated, truncated, info = env.step(np.zeros(3, dtype=int))

**Actions** (per pursuer, an int in 0..23). With ``action_space="dacoop"`` (the default),
action a selects the potential field's parameters ``eta = ETAS[a // 8]`` in {0, 0.15, 0.3}
and ``lambda = LAMBDAS[a % 8]`` in {0.03, 0.1, 0.25, 0.5, 0.75, 1, 2, 3}; the field and the
wall-following rule (``dacoop.sim.forces``) turn them into a heading. With
``action_space="dacoop-side"`` (issue 28; 72 actions) action a is the pair of action a % 24
and the wall-following side ``SIDES[a // 24]`` (the rule's, or the obstacle kept on the
pursuer's left or right: ``dacoop.sim.params.SIDES``). With
``action_space="heading"`` (the paper's D3QN baseline), action a turns the pursuer's heading
by ``2 pi a / 24`` counter-clockwise (action 0 keeps it), and the reward has the extra
approach term. The turn is relative because the observation is: it gives every bearing from
the pursuer's own heading and nothing of that heading in the arena's frame, so a network
that picked a heading in the arena's frame (as our first version did) could not know which
one leads to the evader. The spec does not say which frame the 24 headings are in.

**Observation** (float32, (N, 5 + 2 (N - 1))): see ``dacoop.sim.observation``; with
``observation="scan"`` (N, 22 + 2 (N - 1)), a range scan and the team size added.

**Reward** (per pursuer, float): the sum of the named terms of ``dacoop.sim.rewards``, each
reported in ``info["reward_terms"]``. A pursuer that has captured is done: it stops, acts as
an obstacle for the others, and gets reward 0 from then on (``info["active"]`` says which
pursuers acted in the step, ``info["newly_captured"]`` which ones finished in it).

**Start**: the arena's spawn rule (``Arena.spawn_positions``: pursuers in a row, the evader in
its region); every robot faces +y.

**Episode end**: ``terminated`` when every pursuer has captured (outcome "success") or, in
``mode="eval"``, at the first collision (outcome "collision"); ``truncated`` at step 1000
(outcome "timeout"). In ``mode="train"`` a pursuer that collides is penalised and sent back to
its spawn point, and the episode goes on. ``collisions=CollisionRules(...)``
(``dacoop.sim.params``) counts collisions as the authors' release does instead, for comparisons.

**External control**: ``step(actions, overrides={0: (1, 0), "evader": (0, 0)})`` drives the
named agents for this step along the given heading vectors (a zero vector stands still)
instead of their controllers; teleop and real robots use it. ``corrections={1: (0, 1)}``
replaces the named pursuers' headings from their actions (at full speed) and is not external
control: the safety shield (``dacoop.control.shield``) uses it, with ``lookahead()`` and
``obstacle_clearance()``. Overrides win over corrections.

**Obstacle points**: what the robots sense of walls and obstacles is the release's sampled
boundary (``dacoop.sim.obstacle_points``; spec section 1): a pursuer's nearest obstacle point (for
F_r, wall following and the observation) is its nearest sample point, and the evader's
repulsion is averaged over its 10 nearest. The walls themselves stay solid (``dacoop.sim.physics``):
contacts, collisions and ``obstacle_clearance()`` use the exact geometry.

Every step's details (forces, wall following, evader mode, ...) are in ``snapshot()``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from dacoop.sim.arena import Arena, load_arena
from dacoop.sim.evader import EvaderState, evader_step
from dacoop.sim.forces import Decision, as_result, decide, per_pursuer
from dacoop.sim.geometry import as_complex, as_planar, normalize
from dacoop.sim.lookahead import Lookahead
from dacoop.sim.observation import LAYOUTS, observation_size, observe_complex, with_scan
from dacoop.sim.obstacle_points import arena_index
from dacoop.sim.params import (
    ACTION_SPACES,
    ACTION_TABLE,
    N_ACTIONS,
    SIDE_SIGNS,
    ApfParams,
    CollisionRules,
    EvaderParams,
    RewardParams,
    WorldParams,
    action_count,
    check_actions,
    heading_table,
)
from dacoop.sim.physics import Contacts, Physics
from dacoop.sim.rewards import step_reward
from dacoop.sim.scan import RANGE_M, ScanGeometry, range_scan

MODES = ("train", "eval")
EVADER = "evader"
_UP = 1j
"""Every robot starts facing +y (headings are complex x + iy inside a step)."""
_TURNS = as_complex(heading_table()).tolist()
"""The heading action space's turns: action a rotates the heading by _TURNS[a]."""


def _turned(h: complex, a: int) -> complex:
    """Heading h after heading action a, of unit length (so rounding never changes its length)."""
    turned = h * _TURNS[a]
    return turned / abs(turned)


class Backend(Protocol):
    """What moves the robots under a PursuitEnv: ``dacoop.sim.physics.Physics`` (the pymunk
    arena) by default, or tracked real robots (``dacoop.robots.backend``)."""

    positions: np.ndarray
    """(N + 1, 2) the pursuers' centres, then the evader's, in metres."""

    def reset(self, pursuers: np.ndarray, evader: np.ndarray) -> None: ...

    def place(self, robot: int, position: np.ndarray) -> None: ...

    def step(self, velocities: np.ndarray, dt_s: float) -> Contacts:
        """Drive every robot at its (vx, vy) for dt_s; what touched what."""

    def nearest_obstacles(self, points: np.ndarray, signed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Nearest points of the exact geometry and their distances (for obstacle_clearance)."""


@dataclass(frozen=True)
class Snapshot:
    """Everything about the current state and the step that led to it, for viewers and logs.

    Arrays have one row per pursuer unless noted; forces are those of the decision just
    taken (zeros right after reset). Positions in metres, headings unit vectors.
    """

    step: int
    time_s: float
    outcome: str | None
    arena: Arena
    pursuer_positions: np.ndarray
    pursuer_headings: np.ndarray
    evader_position: np.ndarray
    evader_heading: np.ndarray
    F_a: np.ndarray
    F_r: np.ndarray
    F_in: np.ndarray
    F: np.ndarray
    wall_following: np.ndarray
    """(N,) bool: the pursuer took a wall-following direction."""
    wall_follow_by_teammates: np.ndarray
    """(N,) bool: of those, the ones whose side was chosen by F_in (|F_in| >= B) not by heading."""
    eta: np.ndarray
    lam: np.ndarray
    captured: np.ndarray
    collided: np.ndarray
    """(N,) bool: collided in the step just taken."""
    nearest_obstacle_points: np.ndarray
    """(N, 2) each pursuer's nearest obstacle point, virtual obstacles included."""
    virtual_obstacles: np.ndarray
    """(K, 2) centres of the pursuers that have captured."""
    evader_mode: str
    """"zigzag", "flee", "wall-follow", "slip", "frozen" (EvaderParams.freeze_m), "stopped" once
    captured, or "external"."""
    evader_force: np.ndarray
    capture_distance_m: float
    controlled: tuple
    """Agents driven by an external heading in the step just taken (pursuer indices, "evader")."""
    rewards: np.ndarray
    corrected: tuple = ()
    """Pursuers whose heading a safety shield replaced in the step just taken."""


class PursuitEnv:
    """The pursuit environment; see the module docstring for actions, observations and rewards."""

    def __init__(
        self,
        arena: str | Path | Arena = "training",
        n_pursuers: int | None = None,
        mode: str = "eval",
        action_space: str = "dacoop",
        observation: str = "paper",
        world: WorldParams = WorldParams(),
        apf: ApfParams = ApfParams(),
        evader: EvaderParams = EvaderParams(),
        reward: RewardParams = RewardParams(),
        collisions: CollisionRules = CollisionRules(),
        substeps: int = 1,
        backend: Backend | None = None,
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if action_space not in ACTION_SPACES:
            raise ValueError(f"action_space must be one of {ACTION_SPACES}, got {action_space!r}")
        if observation not in LAYOUTS:
            raise ValueError(f"observation must be one of {tuple(LAYOUTS)}, got {observation!r}")
        self.arena = load_arena(arena)
        self.n = self.arena.default_pursuers if n_pursuers is None else int(n_pursuers)
        self.arena.check_pursuers(self.n)
        self.mode, self.action_space, self.observation = mode, action_space, observation
        self.n_actions = action_count(action_space)
        self.world, self.apf, self.evader_params, self.reward_params = world, apf, evader, reward
        self.collisions = collisions
        self._approach_gain = reward.approach_gain_per_m if action_space == "heading" else 0.0
        # The backend moves the robots: the pymunk arena by default, or anything with the same
        # interface (positions, reset, place, step, and nearest_obstacles for obstacle_clearance),
        # e.g. tracked real robots, or the release's kinematics (physics.KinematicPhysics).
        self.physics = backend if backend is not None else Physics(self.arena, self.n, world.robot_radius_m, substeps)
        self._samples = arena_index(self.arena)
        self._scan = ScanGeometry.of(self.arena) if observation == "scan" else None
        self.observation_size = observation_size(self.n, observation)
        self.layout_version = LAYOUTS[observation].version
        self._rng = np.random.default_rng()
        self._full_speed = [world.pursuer_speed_mps] * self.n
        self._started = False

    # -- episode ---------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: Mapping | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode. options may give "pursuers" (N, 2) and "evader" (2,) start positions."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        pursuers, evader = self.arena.spawn_positions(self.n, self._rng)
        pursuers = np.array(options.get("pursuers", pursuers), dtype=float).reshape(self.n, 2)
        evader = np.array(options.get("evader", evader), dtype=float).reshape(2)
        self.spawn_points = pursuers.copy()
        self.physics.reset(pursuers, evader)
        n = self.n
        self.step_count = 0
        self.outcome: str | None = None
        self._hs = [_UP] * n
        self.evader_state = EvaderState.initial()
        self._captured = [False] * n
        self.captured = np.zeros(n, dtype=bool)
        self._any_captured = False
        self.collided = np.zeros(n, dtype=bool)
        self.rewards = np.zeros(n)
        self._set_decisions([Decision(0j, 0j, 0j, 0j, h, False, False) for h in self._hs])
        self._evader_mode, self._evader_force = "zigzag", (0.0, 0.0)
        self._controlled: tuple = ()
        self._corrected: tuple = ()
        self._sense()
        self._started = True
        return self._observe(), {"outcome": None, "step": 0}

    def _set_decisions(self, decisions: list[Decision], etas=None, lams=None) -> None:
        self._decisions = decisions
        self._etas = etas if etas is not None else [0.0] * self.n
        self._lams = lams if lams is not None else [0.0] * self.n

    def step(self, actions: np.ndarray, overrides: Mapping | None = None, corrections: Mapping | None = None):
        """Advance one step with one action index per pursuer; see the module docstring."""
        actions = np.asarray(actions)
        if actions.shape != (self.n,) or actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be {self.n} integers, got {actions!r}")
        listed = actions.tolist()
        check_actions(listed, self.n_actions)
        self._check_running()
        if self.action_space == "heading":
            hs = [_turned(h, a) for h, a in zip(self._hs, listed)]
            self._set_decisions([Decision(0j, 0j, 0j, h, h, False, False) for h in hs])
            return self._advance(hs, overrides, corrections)
        etas, lams = zip(*(ACTION_TABLE[a % N_ACTIONS] for a in listed))
        sides = [SIDE_SIGNS[a // N_ACTIONS] for a in listed] if self.action_space == "dacoop-side" else None
        return self._follow_field(etas, lams, overrides, corrections, sides)

    def step_parameters(self, eta: np.ndarray, lam: np.ndarray, overrides: Mapping | None = None):
        """Advance one step with explicit (eta, lambda) per pursuer (controllers outside the action table)."""
        if self.action_space != "dacoop":
            raise ValueError("step_parameters needs action_space='dacoop'")
        self._check_running()
        return self._follow_field(per_pursuer(eta, self.n), per_pursuer(lam, self.n), overrides)

    def _follow_field(self, etas, lams, overrides: Mapping | None, corrections: Mapping | None = None, sides=None):
        n, zs = self.n, self._zs
        decisions = decide(zs[:n], self._hs, zs[n], self._zo, etas, lams, self.apf, sides)
        self._set_decisions(decisions, etas, lams)
        return self._advance([d.heading for d in decisions], overrides, corrections)

    def _check_running(self) -> None:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.outcome is not None:
            raise RuntimeError(f"the episode has ended ({self.outcome}); call reset()")

    def _advance(self, hs: list[complex], overrides: Mapping | None, corrections: Mapping | None = None):
        # The step works on plain Python numbers (positions and headings as complex x + iy,
        # flags as bools) and builds arrays only for what it returns: for a handful of pursuers
        # one numpy call costs more than the arithmetic it would replace.
        world = self.world
        captured = self._captured
        active = [not done for done in captured]
        old_hs = self._hs
        self._corrected = ()
        if corrections:
            hs = self._apply_corrections(corrections, hs)
        if self._any_captured:
            hs = [old if done else h for h, old, done in zip(hs, old_hs, captured)]
            speeds = [0.0 if done else world.pursuer_speed_mps for done in captured]
        else:
            speeds = self._full_speed
        if self.collisions.episode_goes_on:
            # The pursuers that collided in the last step stand still in this one.
            speeds = [0.0 if hit else v for v, hit in zip(speeds, self.collided.tolist())]
        evader_velocity = self._evader_velocity()
        self._controlled = ()
        if overrides:
            hs, speeds, evader_velocity = self._apply_overrides(overrides, hs, speeds, evader_velocity)
        velocities = [(h.real * v, h.imag * v) for h, v in zip(hs, speeds)]
        velocities.append(evader_velocity)
        contacts = self.physics.step(velocities, world.dt_s)
        self._hs = hs
        self.step_count += 1

        old_distance = self._evader_distance
        capture_distance = self.capture_distance_m
        self._sense()
        newly = [on and d <= capture_distance for on, d in zip(active, self._evader_distance)]
        if any(newly):
            self._captured = [done or now for done, now in zip(captured, newly)]
            self.captured = np.array(self._captured)
            self._any_captured = True
            self._add_virtual_obstacles()
        reward = step_reward(
            active, newly, [(h.real, h.imag) for h in old_hs], [(h.real, h.imag) for h in hs],
            self._obstacle_distance, contacts.obstacle, self._teammate_distance, contacts.teammate,
            old_distance, self._evader_distance, self.reward_params, self._approach_gain,
        )
        self.rewards, self.collided = reward.total, reward.collided
        # (count_nonzero: a third of the cost of .any() on arrays this small)
        any_collided = np.count_nonzero(self.collided) > 0

        if all(self._captured):
            self.outcome = "success"
        elif any_collided and self.mode == "eval" and not self.collisions.episode_goes_on:
            self.outcome = "collision"
        elif self.step_count >= world.max_steps:
            self.outcome = "timeout"
        if any_collided and self.mode == "train":
            for i in np.flatnonzero(self.collided):
                self.physics.place(i, self.spawn_points[i])
            self._sense()
        info = {
            "outcome": self.outcome,
            "step": self.step_count,
            "active": np.array(active),
            "newly_captured": np.array(newly),
            "captured": self.captured,
            "collided": self.collided,
            "reward_terms": reward.terms,
        }
        terminated = self.outcome == "success" or self.outcome == "collision"
        truncated = self.outcome == "timeout"
        return self._observe(), self.rewards, terminated, truncated, info

    def _evader_velocity(self) -> list[float]:
        positions = self.physics.positions
        if self._any_captured:
            self._evader_mode, self._evader_force = "stopped", (0.0, 0.0)
            return [0.0, 0.0]
        velocity, self.evader_state, decision = evader_step(
            positions[self.n], self.evader_state, positions[: self.n], self._evader_points, self.evader_params, self._rng
        )
        self._evader_mode, self._evader_force = decision.mode, decision.force
        return velocity.tolist()

    def _apply_corrections(self, corrections: Mapping, hs: list[complex]) -> list[complex]:
        hs = list(hs)
        for i, direction in corrections.items():
            if not (isinstance(i, (int, np.integer)) and 0 <= i < self.n):
                raise ValueError(f"correction key must be a pursuer index 0..{self.n - 1}, got {i!r}")
            x, y = normalize(np.asarray(direction, dtype=float).reshape(2)).tolist()
            if x == 0.0 and y == 0.0:
                raise ValueError(f"correction of pursuer {i} must be a non-zero heading, got {direction!r}")
            hs[i] = complex(x, y)
        self._corrected = tuple(sorted(int(i) for i in corrections))
        return hs

    def _apply_overrides(self, overrides: Mapping, hs: list[complex], speeds: list[float], evader_velocity):
        hs, speeds = list(hs), list(speeds)
        for agent, direction in overrides.items():
            direction = np.asarray(direction, dtype=float).reshape(2)
            moving = bool(np.any(direction))
            if agent == EVADER:
                unit = normalize(direction)
                evader_velocity = (unit * self.evader_params.speed_mps).tolist()
                if moving:
                    self.evader_state = self.evader_state._replace(heading=(float(unit[0]), float(unit[1])))
                self._evader_mode = "external"
            elif isinstance(agent, (int, np.integer)) and 0 <= agent < self.n:
                if self._captured[agent]:
                    continue
                if moving:
                    x, y = normalize(direction).tolist()
                    hs[agent] = complex(x, y)
                speeds[agent] = self.world.pursuer_speed_mps if moving else 0.0
            else:
                raise ValueError(f"override key must be a pursuer index 0..{self.n - 1} or {EVADER!r}, got {agent!r}")
        self._controlled = tuple(overrides)
        return hs, speeds, evader_velocity

    # -- sensing ---------------------------------------------------------------------------

    @property
    def capture_distance_m(self) -> float:
        w = self.world
        return w.capture_distance_after_first_m if self._any_captured else w.capture_distance_m

    def _sense(self) -> None:
        """Nearest real obstacle points, and distances to the evader and between pursuers."""
        positions = self.physics.positions
        n = self.n
        # The release's obstacle points (spec section 1): each pursuer's nearest sample, and
        # the evader's 10 nearest (only its nearest when that is beyond the influence range,
        # where all ten repel with zero).
        samples = self._samples
        xy = positions.tolist()
        nearest = [samples.nearest(x, y) for x, y in xy]
        self._zo = [complex(px, py) for px, py, _ in nearest[:n]]
        self._obstacle_distance = [d for _, _, d in nearest[:n]]
        ex, ey, evader_m = nearest[n]
        # (A captured evader stands still: it needs none.)
        within = evader_m < self.evader_params.influence_m and not self._any_captured
        self._evader_points = samples.k_nearest(*xy[n]) if within else [(ex, ey)]
        self._zs = zs = as_complex(positions).tolist()
        z_evader = zs[n]
        self._evader_distance = [abs(z_evader - z) for z in zs[:n]]
        # inf on the diagonal: a pursuer is not its own teammate.
        pair = [[math.inf] * n for _ in range(n)]
        for i in range(n):
            for j in range(i + 1, n):
                pair[i][j] = pair[j][i] = abs(zs[i] - zs[j])
        self._pair_distance = pair
        if self.collisions.captured_passable and self._any_captured:
            pair = [[math.inf if done else d for d, done in zip(row, self._captured)] for row in pair]
        self._teammate_distance = [min(row) for row in pair]
        self._add_virtual_obstacles()

    def _add_virtual_obstacles(self) -> None:
        """Captured pursuers are obstacle points for the others (not for themselves): every step
        from the one they capture in on."""
        if not self._any_captured:
            return
        zs, zo, captured = self._zs, self._zo, self._captured
        for i, (row, real_m) in enumerate(zip(self._pair_distance, self._obstacle_distance)):
            # The nearest captured one (the lowest index among equals), if nearer than any wall.
            distance_m, j = min((d, j) for j, d in enumerate(row) if captured[j])
            if distance_m < real_m:
                zo[i] = zs[j]

    def _observe(self) -> np.ndarray:
        n, zs = self.n, self._zs
        obs = observe_complex(
            zs[:n], self._hs, zs[n], self._zo, self._any_captured,
            self.world.sensing_range_m, self.world.observation_scale_m,
        )
        if self._scan is None:
            return obs
        return with_scan(obs, range_scan(self._scan, np.array(zs[:n]), np.array(self._hs)), RANGE_M)

    def snapshot(self) -> Snapshot:
        """The current state and the last step's decisions (copies: safe to keep)."""
        positions = self.physics.positions
        n = self.n
        forces = as_result(self._decisions)
        return Snapshot(
            step=self.step_count,
            time_s=self.step_count * self.world.dt_s,
            outcome=self.outcome,
            arena=self.arena,
            pursuer_positions=positions[:n].copy(),
            pursuer_headings=as_planar(self._hs),
            evader_position=positions[n].copy(),
            evader_heading=np.array(self.evader_state.heading, dtype=float),
            F_a=forces.F_a, F_r=forces.F_r, F_in=forces.F_in, F=forces.F,
            wall_following=forces.wall_following,
            wall_follow_by_teammates=forces.by_teammates,
            eta=np.array(self._etas, dtype=float), lam=np.array(self._lams, dtype=float),
            captured=self.captured.copy(),
            collided=self.collided.copy(),
            nearest_obstacle_points=as_planar(self._zo),
            virtual_obstacles=positions[:n][self.captured].copy(),
            evader_mode=self._evader_mode,
            evader_force=np.array(self._evader_force, dtype=float),
            capture_distance_m=self.capture_distance_m,
            controlled=self._controlled,
            rewards=np.array(self.rewards),
            corrected=self._corrected,
        )

    def lookahead(self) -> Lookahead:
        """Where one step of each action would head each pursuer, from the current state (for
        ``dacoop.control.shield``; the heading space's turns, or the field's headings for every
        action's (eta, lambda), and side)."""
        n, zs = self.n, self._zs
        if self.action_space == "heading":
            headings = np.array([[_turned(h, a) for h in self._hs] for a in range(len(_TURNS))])
        else:
            choices = [(ACTION_TABLE[a % N_ACTIONS], SIDE_SIGNS[a // N_ACTIONS]) for a in range(self.n_actions)]
            headings = np.array([
                [d.heading for d in decide(zs[:n], self._hs, zs[n], self._zo, [eta] * n, [lam] * n, self.apf, [side] * n)]
                for (eta, lam), side in choices
            ])
        return Lookahead(
            positions=np.array(zs[:n]), headings=headings, active=~self.captured,
            step_m=self.world.pursuer_speed_mps * self.world.dt_s, evader=zs[n],
            capture_distance_m=self.capture_distance_m, robot_radius_m=self.world.robot_radius_m,
        )

    def obstacle_clearance(self, points: np.ndarray) -> np.ndarray:
        """Surface clearance (m) of a robot centred at each complex point (M,) from the nearest
        wall or obstacle (negative when it would overlap one, or lies inside one or outside
        the arena)."""
        _, distances = self.physics.nearest_obstacles(as_planar(np.asarray(points, dtype=complex)), signed=True)
        return distances - self.world.robot_radius_m

    @property
    def rng(self) -> np.random.Generator:
        """The environment's one random generator (spawns, the evader's zigzag)."""
        return self._rng
