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
wall-following rule (``dacoop.forces``) turn them into a heading. With
``action_space="heading"`` (the paper's D3QN baseline), action a is the heading
``2 pi a / 24`` from +x, and the reward has the extra approach term.

**Observation** (float32, (N, 5 + 2 (N - 1))): see ``dacoop.observation``.

**Reward** (per pursuer, float): the sum of the named terms of ``dacoop.rewards``, each
reported in ``info["reward_terms"]``. A pursuer that has captured is done: it stops, acts as
an obstacle for the others, and gets reward 0 from then on (``info["active"]`` says which
pursuers acted in the step, ``info["newly_captured"]`` which ones finished in it).

**Start**: the arena's spawn rule (``Arena.spawn_positions``: pursuers in a row, the evader in
its region); every robot faces +y.

**Episode end**: ``terminated`` when every pursuer has captured (outcome "success") or, in
``mode="eval"``, at the first collision (outcome "collision"); ``truncated`` at step 1000
(outcome "timeout"). In ``mode="train"`` a pursuer that collides is penalised and sent back to
its spawn point, and the episode goes on.

**External control**: ``step(actions, overrides={0: (1, 0), "evader": (0, 0)})`` drives the
named agents for this step along the given heading vectors (a zero vector stands still)
instead of their controllers; teleop and real robots use it.

Every step's details (forces, wall following, evader mode, ...) are in ``snapshot()``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dacoop.arena import Arena, load_arena
from dacoop.evader import EvaderState, evader_step
from dacoop.forces import apf_step
from dacoop.geometry import as_complex, normalize
from dacoop.observation import observation_size, observe
from dacoop.params import (
    ApfParams,
    EvaderParams,
    RewardParams,
    WorldParams,
    action_parameters,
    heading_table,
)
from dacoop.physics import Physics
from dacoop.rewards import step_reward

ACTION_SPACES = ("dacoop", "heading")
MODES = ("train", "eval")
EVADER = "evader"
_UP = np.array([0.0, 1.0])
_HEADINGS = heading_table()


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
    """"zigzag", "flee", "wall-follow", "slip", or "stopped" once captured."""
    evader_force: np.ndarray
    capture_distance_m: float
    controlled: tuple
    """Agents driven by an external heading in the step just taken (pursuer indices, "evader")."""
    rewards: np.ndarray


class PursuitEnv:
    """The pursuit environment; see the module docstring for actions, observations and rewards."""

    def __init__(
        self,
        arena: str | Path | Arena = "training",
        n_pursuers: int | None = None,
        mode: str = "eval",
        action_space: str = "dacoop",
        world: WorldParams = WorldParams(),
        apf: ApfParams = ApfParams(),
        evader: EvaderParams = EvaderParams(),
        reward: RewardParams = RewardParams(),
        substeps: int = 1,
        backend=None,
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if action_space not in ACTION_SPACES:
            raise ValueError(f"action_space must be one of {ACTION_SPACES}, got {action_space!r}")
        self.arena = load_arena(arena)
        self.n = self.arena.default_pursuers if n_pursuers is None else int(n_pursuers)
        self.arena.check_pursuers(self.n)
        self.mode, self.action_space = mode, action_space
        self.world, self.apf, self.evader_params, self.reward_params = world, apf, evader, reward
        self._approach_gain = reward.approach_gain_per_m if action_space == "heading" else 0.0
        # The backend moves the robots: the pymunk arena by default, or anything with the same
        # interface (positions, reset, place, step, nearest_obstacles), e.g. tracked real robots.
        self.physics = backend if backend is not None else Physics(self.arena, self.n, world.robot_radius_m, substeps)
        self.observation_size = observation_size(self.n)
        self._rng = np.random.default_rng()
        self._full_speed = np.full(self.n, world.pursuer_speed_mps)
        self._self_pairs = np.diag(np.full(self.n, np.inf))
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
        self.headings = np.tile(_UP, (n, 1))
        self.evader_state = EvaderState.initial()
        self.captured = np.zeros(n, dtype=bool)
        self._any_captured = False
        self.collided = np.zeros(n, dtype=bool)
        self.rewards = np.zeros(n)
        self._decision = self._no_forces()
        self._evader_mode, self._evader_force = "zigzag", np.zeros(2)
        self._controlled: tuple = ()
        self._sense()
        self._started = True
        return self._observe(), {"outcome": None, "step": 0}

    def _no_forces(self, **given) -> dict:
        n = self.n
        zeros = np.zeros((n, 2))
        return dict(F_a=zeros, F_r=zeros, F_in=zeros, F=zeros, wall_following=np.zeros(n, bool),
                    wall_follow_by_teammates=np.zeros(n, bool), eta=np.zeros(n), lam=np.zeros(n)) | given

    def step(self, actions: np.ndarray, overrides: Mapping | None = None):
        """Advance one step with one action index per pursuer; see the module docstring."""
        actions = np.asarray(actions)
        if actions.shape != (self.n,) or actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be {self.n} integers, got {actions!r}")
        if self.action_space == "heading":
            if actions.min() < 0 or actions.max() >= len(_HEADINGS):
                raise ValueError(f"actions must be in 0..{len(_HEADINGS) - 1}, got {actions.tolist()}")
            self._check_running()
            headings = _HEADINGS[actions]
            self._decision = self._no_forces(F=headings)
            return self._advance(headings, overrides)
        return self.step_parameters(*action_parameters(actions), overrides=overrides)

    def step_parameters(self, eta: np.ndarray, lam: np.ndarray, overrides: Mapping | None = None):
        """Advance one step with explicit (eta, lambda) per pursuer (controllers outside the action table)."""
        if self.action_space != "dacoop":
            raise ValueError("step_parameters needs action_space='dacoop'")
        self._check_running()
        eta, lam = np.asarray(eta, dtype=float), np.asarray(lam, dtype=float)
        if eta.ndim == 0:
            eta, lam = np.full(self.n, eta), np.full(self.n, lam)
        positions = self.physics.positions[: self.n]
        result = apf_step(positions, self.headings, self.physics.positions[self.n], self._points, eta, lam, self.apf)
        self._decision = dict(F_a=result.F_a, F_r=result.F_r, F_in=result.F_in, F=result.F,
                              wall_following=result.wall_following,
                              wall_follow_by_teammates=result.by_teammates, eta=eta, lam=lam)
        return self._advance(result.heading, overrides)

    def _check_running(self) -> None:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.outcome is not None:
            raise RuntimeError(f"the episode has ended ({self.outcome}); call reset()")

    def _advance(self, headings: np.ndarray, overrides: Mapping | None):
        world, n = self.world, self.n
        active = ~self.captured
        old_headings = self.headings
        if self._any_captured:
            headings = np.where(active[:, None], headings, old_headings)
            speeds = active * world.pursuer_speed_mps
        else:
            speeds = self._full_speed
        evader_velocity = self._evader_velocity()
        self._controlled = ()
        if overrides:
            headings, speeds, evader_velocity = self._apply_overrides(overrides, headings, speeds, evader_velocity)
        velocities = np.empty((n + 1, 2))
        velocities[:n] = headings * speeds[:, None]
        velocities[n] = evader_velocity
        contacts = self.physics.step(velocities, world.dt_s)
        self.headings = headings
        self.step_count += 1

        old_distance = self._evader_distance
        capture_distance = self.capture_distance_m
        self._sense()
        newly = active & (self._evader_distance <= capture_distance)
        # (count_nonzero: a third of the cost of .any() and .all() on arrays this small)
        if np.count_nonzero(newly):
            self.captured = self.captured | newly
            self._any_captured = True
            self._add_virtual_obstacles()
        reward = step_reward(
            active, newly, old_headings, headings, self._obstacle_distance, contacts.obstacle,
            self._teammate_distance, contacts.teammate, old_distance, self._evader_distance,
            self.reward_params, self._approach_gain,
        )
        self.rewards, self.collided = reward.total, reward.collided
        any_collided = np.count_nonzero(self.collided) > 0

        if np.count_nonzero(self.captured) == n:
            self.outcome = "success"
        elif any_collided and self.mode == "eval":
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
            "active": active,
            "newly_captured": newly,
            "captured": self.captured,
            "collided": self.collided,
            "reward_terms": reward.terms,
        }
        terminated = self.outcome == "success" or self.outcome == "collision"
        truncated = self.outcome == "timeout"
        return self._observe(), self.rewards, terminated, truncated, info

    def _evader_velocity(self) -> np.ndarray:
        positions = self.physics.positions
        if self._any_captured:
            self._evader_mode, self._evader_force = "stopped", np.zeros(2)
            return np.zeros(2)
        velocity, self.evader_state, decision = evader_step(
            positions[self.n], self.evader_state, positions[: self.n], self._evader_point, self.evader_params, self._rng
        )
        self._evader_mode, self._evader_force = decision.mode, decision.force
        return velocity

    def _apply_overrides(self, overrides: Mapping, headings, speeds, evader_velocity):
        headings, speeds = headings.copy(), speeds.copy()
        for agent, direction in overrides.items():
            direction = np.asarray(direction, dtype=float).reshape(2)
            moving = bool(np.any(direction))
            if agent == EVADER:
                unit = normalize(direction)
                evader_velocity = unit * self.evader_params.speed_mps
                if moving:
                    self.evader_state = self.evader_state._replace(heading=(float(unit[0]), float(unit[1])))
                self._evader_mode = "external"
            elif isinstance(agent, (int, np.integer)) and 0 <= agent < self.n:
                if self.captured[agent]:
                    continue
                if moving:
                    headings[agent] = normalize(direction)
                speeds[agent] = self.world.pursuer_speed_mps if moving else 0.0
            else:
                raise ValueError(f"override key must be a pursuer index 0..{self.n - 1} or {EVADER!r}, got {agent!r}")
        self._controlled = tuple(overrides)
        return headings, speeds, evader_velocity

    # -- sensing ---------------------------------------------------------------------------

    @property
    def capture_distance_m(self) -> float:
        w = self.world
        return w.capture_distance_after_first_m if self._any_captured else w.capture_distance_m

    def _sense(self) -> None:
        """Nearest real obstacle points, and distances to the evader and between pursuers."""
        positions = self.physics.positions
        n = self.n
        points, distances = self.physics.nearest_obstacles(positions)
        self._evader_point = points[n]
        self._obstacle_distance = distances[:n]
        self._points = points[:n]
        z = as_complex(positions)
        self._evader_distance = np.abs(z[n] - z[:n])
        # inf on the diagonal: a pursuer is not its own teammate.
        self._pair_distance = np.abs(np.subtract.outer(z[:n], z[:n])) + self._self_pairs
        self._teammate_distance = self._pair_distance.min(axis=1)
        self._add_virtual_obstacles()

    def _add_virtual_obstacles(self) -> None:
        """Captured pursuers are obstacle points for the others (not for themselves): every step
        from the one they capture in on."""
        if not self._any_captured:
            return
        n = self.n
        virtual = np.where(self.captured[None, :], self._pair_distance, np.inf)
        j = virtual.argmin(axis=1)
        closer = virtual[np.arange(n), j] < self._obstacle_distance
        self._points = np.where(closer[:, None], self.physics.positions[j], self._points)

    def _observe(self) -> np.ndarray:
        positions = self.physics.positions
        return observe(
            positions[: self.n], self.headings, positions[self.n], self._points, self._any_captured,
            self.world.sensing_range_m, self.world.observation_scale_m,
        )

    def snapshot(self) -> Snapshot:
        """The current state and the last step's decisions (copies: safe to keep)."""
        positions = self.physics.positions
        d = self._decision
        return Snapshot(
            step=self.step_count,
            time_s=self.step_count * self.world.dt_s,
            outcome=self.outcome,
            arena=self.arena,
            pursuer_positions=positions[: self.n].copy(),
            pursuer_headings=self.headings.copy(),
            evader_position=positions[self.n].copy(),
            evader_heading=np.array(self.evader_state.heading, dtype=float),
            F_a=np.array(d["F_a"]), F_r=np.array(d["F_r"]), F_in=np.array(d["F_in"]), F=np.array(d["F"]),
            wall_following=np.array(d["wall_following"]),
            wall_follow_by_teammates=np.array(d["wall_follow_by_teammates"]),
            eta=np.array(d["eta"]), lam=np.array(d["lam"]),
            captured=self.captured.copy(),
            collided=self.collided.copy(),
            nearest_obstacle_points=self._points.copy(),
            virtual_obstacles=positions[: self.n][self.captured].copy(),
            evader_mode=self._evader_mode,
            evader_force=np.array(self._evader_force, dtype=float),
            capture_distance_m=self.capture_distance_m,
            controlled=self._controlled,
            rewards=np.array(self.rewards),
        )

    @property
    def rng(self) -> np.random.Generator:
        """The environment's one random generator (spawns, the evader's zigzag)."""
        return self._rng
