"""Training: D3QN with prioritised replay, one network shared by all pursuers (spec section 7).

The whole loop reads top to bottom in ``train``: seeding, environments, network, replay,
then episodes, whose steps (act, store, end_episode, learn) are the methods of ``_Loop``.
Two recipes:

- ``paper``: the authors' settings: one environment, a 1e6 replay that must fill before
  learning starts, 1000 updates after each episode, epsilon 1 -> 0.01 over 4000 of 8000
  episodes, 1-step targets.
- ``fast`` (the default): four environments stepped together (one batched forward pass
  for all their pursuers), learning from 20,000 transitions on, one update per step of the
  four environments instead of 1000 per episode, 3-step returns, epsilon decayed over the
  first 1500 of 6000 episodes. docs/results.md measures which of these choices matter.

Either recipe can start from a trained policy's weights (``TrainConfig.init``), to
fine-tune it, usually with a lower epsilon and a learning rate that ``Recipe.lr_end``
lowers as it goes (a paper-layout policy starts a scan-layout, side-action run widened:
``dacoop.control.policy.widen``); and either can train for several team sizes at once
(``TrainConfig.teams``: each environment keeps one size, and each size has its own replay,
since a team's observations are as wide as it is; each update draws its batch from one of
them, in proportion to what they hold), or in several arenas (``TrainConfig.train_arenas``,
one per environment in the same way, with one replay, since the observations are alike).

The run folder's files and their format are in ``dacoop.learning.runs``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from collections import deque
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from dacoop.control.evaluate import OUTCOMES, EnvSpec, EpisodeResult, EvalResult, episode_seed, play_episode
from dacoop.control.policy import (
    Policy,
    PolicyController,
    PolicyMetadata,
    QNetwork,
    epsilon_greedy,
    load_policy,
    save_checkpoint,
    widen,
)
from dacoop.control.shield import ShieldParams, shielded_step
from dacoop.files import atomic_file, check_regular_file
from dacoop.learning.learner import D3QNLearner
from dacoop.learning.replay import PrioritizedReplay
from dacoop.learning.runs import Recipe, TrainConfig, load_config, read_metrics, saved_state, state_files
from dacoop.sim.env import PursuitEnv
from dacoop.sim.generate import SEEDS, generate_arena
from dacoop.sim.observation import LAYOUTS
from dacoop.sim.params import action_count

ACT_REFRESH_UPDATES = 20


class RunningStd:
    """Standard deviation of every value seen so far (Chan et al.'s parallel update)."""

    def __init__(self):
        self.count, self.mean, self.m2 = 0, 0.0, 0.0

    def update(self, values: np.ndarray) -> None:
        n = len(values)
        if n == 0:
            return
        mean = float(values.mean())
        m2 = float(((values - mean) ** 2).sum())
        total = self.count + n
        delta = mean - self.mean
        self.mean += delta * n / total
        self.m2 += m2 + delta * delta * self.count * n / total
        self.count = total

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / self.count) if self.count > 1 and self.m2 > 0 else 1.0


class NStep:
    """Per-pursuer windows turning 1-step transitions into n-step ones.

    A window emits (s_t, a_t, sum_k gamma^k r_{t+k}, s_{t+n}, done) once it holds n steps,
    or at once when the pursuer captures (done: no bootstrap). Windows cut by a time-out are
    dropped, since their bootstrap would need a discount other than gamma^n.
    """

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma = n, gamma
        self.windows: dict[tuple[int, int], deque] = {}

    def add(self, key, obs, action, reward, next_obs, done) -> list[tuple]:
        window = self.windows.setdefault(key, deque())
        window.append((obs, action, reward))
        out = []
        if done:
            while window:
                out.append(self._emit(window, next_obs, 1.0))
                window.popleft()
        elif len(window) == self.n:
            out.append(self._emit(window, next_obs, 0.0))
            window.popleft()
        return out

    def _emit(self, window, next_obs, done) -> tuple:
        ret = sum(r * self.gamma**k for k, (_, _, r) in enumerate(window))
        obs, action, _ = window[0]
        return obs, action, ret, next_obs, done

    def drop(self, env: int) -> None:
        for key in [k for k in self.windows if k[0] == env]:
            del self.windows[key]


def linear(start: float, end: float, fraction: float) -> float:
    return start + (end - start) * min(1.0, max(0.0, fraction))


def _metadata(config: TrainConfig, state: _State, success: float | None) -> PolicyMetadata:
    """A checkpoint's metadata; its episodes count the starting policy's too."""
    arena = "generated" if config.generated_arenas else config.arena
    return PolicyMetadata.create(config.action_space, arena, config.n_pursuers, config.recipe.name,
                                 state.prior_episodes + state.episodes, success, config.observation)


def generated_env(config: TrainConfig, split: str, index: int, n_pursuers: int, mode: str) -> PursuitEnv:
    """An environment in the generator's arena SEEDS[split][index]."""
    return PursuitEnv(generate_arena(SEEDS[split][index]), n_pursuers, mode=mode, action_space=config.action_space,
                      observation=config.observation)


def evaluate_policy(policy: Policy, config: TrainConfig, episodes: int, seed: int) -> dict:
    """Greedy outcome rates and mean capture steps of a policy over fixed evaluation episodes:
    in config.arena, or with config.generated_arenas episode k in the k-th selection arena with
    the team sizes in turn."""
    controller = PolicyController(policy, ShieldParams() if config.shield else None)
    if config.generated_arenas:
        sizes, n_select = config.team_sizes(), len(SEEDS["select"])
        # Built as they are played: an arena's sample index is ~10 MB, too much to keep 100.
        envs = (generated_env(config, "select", k % n_select, sizes[k % len(sizes)], "eval") for k in range(episodes))
    else:
        env = EnvSpec(config.arena, config.n_pursuers, "eval", config.action_space, config.observation).build()
        envs = (env for _ in range(episodes))
    result = EvalResult(controller.name, "selection arenas" if config.generated_arenas else config.arena,
                        config.n_pursuers, seed)
    result.episodes = [EpisodeResult(k, *play_episode(env, controller, episode_seed(seed, k)))
                       for k, env in enumerate(envs)]
    return {outcome: result.rate(outcome) for outcome in OUTCOMES} | {"mean_capture_steps": result.mean_capture_steps()}


class _State:
    """Counters and generators that the resume state saves."""

    def __init__(self, seed: int):
        self.episodes = 0
        self.env_steps = 0
        self.rng = np.random.default_rng(seed)
        self.reward_std = RunningStd()
        self.update_credit = 0.0
        self.best_success = -1.0
        self.wall_s = 0.0
        self.prior_episodes = 0
        """Training episodes behind the starting policy (TrainConfig.init), for the metadata."""

    def to_dict(self) -> dict:
        return {"episodes": self.episodes, "env_steps": self.env_steps, "rng": self.rng.bit_generator.state,
                "reward_std": vars(self.reward_std), "update_credit": self.update_credit,
                "best_success": self.best_success, "wall_s": self.wall_s, "prior_episodes": self.prior_episodes}

    def load(self, data: dict) -> None:
        """The counters of to_dict(); a missing field or one of the wrong type is a ValueError naming it."""
        def field(name: str, kind, default=None):
            value = data.get(name, default)
            if not isinstance(value, kind) or isinstance(value, bool):
                expected = "a number" if isinstance(kind, tuple) else kind.__name__
                raise ValueError(f"{name} should be {expected}, found {type(value).__name__} {value!r:.40}")
            return value

        self.episodes, self.env_steps = field("episodes", int), field("env_steps", int)
        self.rng.bit_generator.state = field("rng", dict)
        self.reward_std = RunningStd()
        if set(field("reward_std", dict)) != set(vars(self.reward_std)):
            raise ValueError(f"reward_std should hold {sorted(vars(self.reward_std))}, found {sorted(data['reward_std'])}")
        vars(self.reward_std).update(data["reward_std"])
        self.update_credit = float(field("update_credit", (int, float)))
        self.best_success, self.wall_s = float(field("best_success", (int, float))), float(field("wall_s", (int, float)))
        self.prior_episodes = field("prior_episodes", int, 0)  # (absent from states saved before it)


def _save_state(run: Path, state: _State, learner: D3QNLearner, replays: dict[int, PrioritizedReplay]) -> None:
    # Each save writes files of its own and loop.json, written last, names them; the last
    # save's files go only once it is in place. So a kill at any moment leaves one whole
    # state, never the replay of one save with the weights of another.
    folder = run / "state"
    folder.mkdir(exist_ok=True)
    files = state_files(state.episodes, list(replays))
    for width, replay in replays.items():
        replay.save(folder / files["replays"][str(width)])
    with atomic_file(folder / files["learner"]) as f:
        torch.save(learner.state_dict(), f)
    with atomic_file(folder / "loop.json") as f:
        f.write(json.dumps(state.to_dict() | {"files": files}).encode())
    keep = {"loop.json", files["learner"], *files["replays"].values()}
    for path in folder.iterdir():
        if path.name not in keep:
            path.unlink()


def _load_state(run: Path, widths: list[int], state: _State, learner: D3QNLearner) -> dict[int, PrioritizedReplay]:
    """Everything a resume reads, checked before anything is written: the counters into
    state, the weights and Adam's moments into learner; returns the replays. Each failure
    names its file. The learner file is read as tensors and plain containers only
    (weights_only), so a crafted file cannot run code."""
    loop, learner_file, replay_files = saved_state(run, widths)
    try:
        state.load(loop)
    except (ValueError, TypeError, KeyError) as error:
        raise ValueError(f"{run / 'state' / 'loop.json'}: not a resume state ({type(error).__name__}: {error})") from None
    if sorted(replay_files) != widths:
        raise ValueError(f"{run / 'state' / 'loop.json'}: replays for observation widths {sorted(replay_files)}, "
                         f"the run's teams have {widths}")
    check_regular_file(learner_file)
    try:
        learner.load_state_dict(torch.load(learner_file, map_location="cpu", weights_only=True))
    except Exception as error:  # pickle's refusal, a truncated zip, a wrong layout: all "not a learner state"
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ValueError(f"{learner_file}: not a learner state ({type(error).__name__}: {reason})") from None
    return {w: PrioritizedReplay.load(file) for w, file in replay_files.items()}


def train(config: TrainConfig, resume: bool = False, progress: bool = True, view=None,
          stop_after_episodes: int | None = None, compile: bool = True, threads: int = 1) -> Path:
    """Run (or resume) a training run; returns its folder.

    view: an optional live viewer (dacoop.viewer.LiveView) that follows environment 0.
    stop_after_episodes: stop cleanly once this many episodes are done (for tests).
    compile: run the learner's gradient through torch.compile (D3QNLearner); it changes
    the speed, not the results beyond float rounding.
    threads: torch's threads for the learner's update (the environments step in this one).
    More than one pays only on cores nothing else uses: batches this small lose more to
    a busy core than they gain from a second one.
    """
    if threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    if config.checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be at least 1, got {config.checkpoint_every}")
    recipe = config.recipe
    _check_overrides(recipe)
    run = Path(config.out)
    torch.manual_seed(config.seed)
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    # What can fail on bad input (arena, team sizes, the starting policy) comes before
    # anything is written, so a mistake leaves no half-made run folder behind.
    if config.generated_arenas:  # each block of episodes draws its arenas (_Loop.start_block)
        envs = [generated_env(config, "train", 0, size, "train") for size in config.team_sizes()]
    else:
        envs = [PursuitEnv(arena, size, mode="train", action_space=config.action_space, observation=config.observation)
                for arena, size in zip(config.env_arenas(), config.team_sizes())]
    resuming = resume and (run / "state" / "loop.json").exists()
    # (A resumed run's weights come from its state, not from config.init.) A paper policy
    # starts the scan layout and the side actions as it is (widen).
    init = (widen(load_policy(config.init), config.observation, config.action_space)
            if config.init and not resuming else None)
    changes: dict = {}
    if resume:
        saved = load_config(run)
        changes = _extension(run, saved, config)
    else:
        if run.exists() and not run.is_dir():
            raise ValueError(f"{run}: exists and is not a folder; give --out a folder to create")
        if (run / "config.json").exists():
            raise ValueError(f"{run} already holds a run; use --resume {run} or another --out")
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        (run / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")

    network = init.network if init else QNetwork(action_count(config.action_space), LAYOUTS[config.observation].n_local)
    learner = D3QNLearner(network, lr=recipe.lr, gamma=recipe.gamma,
                          target_every=recipe.target_every, n_step=recipe.n_step, compile=compile,
                          value_only_updates=recipe.value_warmup_updates)
    # One replay per observation width (team size), sharing the recipe's capacity.
    widths = sorted({env.observation_size for env in envs})
    replays = {w: PrioritizedReplay(w, recipe.replay_capacity // len(widths), alpha=recipe.alpha) for w in widths}
    state = _State(config.seed)
    if init:
        state.prior_episodes = init.metadata.episodes
    if resuming:
        replays = _load_state(run, widths, state, learner)
        if recipe.episodes < state.episodes:
            raise ValueError(f"{run}: --episodes {recipe.episodes} is fewer than the {state.episodes} "
                             f"episodes the run has already played")
    # Only now, with all of the saved state read and checked, is the run folder touched.
    if resume and (changes or saved.out != config.out):
        (run / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    metrics = _Metrics(run, state.episodes)
    if changes:
        metrics.write({"changed": changes, "episode": state.episodes})

    loop = _Loop(config, envs, learner, replays, state, metrics, progress, view, compile)
    goal = recipe.episodes if stop_after_episodes is None else min(recipe.episodes, stop_after_episodes)
    while state.episodes < goal:
        loop.start_block(goal)
        while loop.in_flight:
            epsilon = linear(recipe.epsilon_start, recipe.epsilon_end, state.episodes / recipe.epsilon_decay_episodes)
            steps = loop.act(epsilon)
            transitions = loop.store(steps)
            for step in steps:
                if step.ended:
                    loop.end_episode(step, epsilon)
            loop.learn(transitions)
            loop.show_progress(epsilon)
        loop.end_block()
    save_checkpoint(run / "last.pt", learner.online, _metadata(config, state, None))
    loop.close()
    return run


class _Step(NamedTuple):
    """One environment's step: the observations it started from, the actions taken, and what env.step returned."""

    env: int
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    info: dict
    ended: bool


class _Loop:
    """What the training loop carries from step to step, and the steps that train() takes in turn."""

    def __init__(self, config: TrainConfig, envs: list[PursuitEnv], learner: D3QNLearner,
                 replays: dict[int, PrioritizedReplay], state: _State, metrics: _Metrics, progress: bool, view,
                 compile: bool):
        self.config, self.recipe, self.run, self.envs = config, config.recipe, Path(config.out), envs
        self.learner, self.replays, self.widths = learner, replays, sorted(replays)
        self.state, self.metrics, self.view, self.compile = state, metrics, view, compile
        self.policy = Policy(learner.online, _metadata(config, state, None))
        self.nstep = NStep(self.recipe.n_step, self.recipe.gamma)
        self.shield = ShieldParams() if config.shield else None
        self.recent: deque = deque(maxlen=100)
        self.loss, self.last_t, self.last_updates = float("nan"), time.perf_counter(), learner.updates
        self.session_start, self.wall_at_start = time.perf_counter(), state.wall_s
        self.bar = tqdm(total=self.recipe.episodes, initial=state.episodes, disable=not progress, unit="ep",
                        dynamic_ncols=True)
        self.obs: list = [None] * self.recipe.n_envs
        self.returns = [0.0] * self.recipe.n_envs
        """Each environment's episode so far: the sum of its steps' mean reward over the pursuers."""
        self.running: list[bool] = []
        self.in_flight = self.block_end = 0

    def start_block(self, goal: int) -> None:
        """Start a block of episodes. A block ends with every environment at an episode boundary,
        where the resume state is saved: environments that finish late in a block wait for the others."""
        state, n_envs = self.state, self.recipe.n_envs
        self.block_end = min(goal, (state.episodes // self.config.state_every + 1) * self.config.state_every)
        self.running = [e < self.block_end - state.episodes for e in range(n_envs)]
        if self.config.generated_arenas:
            # New arenas at each block, drawn from the saved generator, so a resumed run plays
            # the arenas the uninterrupted one would.
            for e, env in enumerate(self.envs):
                index = int(state.rng.integers(self.config.generated_arenas))
                self.envs[e] = generated_env(self.config, "train", index, env.n, "train")
        for e in range(n_envs):
            if self.running[e]:
                self.start(e)
        self.in_flight = sum(self.running)

    def start(self, e: int) -> None:
        self.obs[e], _ = self.envs[e].reset(seed=int(self.state.rng.integers(2**63)))
        self.returns[e] = 0.0
        self.nstep.drop(e)

    def act(self, epsilon: float) -> list[_Step]:
        """One step of each running environment."""
        live = [e for e in range(self.recipe.n_envs) if self.running[e]]
        actions, q_values = {}, {}
        for w in self.widths:  # one forward pass for all the pursuers of each team size
            group = [e for e in live if self.envs[e].observation_size == w]
            if group:
                q = self.policy.q_values(np.concatenate([self.obs[e] for e in group]))
                chosen = epsilon_greedy(q, epsilon, self.state.rng)
                actions.update(zip(group, np.split(chosen, len(group))))
                q_values.update(zip(group, np.split(q, len(group))))
        steps = []
        for e in live:
            env, a = self.envs[e], actions[e]
            if self.shield is None:
                next_obs, rewards, terminated, truncated, info = env.step(a)
            else:  # the replay stores the actions taken
                safe, (next_obs, rewards, terminated, truncated, info) = shielded_step(env, q_values[e], self.shield, a)
                a = safe.actions
            if self.view is not None and e == live[0] and self.view.wants_frame():
                self.view.publish(env.snapshot(), f"training: episode {self.state.episodes + 1}, epsilon {epsilon:.2f}")
            steps.append(_Step(e, self.obs[e], a, rewards, next_obs, info, terminated or truncated))
            self.obs[e] = next_obs
            self.state.env_steps += 1
        return steps

    def store(self, steps: list[_Step]) -> dict[int, list[tuple]]:
        """The steps' scaled rewards, through the n-step windows: returns the transitions
        that these complete, by observation width, for learn() to add to the replays."""
        transitions: dict[int, list] = {w: [] for w in self.widths}
        reward_std, clip = self.state.reward_std, self.recipe.reward_clip
        for step in steps:
            self.returns[step.env] += float(step.rewards.mean())
            acted = np.flatnonzero(step.info["active"])
            reward_std.update(step.rewards[acted])
            scaled = np.clip(step.rewards / reward_std.std, -clip, clip)
            width_rows = transitions[self.envs[step.env].observation_size]
            for i in acted:
                width_rows += self.nstep.add((step.env, i), step.obs[i], step.actions[i], scaled[i], step.next_obs[i],
                                             step.info["newly_captured"][i])
        return transitions

    def end_episode(self, step: _Step, epsilon: float) -> None:
        """An episode's metrics, per-episode updates and checkpoint; then its environment
        starts the next one, unless the block's last episodes are all under way."""
        state, recipe = self.state, self.recipe
        state.episodes += 1
        self.in_flight -= 1
        self.recent.append(step.info["outcome"] == "success")
        self.metrics.write({
            "episode": state.episodes, "outcome": step.info["outcome"], "steps": step.info["step"],
            "return": round(self.returns[step.env], 3),
            "epsilon": round(epsilon, 4), "loss": None if math.isnan(self.loss) else round(self.loss, 5),
            "updates": self.learner.updates, "replay": self.stored(), "wall_s": round(self.wall_s(), 1)})
        self.bar.update(1)
        if recipe.updates_per_episode and self.stored() >= recipe.learning_starts:
            self.update(recipe.updates_per_episode)
        if state.episodes % self.config.checkpoint_every == 0:
            state.wall_s = self.wall_s()
            _checkpoint(self.run, self.config, self.policy, state, self.metrics)
        if state.episodes + self.in_flight < self.block_end:
            self.start(step.env)
            self.in_flight += 1
        else:
            self.running[step.env] = False

    def learn(self, transitions: dict[int, list[tuple]]) -> None:
        """A step's transitions into the replays, then the recipe's updates for the step."""
        # They go in only after end_episode, whose metrics and per-episode updates therefore
        # see the replays as they were before the step.
        for w, new in transitions.items():
            if new:
                o, a, r, o2, d = zip(*new)
                self.replays[w].add_batch(np.array(o), np.array(a), np.array(r, dtype=np.float32), np.array(o2),
                                          np.array(d, dtype=np.float32))
        recipe, state = self.recipe, self.state
        if recipe.updates_per_step and self.stored() >= recipe.learning_starts:
            state.update_credit += recipe.updates_per_step
            count = int(state.update_credit)
            state.update_credit -= count
            self.update(count)

    def update(self, count: int) -> None:
        """count updates of the learner, each on a batch from the replays."""
        recipe, learner, state = self.recipe, self.learner, self.state
        beta = linear(recipe.beta_start, recipe.beta_end, state.episodes / recipe.episodes)
        if recipe.lr_end is not None:
            learner.set_learning_rate(linear(recipe.lr, recipe.lr_end, state.episodes / recipe.episodes))
        refreshes = learner.updates // ACT_REFRESH_UPDATES
        if learner.updates == 0 and self.compile and count:
            self.say("compiling the learner's update (once, about 10-40 s)")
        for _ in range(count):
            replay = self.replays[self.widths[0]]
            if len(self.widths) > 1:  # each batch from one team size, drawn in proportion to its share
                shares = np.array([len(self.replays[w]) for w in self.widths], dtype=float)
                replay = self.replays[self.widths[state.rng.choice(len(self.widths), p=shares / shares.sum())]]
            indices, batch, weights = replay.sample(recipe.batch_size, beta, state.rng)
            td, self.loss = learner.update(batch, weights)
            replay.update_priorities(indices, td)
        # The acting copy of the weights lags by up to ACT_REFRESH_UPDATES: copying them
        # costs more than an update. Nothing acts during a burst of updates (the paper's
        # 1000 after an episode), so the copy is made once, after it.
        if learner.updates // ACT_REFRESH_UPDATES > refreshes:
            self.policy.refresh()
        if refreshes == 0 and learner.updates:
            self.say("")

    def show_progress(self, epsilon: float) -> None:
        now = time.perf_counter()
        if now - self.last_t <= 2.0:
            return
        if self.stored() < self.recipe.learning_starts:
            self.say(f"filling the replay before learning: {self.stored()} of {self.recipe.learning_starts}")
        updates_per_s = (self.learner.updates - self.last_updates) / (now - self.last_t)
        self.bar.set_postfix(success=f"{100 * np.mean(self.recent):.0f}%" if self.recent else "-",
                             eps=f"{epsilon:.2f}", loss=f"{self.loss:.3f}", upd_s=f"{updates_per_s:.0f}",
                             refresh=False)
        self.last_t, self.last_updates = now, self.learner.updates

    def end_block(self) -> None:
        """Save the resume state, every environment being at an episode boundary."""
        state = self.state
        state.wall_s = self.wall_s()
        # A resumed run acts with the saved weights, so the uninterrupted one must too.
        self.policy.refresh()
        if state.episodes == self.recipe.episodes and state.episodes % self.config.checkpoint_every:
            # Every run ends with an evaluated checkpoint (and so best.pt and progress.png),
            # however short; saved in the state, so a resumed run knows its best.
            self.say("evaluating the last checkpoint")
            _checkpoint(self.run, self.config, self.policy, state, self.metrics)
            self.say("")
        self.metrics.flush()
        _save_state(self.run, state, self.learner, self.replays)

    def close(self) -> None:
        self.bar.close()
        self.metrics.close()

    def stored(self) -> int:
        return sum(len(replay) for replay in self.replays.values())

    def wall_s(self) -> float:
        """Training time over all of the run's sessions."""
        return self.wall_at_start + time.perf_counter() - self.session_start

    def say(self, phase: str) -> None:
        """What the run is doing when it is not playing episodes, beside the progress bar."""
        self.bar.set_description_str(phase, refresh=True)


def _check_overrides(recipe: Recipe) -> None:
    """The recipe fields `dacoop train` lets a user set, checked with the field named."""
    if recipe.episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {recipe.episodes}")
    if recipe.updates_per_step < 0:
        raise ValueError(f"updates_per_step must be at least 0, got {recipe.updates_per_step}")
    if not 0.0 <= recipe.epsilon_start <= 1.0:
        raise ValueError(f"epsilon_start must be between 0 and 1, got {recipe.epsilon_start}")
    for name, value in (("lr", recipe.lr), ("lr_end", recipe.lr_end)):
        if value is not None and not value > 0.0:
            raise ValueError(f"{name} must be above 0, got {value}")
    if recipe.value_warmup_updates < 0:
        raise ValueError(f"value_warmup_updates must be at least 0, got {recipe.value_warmup_updates}")
    if not 0.0 < recipe.gamma < 1.0:
        raise ValueError(f"gamma must be between 0 and 1 (both excluded), got {recipe.gamma}")


EXTENSIBLE = ("episodes", "updates_per_step")
"""Recipe fields a resumed run may change: train longer, or with more updates per step."""


def _extension(run: Path, saved: TrainConfig, config: TrainConfig) -> dict:
    """What a resume changes, {field: [old, new]}; anything but the EXTENSIBLE fields is refused."""
    # The folder may have been moved or copied since: "out" is where it is now.
    fixed = {"recipe": None, "out": None}
    if {**dataclasses.asdict(config), **fixed} != {**dataclasses.asdict(saved), **fixed}:
        raise ValueError(f"{run}: resume with the run's own configuration (config.json), not a new one")
    old, new = dataclasses.asdict(saved.recipe), dataclasses.asdict(config.recipe)
    changes = {k: [old[k], new[k]] for k in old if old[k] != new[k]}
    refused = sorted(set(changes) - set(EXTENSIBLE))
    if refused:
        raise ValueError(f"{run}: a resumed run may change only {', '.join(EXTENSIBLE)} of its recipe, "
                         f"not {', '.join(refused)}")
    return changes


def _checkpoint(run: Path, config: TrainConfig, policy: Policy, state: _State, metrics) -> None:
    seed = 1_000_000 + config.seed
    result = evaluate_policy(policy, config, config.eval_episodes, seed) if config.eval_episodes else {}
    success = result.get("success")
    path = run / "checkpoints" / f"ep{state.episodes:06d}.pt"
    save_checkpoint(path, policy.network, _metadata(config, state, success))
    metrics.write({"checkpoint": path.name, "episode": state.episodes, "eval": result,
                   "wall_s": round(state.wall_s, 1)})
    metrics.flush()
    if success is not None and success > state.best_success:
        state.best_success = success
        save_checkpoint(run / "best.pt", policy.network, _metadata(config, state, success))
    _plot_progress(run, config)


def _plot_progress(run: Path, config: TrainConfig) -> None:
    """RUN/progress.png, redrawn at each checkpoint; a figure that fails warns and training goes on."""
    from dacoop.learning.report import run_progress

    title = (f"{run.name}: recipe {config.recipe.name}, seed {config.seed}, {config.action_space} actions, "
             f"arena {config.arena}, {config.n_pursuers} pursuers")
    try:
        run_progress(run, title, run / "progress.png")
    except Exception as error:  # a figure is worth less than the run
        warnings.warn(f"{run / 'progress.png'}: not drawn ({type(error).__name__}: {error})", stacklevel=2)


class _Metrics:
    """metrics.jsonl, and TensorBoard scalars beside it when TensorBoard is installed.

    Opened at `episodes`, both drop what a killed run wrote past it (the resumed run plays
    those episodes again).
    """

    def __init__(self, run: Path, episodes: int):
        path = run / "metrics.jsonl"
        if path.exists():
            kept = [entry for entry in read_metrics(run) if entry.get("episode", 0) <= episodes]
            with atomic_file(path) as f:
                f.write("".join(json.dumps(entry) + "\n" for entry in kept).encode())
        # Line-buffered: each episode's line is in the file as it ends, for the live curve of
        # `train --view` and anyone who tails the run (one small write an episode costs nothing).
        self.file = open(path, "a", buffering=1)
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            self.board = None
        else:
            self.board = SummaryWriter(str(run / "tensorboard"), purge_step=episodes + 1)

    def write(self, entry: dict) -> None:
        self.file.write(json.dumps(entry) + "\n")
        if self.board is None:
            return
        if "outcome" in entry:
            scalars = {"train/success": float(entry["outcome"] == "success"), "train/steps": entry["steps"],
                       "train/epsilon": entry["epsilon"], "train/loss": entry["loss"]}
        else:
            scalars = {f"eval/{k}": v for k, v in entry.get("eval", {}).items()}
        for tag, value in scalars.items():
            if value is not None:
                self.board.add_scalar(tag, value, entry["episode"])

    def flush(self) -> None:
        self.file.flush()
        if self.board is not None:
            self.board.flush()

    def close(self) -> None:
        self.file.close()
        if self.board is not None:
            self.board.close()
