"""A training run's folder: its configuration, metrics and resume state, as files.

A run folder holds ``config.json`` (everything needed to rerun it), ``metrics.jsonl`` (one
line per episode, plus one per evaluation; the same as TensorBoard scalars in ``tensorboard/``
when TensorBoard is installed), ``checkpoints/epNNNNNN.pt`` (policy files every
``checkpoint_every`` episodes, each evaluated greedily as training goes), ``best.pt``,
``progress.png`` (redrawn at each checkpoint) and ``state/`` (what ``--resume`` needs).
The resume state is saved every ``state_every`` episodes at a point where no episode is in
flight (environments that finish wait for the others), into files of its own that
``state/loop.json``, written last, names; so a resumed run continues exactly as the
uninterrupted one would have, and a kill at any moment, even while saving, loses the
episodes since the last save, never the run.

Both ``dacoop.learning.train`` (which writes them) and ``dacoop.learning.report`` (which reads
them) use this module, so neither imports the other for its files.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from dacoop.files import MAX_FILE_BYTES, UserFileError, inside, read_user_text


@dataclass(frozen=True)
class Recipe:
    """Learner settings; every field is saved in the run's config.json."""

    name: str
    episodes: int
    """Training episodes in all."""
    n_envs: int
    """Environments stepped together (one forward pass for all their pursuers)."""
    replay_capacity: int
    learning_starts: int
    """Transitions in the replay before the first update."""
    updates_per_episode: int
    """Updates after each finished episode (the paper's schedule); 0 to use updates_per_step."""
    updates_per_step: float
    """Updates after each step of all environments together (may be fractional)."""
    n_step: int
    epsilon_decay_episodes: int
    epsilon_start: float = 1.0
    epsilon_end: float = 0.01
    batch_size: int = 128
    lr: float = 3e-4
    lr_end: float | None = None
    """If set, the learning rate goes linearly from lr to this over the training episodes
    (to settle a policy that swings from checkpoint to checkpoint); None: lr throughout."""
    gamma: float = 0.99
    target_every: int = 200
    alpha: float = 0.6
    beta_start: float = 0.4
    beta_end: float = 1.0
    reward_clip: float = 10.0
    """Rewards are divided by the running std of all rewards seen and clipped to +-this."""
    value_warmup_updates: int = 0
    """The first updates change the value stream only (D3QNLearner's value_only_updates): to
    fine-tune a policy (--init) where its returns differ without reordering its choices."""


RECIPES = {
    "paper": Recipe("paper", episodes=8000, n_envs=1, replay_capacity=1_000_000, learning_starts=1_000_000,
                    updates_per_episode=1000, updates_per_step=0.0, n_step=1, epsilon_decay_episodes=4000),
    "fast": Recipe("fast", episodes=6000, n_envs=4, replay_capacity=300_000, learning_starts=20_000,
                   updates_per_episode=0, updates_per_step=1.0, n_step=3, epsilon_decay_episodes=1500,
                   epsilon_end=0.02),
    # Issue 28: many generated arenas and teams of 3 to 6 at once (TrainConfig.generalist()
    # sets the scan layout, the side actions, the teams and the arenas to go with it).
    "generalist": Recipe("generalist", episodes=6000, n_envs=8, replay_capacity=400_000, learning_starts=20_000,
                         updates_per_episode=0, updates_per_step=1.0, n_step=3, epsilon_decay_episodes=1500,
                         epsilon_end=0.02),
    # A first try: a few minutes on two cores, for a checkpoint, its evaluation and a curve;
    # the policy it leaves is far from a trained one.
    "smoke": Recipe("smoke", episodes=40, n_envs=2, replay_capacity=50_000, learning_starts=2_000,
                    updates_per_episode=0, updates_per_step=0.25, n_step=3, epsilon_decay_episodes=30,
                    epsilon_end=0.05),
}


GENERALIST = {"action_space": "dacoop-side", "observation": "scan", "teams": (3, 4, 5, 6), "generated_arenas": 1000}
"""The settings `--recipe generalist` implies, where the command line gives none."""


@dataclass(frozen=True)
class TrainConfig:
    out: str
    arena: str = "training"
    n_pursuers: int = 3
    action_space: str = "dacoop"
    seed: int = 0
    recipe: Recipe = RECIPES["fast"]
    checkpoint_every: int = 500
    state_every: int = 100
    eval_episodes: int = 100
    """Greedy evaluation episodes for each checkpoint (seed 1_000_000 + seed: not trained on)."""
    teams: tuple[int, ...] = ()
    """Team sizes for a policy meant for several: environment e has teams[e % len(teams)]
    pursuers, and each size has its own replay (its observations are as wide as its team).
    Empty: every environment has n_pursuers. Checkpoints are evaluated with n_pursuers."""
    train_arenas: tuple[str, ...] = ()
    """Arenas to train in: environment e plays train_arenas[e % len(train_arenas)]. Empty: every
    environment plays ``arena``. Checkpoints are evaluated in ``arena`` either way."""
    init: str | None = None
    """A policy file (or shipped name) whose weights start both networks, to fine-tune it;
    None: fresh weights."""
    shield: bool = False
    """Act through the safety shield (dacoop.control.shield), exploring actions included, and evaluate
    the checkpoints with it; the replay stores the actions taken."""
    observation: str = "paper"
    """The observation layout (dacoop.sim.observation.LAYOUTS): "paper", or "scan" (issue 28)."""
    generated_arenas: int = 0
    """If > 0, the environments play in the generator's first this many training arenas
    (dacoop.sim.generate.SEEDS["train"]) instead of train_arenas, each drawing a new one at every
    block of state_every episodes; the checkpoints are then evaluated on the selection arenas
    (SEEDS["select"]), episode k in the k-th with team size team_sizes()[k % len]."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        return cls(**{**data, "recipe": Recipe(**data["recipe"]), "teams": tuple(data.get("teams", ())),
                      "train_arenas": tuple(data.get("train_arenas", ()))})

    def team_sizes(self) -> tuple[int, ...]:
        """The environments' team sizes, one per environment."""
        sizes = self.teams or (self.n_pursuers,)
        return self._in_turn(sizes, f"teams: {len(sizes)} team sizes")

    def env_arenas(self) -> tuple[str, ...]:
        """The environments' arenas, one per environment."""
        arenas = self.train_arenas or (self.arena,)
        return self._in_turn(arenas, f"train_arenas: {len(arenas)} arenas")

    def _in_turn(self, values: tuple, what: str) -> tuple:
        """values handed to the recipe's environments in turn; what names them in the error."""
        n_envs = self.recipe.n_envs
        if len(values) > n_envs:
            raise ValueError(f"{what}, but the {self.recipe.name} recipe steps only "
                             f"{n_envs} environment{'s' * (n_envs != 1)}")
        return tuple(values[e % len(values)] for e in range(n_envs))


def load_config(run: str | Path) -> TrainConfig:
    """The configuration saved in a run folder."""
    path = Path(run) / "config.json"
    if not path.is_file():
        raise ValueError(f"{run}: not a run folder (it has no config.json)")
    try:
        return TrainConfig.from_dict(json.loads(read_user_text(path)))
    except UserFileError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError) as e:  # broken JSON, missing or unknown fields
        raise ValueError(f"{path}: not a run configuration ({type(e).__name__}: {e})") from None


METRICS_MAX_BYTES = 64 * MAX_FILE_BYTES
"""A run's metrics.jsonl grows by about 200 bytes an episode: 1 GB is about five million episodes."""


def read_metrics(run: str | Path) -> list[dict]:
    """The entries of a run's metrics.jsonl; a run being written (or killed) may end in half a
    line, which is left out."""
    lines = read_user_text(Path(run) / "metrics.jsonl", max_bytes=METRICS_MAX_BYTES).splitlines(keepends=True)
    return [json.loads(line) for line in lines if line.endswith("\n")]


def state_files(episodes: int | None, widths: list[int]) -> dict:
    """The names of one resume state's files (episodes None: as states were saved before they
    carried the episode count, with one learner.pt and replay.npz for good)."""
    tag = "" if episodes is None else f"-ep{episodes:06d}"
    replays = {str(w): f"replay{'' if len(widths) == 1 else f'-{w}'}{tag}.npz" for w in widths}
    return {"learner": f"learner{tag}.pt", "replays": replays}


def saved_state(run: str | Path, widths: list[int] | None = None) -> tuple[dict, Path, dict[int, Path]]:
    """A run's resume state: its counters (loop.json), its learner file and its replay files
    by observation width (widths: the run's, needed only for a state saved before states
    named their files). The files loop.json names must lie in the state folder: a run folder
    from elsewhere must not make a resume read any other file on disk."""
    folder = Path(run) / "state"
    path = folder / "loop.json"
    try:
        loop = json.loads(read_user_text(path))
        files = loop.get("files") or state_files(None, widths or [])
        named = {"learner": files["learner"]} | {f"replays.{w}": name for w, name in files["replays"].items()}
        widths_named = {int(w): f"replays.{w}" for w in files["replays"]}
    except UserFileError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError) as error:
        raise ValueError(f"{path}: not a resume state ({type(error).__name__}: {error})") from None
    resolved = {}
    for field, name in named.items():
        try:
            resolved[field] = inside(folder, name)
        except ValueError:
            raise ValueError(f"{path}: files.{field} is {name!r}, not a file inside {folder}") from None
    return loop, resolved["learner"], {width: resolved[field] for width, field in widths_named.items()}
