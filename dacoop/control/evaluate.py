"""Evaluation: play many episodes with one controller and report rates with confidence intervals.

Episode k of an evaluation with seed s is reset with a seed drawn from ``SeedSequence([s, k])``,
so an evaluation is reproducible, independent of how its episodes are split over workers
(processes, or Ray tasks on this machine or a cluster), and two evaluation seeds share no episode.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import signal
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dacoop.control.controllers import Controller, ControllerSpec
from dacoop.sim.arena import Arena
from dacoop.sim.env import PursuitEnv
from dacoop.sim.params import WorldParams

_DT_S = WorldParams().dt_s

OUTCOMES = ("success", "collision", "timeout")


def episode_seed(seed: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for k successes in n trials (good near 0 % and 100 %)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class EnvSpec:
    """How to build the evaluation environment (picklable, for workers)."""

    arena: str | Arena = "training"
    """A shipped name, a file, or an Arena (a suite's generated arenas)."""
    n_pursuers: int | None = None
    mode: str = "eval"
    action_space: str = "dacoop"
    observation: str = "paper"

    def build(self) -> PursuitEnv:
        return PursuitEnv(self.arena, self.n_pursuers, mode=self.mode, action_space=self.action_space,
                          observation=self.observation)


@dataclass(frozen=True)
class EpisodeResult:
    episode: int
    outcome: str
    steps: int
    captured: int | None = None
    """Pursuers that had captured when the episode ended (None where it was not recorded)."""
    teleop: bool = False


@dataclass
class EvalResult:
    """Counts, rates with 95 % intervals, and the mean capture time of successful episodes."""

    controller: str
    arena: str
    n_pursuers: int
    seed: int
    episodes: list[EpisodeResult] = field(default_factory=list)
    requested: int | None = None
    """Episodes asked for; more than were played when the evaluation was interrupted."""

    @property
    def interrupted(self) -> bool:
        return self.requested is not None and len(self.episodes) < self.requested

    def count(self, outcome: str) -> int:
        return sum(e.outcome == outcome for e in self.episodes)

    def rate(self, outcome: str) -> float:
        return self.count(outcome) / len(self.episodes) if self.episodes else 0.0

    def mean_capture_steps(self) -> float | None:
        steps = [e.steps for e in self.episodes if e.outcome == "success"]
        return float(np.mean(steps)) if steps else None

    def capture_summary(self) -> dict | None:
        """Episodes in which at least one pursuer captured (whatever the outcome), and the mean
        number of pursuers that had captured by the end; None if no episode recorded it.
        With larger teams these drift away from the success rate, which needs every pursuer."""
        captures = [e.captured for e in self.episodes if e.captured is not None]
        if not captures:
            return None
        k, n = sum(c > 0 for c in captures), len(captures)
        lo, hi = wilson_interval(k, n)
        return {"count": k, "rate": k / n, "ci95": [lo, hi], "mean_pursuers": float(np.mean(captures))}

    def summary(self) -> dict:
        n = len(self.episodes)
        out = {"controller": self.controller, "arena": self.arena, "n_pursuers": self.n_pursuers,
               "seed": self.seed, "episodes": n}
        if self.interrupted:
            out["interrupted"] = {"requested": self.requested}
        for outcome in OUTCOMES:
            k = self.count(outcome)
            lo, hi = wilson_interval(k, n)
            out[outcome] = {"count": k, "rate": k / n if n else 0.0, "ci95": [lo, hi]}
        steps = self.mean_capture_steps()
        out["mean_capture_steps"] = steps
        out["mean_capture_time_s"] = None if steps is None else steps * _DT_S
        out["any_capture"] = self.capture_summary()
        return out

    def format(self) -> str:
        s = self.summary()
        played = f"{s['episodes']} episodes"
        if self.interrupted:
            played = f"the first {s['episodes']} of {self.requested} episodes (interrupted)"
        lines = [f"{s['controller']} on {s['arena']}, {s['n_pursuers']} pursuers, {played} (seed {s['seed']})"]
        for outcome in OUTCOMES:
            o = s[outcome]
            lo, hi = o["ci95"]
            lines.append(f"  {outcome:<9} {100 * o['rate']:5.1f} %  (95 % CI {100 * lo:.1f} - {100 * hi:.1f} %, {o['count']})")
        steps = s["mean_capture_steps"]
        lines.append("  mean capture time " + ("-" if steps is None else f"{steps:.1f} steps ({steps * _DT_S:.1f} s)"))
        if (c := s["any_capture"]) is not None:
            lo, hi = c["ci95"]
            lines.append(f"  at least one pursuer captured in {100 * c['rate']:.1f} % (95 % CI {100 * lo:.1f} - "
                         f"{100 * hi:.1f} %, {c['count']}); {c['mean_pursuers']:.2f} of {s['n_pursuers']} "
                         "pursuers captured per episode")
        return "\n".join(lines)

    def write_json(self, path: str | Path) -> None:
        data = self.summary() | {"per_episode": [asdict(e) for e in self.episodes]}
        Path(path).parent.mkdir(parents=True, exist_ok=True)  # not lose an evaluation to a missing folder
        Path(path).write_text(json.dumps(data, indent=2) + "\n")


def play_episode(env: PursuitEnv, controller: Controller, seed: int, view=None, caption: str = "") -> tuple[str, int, int]:
    """Play one episode to its end; return (outcome, steps, pursuers that had captured).
    view: an optional LiveView."""
    obs, _ = env.reset(seed=seed)
    while True:
        obs, _, terminated, truncated, info = controller.step(env, obs)
        if view is not None and view.wants_frame():
            view.publish(env.snapshot(), caption)
        if terminated or truncated:
            return info["outcome"], info["step"], int(np.count_nonzero(info["captured"]))


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during `evaluate`; `result` holds the episodes played before it, the first ones
    of the evaluation (episodes 0 to N - 1), so their rates are those of a shorter run."""

    def __init__(self, result: EvalResult):
        super().__init__(f"evaluation interrupted after {len(result.episodes)} of {result.requested} episodes")
        self.result = result


def _ignore_interrupts() -> None:
    # Workers leave Ctrl-C to the parent, which stops them: one message, not one per worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_chunk(args: tuple[EnvSpec, ControllerSpec, int, list[int]]) -> list[EpisodeResult]:
    env_spec, controller_spec, seed, episodes = args
    env, controller = env_spec.build(), controller_spec.build()
    return [EpisodeResult(k, *play_episode(env, controller, episode_seed(seed, k))) for k in episodes]


RAY_MISSING = "Ray is not installed: pip install 'dacoop[ray]'"


@contextmanager
def ray_session(address: str | None = None, cpus: int | None = None):
    """Ray for the length of one command: the cluster at address, or else a Ray started on this
    machine with cpus cores (None: all of them); shut down after. Ray is an optional dependency,
    imported only when a command asks for it."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(RAY_MISSING) from None
    previous = signal.getsignal(signal.SIGTERM)
    # "local": a new Ray even where RAY_ADDRESS or a `ray start` on this machine names one.
    ray.init(address=address or "local", num_cpus=None if address else cpus, include_dashboard=False,
             logging_level="warning")
    if previous is not None:  # Ray's core took SIGTERM, to abort: the command's own handling goes back
        signal.signal(signal.SIGTERM, previous)
    try:
        yield ray
    finally:
        ray.shutdown()


def evaluate(
    env_spec: EnvSpec,
    controller_spec: ControllerSpec,
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    progress: bool = False,
    view=None,
    ray: bool = False,
    address: str | None = None,
) -> EvalResult:
    """Play `episodes` episodes, in chunks spread over `workers` processes, with a progress bar.

    ray: the chunks are Ray tasks instead, on a local Ray of `workers` cores or on the cluster
    at address; the same episodes, so the same result.
    view: a LiveView that shows the episodes as they are played (in this process, so one worker).
    Ctrl-C raises EvaluationInterrupted with the episodes played so far.
    """
    env, controller = env_spec.build(), controller_spec.build()
    result = EvalResult(controller.name, env.arena.name, env.n, seed, requested=episodes)
    try:
        with tqdm(total=episodes, disable=not progress, unit="episode", dynamic_ncols=True) as bar:
            _play(result, env, controller, env_spec, controller_spec, episodes, seed, workers, view, bar, ray, address)
    except KeyboardInterrupt:
        raise EvaluationInterrupted(result) from None
    return result


def _play(result: EvalResult, env, controller, env_spec: EnvSpec, controller_spec: ControllerSpec, episodes: int,
          seed: int, workers: int, view, bar: tqdm, ray: bool, address: str | None) -> None:
    # Results are collected in episode order (imap keeps it), so what an interruption leaves
    # is the evaluation's first episodes.
    if view is not None:
        for k in range(episodes):
            caption = f"evaluation: {controller.name}, episode {k + 1} of {episodes}"
            played = play_episode(env, controller, episode_seed(seed, k), view, caption)
            _collect(result, [EpisodeResult(k, *played)], bar)
        return
    chunk = 10
    jobs = [(env_spec, controller_spec, seed, list(range(i, min(i + chunk, episodes)))) for i in range(0, episodes, chunk)]
    if ray:
        with ray_session(address, workers) as ray_module:
            play = ray_module.remote(_run_chunk)
            for part in [play.remote(job) for job in jobs]:  # all submitted, collected in order
                _collect(result, ray_module.get(part), bar)
    elif workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers, initializer=_ignore_interrupts) as pool:
            for part in pool.imap(_run_chunk, jobs):
                _collect(result, part, bar)
    else:
        for job in jobs:
            _collect(result, _run_chunk(job), bar)


def _collect(result: EvalResult, part: list[EpisodeResult], bar: tqdm) -> None:
    result.episodes.extend(part)
    bar.update(len(part))
    bar.set_postfix(success=f"{100 * result.rate('success'):.1f}%", refresh=False)
