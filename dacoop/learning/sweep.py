"""Sweeps: a grid of training runs on Ray Tune, each run's policy evaluated, and one table and
one figure of them over their seeds.

A spec is a small JSON file (``sweeps/*.json``, docs/sweeps.md)::

    {"grid": {"recipe": ["fast"], "lr": [0.0003, 0.001], "seed": [0, 1, 2]},
     "evaluation": {"arena": "validation", "episodes": 1000, "seed": 1000},
     "resources": {"cpu": 1}}

Each key of the grid is a `dacoop train` option without its dashes (all but --out, --resume,
--view and --quiet), each value one it takes (true or false for a switch, a list for --teams or
--train-arenas, null for its default), and every combination of the values is one trial: a run
folder made exactly as `dacoop train` with those options would make it, then its policy
(best.pt, or last.pt where no checkpoint was scored) evaluated as "evaluation" says, on an
arena or a suite (episodes and seed as `dacoop eval` takes them). The whole spec is checked,
every grid value parsed as the command line would parse it, before anything starts.

The sweep folder holds ``spec.json``, ``tune/`` (Tune's experiment: the same command again
restores it, after a kill too), ``runs/NAME/`` (the run folders, each with the evaluation that
`dacoop eval --json` would write, ``sweep-eval.json``) and, once every trial has ended,
``sweep.md``, ``sweep.json`` and ``sweep.png``: each grid point (its options but the seed) with
its seeds' success, their mean, spread and the 95 % interval of the mean. A failed trial is
tried once more, from what its run folder saved, while the others go on; one that fails again
is listed there with its error.
"""

from __future__ import annotations

import argparse
import difflib
import itertools
import json
import math
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import wait as wait_for
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import RAY_MISSING, EnvSpec, evaluate, ray_session, wilson_interval
from dacoop.control.suites import load_suite, play_suite, suite_json
from dacoop.files import read_user_text, safe_file_name
from dacoop.learning.report import _pyplot, checkpoint_evals
from dacoop.learning.runs import TrainConfig
from dacoop.sim.arena import load_arena, validation_problems

EVAL_FILE = "sweep-eval.json"
REPORT_EVERY_S = 10.0
"""How often a trial looks for new checkpoint evaluations in its run folder to report."""


class _Data(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Evaluation(_Data):
    """How each trial's policy is evaluated: in an arena, or over a suite's cases."""

    arena: str = Field("training", description="a shipped arena's name or an arena file")
    pursuers: int | None = Field(None, ge=1, le=20, description="team size (default: the arena's)")
    suite: str | None = Field(None, description="a suite file (suites/*.json) instead of arena and pursuers")
    episodes: int | None = Field(None, ge=1, description="default 1000, or the suite's")
    seed: int | None = Field(None, ge=0, description="default 0, or the suite's")

    @model_validator(mode="after")
    def _arena_or_suite(self) -> Evaluation:
        if self.suite is not None and {"arena", "pursuers"} & self.model_fields_set:
            raise ValueError("give either suite or arena (and pursuers)")
        return self


class Resources(_Data):
    """What Ray reserves for each trial."""

    cpu: float = Field(1.0, gt=0)
    gpu: float = Field(0.0, ge=0)


class SweepSpec(_Data):
    description: str = ""
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]]
    evaluation: Evaluation = Evaluation()
    resources: Resources = Resources()


class SweepError(ValueError):
    """A spec that cannot be swept, with its file and field named."""


@dataclass(frozen=True)
class Trial:
    name: str
    point: dict
    """The grid's values for this trial, as the spec gives them."""
    config: TrainConfig
    settings: dict
    """train()'s keyword arguments besides the configuration (compile, threads)."""


@dataclass(frozen=True)
class Sweep:
    spec_path: Path
    spec: SweepSpec
    folder: Path
    trials: tuple[Trial, ...]

    def describe(self) -> str:
        lines = [f"{self.spec_path}: {len(self.trials)} trials into {self.folder}"]
        lines += [f"  {trial.name}: " + " ".join(word for option, value in trial.point.items()
                                                 for word in option_words(option, value)) for trial in self.trials]
        return "\n".join(lines)


def load_spec(path: str | Path) -> SweepSpec:
    """The spec in a file, its fields checked (not yet the grid's options: load_sweep)."""
    path = Path(path)
    text = read_user_text(path)  # (a file that cannot be read is a UserFileError naming it)
    try:
        return SweepSpec.model_validate_json(text)
    except ValidationError as error:
        # (field "" where the whole file is wrong: not JSON, or not an object)
        lines = (": ".join(filter(None, (str(path), field, reason))) for field, reason in validation_problems(error))
        raise SweepError("\n".join(lines)) from None


def varying(spec: SweepSpec) -> list[str]:
    """The options given more than one value: they name the trials and the grid points."""
    return [option for option, values in spec.grid.items() if len(values) > 1]


def _text(value) -> str:
    """A grid value as the command line writes it (a list as its items separated by commas),
    null as the option's default."""
    if isinstance(value, list):
        return ",".join(str(item) for item in value)
    return "default" if value is None else json.dumps(value) if isinstance(value, bool) else str(value)


def option_words(option: str, value) -> list[str]:
    """The command-line words of a grid value: true gives the switch alone, false and null nothing."""
    if value is True:
        return [f"--{option}"]
    if value is False or value is None:
        return []
    return [f"--{option}", _text(value)]


def _parse(options: argparse.ArgumentParser, point: dict, where: str) -> argparse.Namespace:
    try:
        args, extra = options.parse_known_args([word for option, value in point.items()
                                                for word in option_words(option, value)])
    except argparse.ArgumentError as error:
        raise SweepError(f"{where}: {error}") from None
    if extra:
        raise SweepError(f"{where}: {' '.join(extra)!r} is not a value of this option")
    return args


def load_sweep(path: str | Path, out: str | None, options: argparse.ArgumentParser,
               to_job: Callable[[argparse.Namespace, str], tuple[TrainConfig, dict]]) -> Sweep:
    """The spec in a file and its trials, everything checked before anything starts.

    options: the `dacoop train` options a grid may set (a parser that raises ArgumentError);
    to_job: what `dacoop train` makes of their values: a run's configuration and train()'s settings.
    """
    path = Path(path)
    spec = load_spec(path)
    known = sorted(o[2:] for action in options._actions for o in action.option_strings if o.startswith("--"))
    for option, values in spec.grid.items():
        if option not in known:
            close = difflib.get_close_matches(option, known, n=2, cutoff=0.6)
            hint = f" (did you mean {' or '.join(close)}?)" if close else ""
            raise SweepError(f"{path}: grid.{option}: not a `dacoop train` option a sweep can set{hint}")
        for i, value in enumerate(values):
            _parse(options, {option: value}, f"{path}: grid.{option}[{i}]")
    _check_evaluation(path, spec.evaluation)
    folder = Path(out or Path("runs") / f"sweep-{safe_file_name(path.stem)}").resolve()
    points = [dict(zip(spec.grid, values)) for values in itertools.product(*spec.grid.values())]
    digits = len(str(len(points) - 1))
    trials = []
    for i, point in enumerate(points):
        name = safe_file_name(f"{i:0{digits}d}" + "".join(f"_{option}-{_text(point[option])}"
                                                          for option in varying(spec)))
        config, settings = to_job(_parse(options, point, f"{path}: grid"), str(folder / "runs" / name))
        trials.append(Trial(name, point, config, settings))
    return Sweep(path, spec, folder, tuple(trials))


def _check_evaluation(path: Path, evaluation: Evaluation) -> None:
    try:
        if evaluation.suite is not None:
            load_suite(evaluation.suite)
        else:
            arena = load_arena(evaluation.arena)
            if evaluation.pursuers is not None:
                arena.check_pursuers(evaluation.pursuers)
    except ValueError as error:  # ArenaError, SuiteError
        raise SweepError(f"{path}: evaluation: {error}") from None


def evaluate_run(run: Path, evaluation: Evaluation) -> dict:
    """A run's policy evaluated as the spec says, written to RUN/sweep-eval.json as `dacoop eval
    --json` would write it; returns its successes and episodes, all cases together."""
    policy = run / "best.pt" if (run / "best.pt").exists() else run / "last.pt"
    controller = ControllerSpec("policy", policy=str(policy))
    if evaluation.suite is not None:
        suite, results = play_suite(evaluation.suite, controller, episodes=evaluation.episodes, seed=evaluation.seed)
        (run / EVAL_FILE).write_text(json.dumps(suite_json(suite, results), indent=2) + "\n")
    else:
        env = EnvSpec(evaluation.arena, evaluation.pursuers, action_space=controller.action_space(),
                      observation=controller.observation())
        results = [evaluate(env, controller, evaluation.episodes or 1000, seed=evaluation.seed or 0)]
        results[0].write_json(run / EVAL_FILE)
    return {"successes": sum(r.count("success") for r in results), "episodes": sum(len(r.episodes) for r in results)}


def sweep_trial(params: dict, trials: dict[str, Trial], evaluation: Evaluation, cwd: str) -> None:
    """One trial, in a Ray worker: train its run (reporting each checkpoint's evaluation as it
    comes), evaluate the run's policy, report that."""
    from ray import tune

    from dacoop.learning.train import train  # (here: the driver never trains, nor needs torch)

    trial = trials[params["trial"]]
    os.chdir(cwd)  # the spec's relative paths are the sweep command's, as on `dacoop train`'s command line
    run = Path(trial.config.out)
    start = time.perf_counter()
    # A retried trial, or one of a resumed sweep, goes on from what its run folder saved.
    resume = (run / "config.json").exists()
    with ThreadPoolExecutor(1) as pool:  # train() has no hook: its metrics file tells how it goes
        training = pool.submit(train, trial.config, resume=resume, progress=False, **trial.settings)
        reported = 0
        while not wait_for([training], timeout=REPORT_EVERY_S).done:
            evals = checkpoint_evals(run) if (run / "metrics.jsonl").exists() else []
            for entry in evals[reported:]:
                tune.report({"episode": entry["episode"], "checkpoint_success": entry["eval"]["success"]})
            reported = max(reported, len(evals))
        training.result()
    train_s = time.perf_counter() - start
    counts = evaluate_run(run, evaluation)
    tune.report({"success": counts["successes"] / counts["episodes"], **counts, "train_s": round(train_s, 1),
                 "eval_s": round(time.perf_counter() - start - train_s, 1)})


def _claim(sweep: Sweep) -> None:
    """The sweep folder's spec.json: written on the first start, the same on a resume."""
    saved, text = sweep.folder / "spec.json", sweep.spec.model_dump_json(indent=2) + "\n"
    if saved.exists() and read_user_text(saved) != text:
        raise SweepError(f"{sweep.folder} holds the sweep of another spec ({saved}); give another --out")
    sweep.folder.mkdir(parents=True, exist_ok=True)
    saved.write_text(text)


def run_sweep(sweep: Sweep, address: str | None = None) -> int:
    """Run (or resume) the sweep on a local Ray, or on the cluster at address; write its table
    and figure once every trial has ended. 0 if every trial finished, 1 if one failed twice,
    130 if the sweep was stopped before the end (the same command resumes it)."""
    try:
        from ray import tune
    except ImportError:
        raise RuntimeError(RAY_MISSING) from None
    _claim(sweep)
    experiment = sweep.folder / "tune"
    again = f"dacoop sweep {sweep.spec_path} --out {sweep.folder}"
    try:
        with ray_session(address):
            trials = {t.name: t for t in sweep.trials}
            trainable = tune.with_resources(
                tune.with_parameters(sweep_trial, trials=trials, evaluation=sweep.spec.evaluation, cwd=os.getcwd()),
                {"cpu": sweep.spec.resources.cpu, "gpu": sweep.spec.resources.gpu})
            if tune.Tuner.can_restore(experiment):
                print(f"dacoop sweep: resuming the sweep in {sweep.folder}", flush=True)
                tuner = tune.Tuner.restore(str(experiment), trainable, restart_errored=True)
            else:
                tuner = tune.Tuner(trainable, param_space={"trial": tune.grid_search([t.name for t in sweep.trials])},
                                   run_config=tune.RunConfig(name=experiment.name, storage_path=str(sweep.folder),
                                                             failure_config=tune.FailureConfig(max_failures=1)))
            # SIGTERM stops the sweep as Ctrl-C does: Tune then saves its state a last time and returns.
            previous = signal.signal(signal.SIGTERM, lambda *_: signal.raise_signal(signal.SIGINT))
            try:
                grid = tuner.fit()
            finally:
                signal.signal(signal.SIGTERM, previous)
    except KeyboardInterrupt:  # Ctrl-C before Tune ran, or a second one: Tune's state is the one it saved last
        print(f"\ndacoop sweep: interrupted; `{again}` resumes it", flush=True)
        return 130
    if any(result.error is None and "success" not in result.metrics for result in grid):
        print(f"dacoop sweep: stopped before every trial ended; `{again}` resumes it", flush=True)
        return 130
    results = {result.config["trial"]: result for result in grid}  # (a trial that never started has none)
    summary = summarize(sweep, {name: r.metrics for name, r in results.items() if r.error is None},
                        {name: f"{_reason(r.error)} ({Path(r.path).relative_to(sweep.folder) / 'error.txt'})"
                         for name, r in results.items() if r.error is not None})
    write_outputs(sweep, summary)
    print(table(sweep, summary))
    print(f"wrote {sweep.folder / 'sweep.md'}, sweep.json and sweep.png", flush=True)
    return 1 if summary["failed"] else 0


def _reason(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[-1] if lines else type(error).__name__  # a Ray task error's last line is the trial's own


T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
       2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
"""Student's t, two-sided 95 %, for 1 to 30 degrees of freedom (beyond: the normal's 1.96)."""


def mean_interval(values: list[float]) -> dict:
    """The mean of seeds' values, their standard deviation and range, and the 95 % t interval
    of the mean (None with one seed)."""
    n, mean = len(values), float(np.mean(values))
    if n < 2:
        return {"mean": mean, "sd": None, "range": [min(values), max(values)], "ci95": None}
    sd = float(np.std(values, ddof=1))
    half = (T95[n - 2] if n - 1 <= len(T95) else 1.96) * sd / math.sqrt(n)
    return {"mean": mean, "sd": sd, "range": [min(values), max(values)],
            "ci95": [max(0.0, mean - half), min(1.0, mean + half)]}


def summarize(sweep: Sweep, finished: dict[str, dict], failed: dict[str, str]) -> dict:
    """sweep.json: the grid points (options but the seed), each with its finished seeds."""
    points: dict[str, dict] = {}
    for trial in sweep.trials:
        options = {k: v for k, v in trial.point.items() if k != "seed"}
        label = ", ".join(f"{k} {_text(options[k])}" for k in varying(sweep.spec) if k in options) or "all"
        point = points.setdefault(json.dumps(options, sort_keys=True),
                                  {"label": label, "options": options, "trials": []})
        if trial.name in finished:
            counts = finished[trial.name]
            k, n = counts["successes"], counts["episodes"]
            point["trials"].append({"name": trial.name, "seed": trial.config.seed, "success": k / n,
                                    "ci95": list(wilson_interval(k, n)), "successes": k, "episodes": n,
                                    "train_s": counts["train_s"], "eval_s": counts["eval_s"],
                                    "run": str(Path(trial.config.out).relative_to(sweep.folder))})
    for point in points.values():
        point["success"] = mean_interval([t["success"] for t in point["trials"]]) if point["trials"] else None
    return {"spec": str(sweep.spec_path), "evaluation": sweep.spec.evaluation.model_dump(),
            "points": list(points.values()),
            "failed": [{"name": name, "error": error} for name, error in failed.items()]}


def _pct(value: float) -> str:
    return f"{100 * value:.1f} %"


def table(sweep: Sweep, summary: dict) -> str:
    """The markdown table of sweep.md: one line per grid point."""
    lines = ["| grid point | seeds | mean success | sd | range | 95 % interval of the mean | each seed (95 % Wilson) |",
             "|---|---|---|---|---|---|---|"]
    for point in summary["points"]:
        s, trials = point["success"], point["trials"]
        if s is None:
            lines.append(f"| {point['label']} | none finished | - | - | - | - | - |")
            continue
        sd = "-" if s["sd"] is None else f"{100 * s['sd']:.1f}"
        ci = "-" if s["ci95"] is None else f"{_pct(s['ci95'][0])} - {_pct(s['ci95'][1])}"
        each = ", ".join(f"{t['seed']}: {_pct(t['success'])} ({100 * t['ci95'][0]:.1f}-{100 * t['ci95'][1]:.1f})"
                         for t in trials)
        lines.append(f"| {point['label']} | {', '.join(str(t['seed']) for t in trials)} | {_pct(s['mean'])} | {sd} | "
                     f"{_pct(s['range'][0])} - {_pct(s['range'][1])} | {ci} | {each} |")
    return "\n".join(lines)


def figure(summary: dict, out: Path) -> None:
    """Each grid point's seeds (dots, with their Wilson intervals over the evaluation episodes)
    and, where it has several, their mean with its 95 % interval."""
    plt = _pyplot()
    points = summary["points"]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(points) + 2), 4))
    labelled = set()  # one legend entry each

    def label(text: str) -> str | None:
        first = text not in labelled
        labelled.add(text)
        return text if first else None

    for x, point in enumerate(points):
        for t in point["trials"]:
            y, (low, high) = 100 * t["success"], t["ci95"]
            ax.errorbar([x], [y], yerr=[[y - 100 * low], [100 * high - y]], fmt="o", color="tab:blue", alpha=0.6,
                        capsize=2, label=label("a seed, 95 % Wilson interval"))
        s = point["success"]
        if s is not None and s["ci95"] is not None:
            (low, high), mean = s["ci95"], s["mean"]
            ax.errorbar([x + 0.15], [100 * mean], yerr=[[100 * (mean - low)], [100 * (high - mean)]],
                        fmt="D", color="black", capsize=4, label=label("mean of the seeds, 95 % interval"))
    ax.set_xlim(-0.5, len(points) - 0.5)
    ax.set_xticks(range(len(points)), [point["label"] for point in points], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{Path(summary['spec']).name}:\nsuccess of each grid point over its seeds", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def write_outputs(sweep: Sweep, summary: dict) -> None:
    """sweep.json, sweep.png and sweep.md (the table and the figure, to cite from a results page)."""
    folder = sweep.folder
    (folder / "sweep.json").write_text(json.dumps(summary, indent=2) + "\n")
    figure(summary, folder / "sweep.png")
    e = sweep.spec.evaluation
    if e.suite:
        episodes = "the suite's number of episodes" if e.episodes is None else f"{e.episodes} episodes"
        seed = "the suite's seed" if e.seed is None else f"seed {e.seed}"
        how = f"over the cases of suite {e.suite} ({episodes} per case, {seed})"
    else:
        team = f", {e.pursuers} pursuers" if e.pursuers else ""
        how = f"in arena {e.arena}{team} ({e.episodes or 1000} episodes, seed {e.seed or 0})"
    runs = " ".join(f"--run {t['name']}={folder / t['run']}" for p in summary["points"] for t in p["trials"])
    lines = [f"# Sweep {sweep.spec_path.name}", "", *([sweep.spec.description, ""] if sweep.spec.description else []),
             (f"Made by `dacoop sweep {sweep.spec_path} --out {folder}`: {len(sweep.trials)} trials, each a "
              f"`dacoop train` run folder in `runs/`, whose policy was evaluated {how}. For each grid point: the "
              "success of its seeds, their mean, standard deviation and range, and the 95 % interval of the mean "
              "(Student's t over the seeds); each seed's success with its 95 % Wilson interval over its "
              "evaluation episodes."), "", table(sweep, summary), "", "![sweep](sweep.png)", ""]
    if summary["failed"]:
        lines += ["Failed twice (the same command tries them again):", ""]
        lines += [f"- {f['name']}: {f['error']}" for f in summary["failed"]] + [""]
    lines += [f"The runs' learning curves: `dacoop report {runs} --out {folder / 'report'}`", ""]
    (folder / "sweep.md").write_text("\n".join(lines))
