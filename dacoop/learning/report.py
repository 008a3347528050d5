"""Turn training runs and evaluations into a results page (results.md) and its PNG figures.

Reads each run's metrics.jsonl (the greedy evaluations of its checkpoints) and the JSON
files written by `dacoop eval --json` (named LABEL-ARENA-N.json, LABEL one of policy, d3qn,
shield_policy, shield_d3qn (the same through the safety shield), endgame_policy, endgame_d3qn
(through the shield with the endgame planner), modified). Usage:

    dacoop report --run DACOOP=runs/fast-s0 --evals runs/eval --out report [--ablation runs/ablate/ablation.json]

The project's own tables (docs/generated/) are made by scripts/report_docs.py.
"""

from __future__ import annotations

import argparse
import itertools
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from dacoop.files import read_user_text
from dacoop.learning.runs import load_config, read_metrics

# Spec section 8 (the paper's numbers).
PAPER_CURVE = {"DACOOP": [16, 35, 75, 87, 89, 92, 94], "D3QN": [8, 17, 47, 78, 88, 93, 93]}
PAPER_CURVE_EPISODES = [1000, 2000, 3000, 4000, 5000, 6000, 7000]
PAPER_PURSUERS = {"DACOOP": [94, 88, 93, 92], "D3QN": [93, 3, 4, 0], "modified APF": [14.6, 25, 22, 19]}
PAPER_ARENAS = {"DACOOP": (94, 58), "D3QN": (93, 40), "modified APF": (14.6, 0)}
SHIELDED = " + shield"
PLANNED = " + shield + endgame"
"""Label suffixes of a policy evaluated through the safety shield, and with the endgame
planner as well (not in the paper: their rows compare with the paper's policy without them)."""


def checkpoint_evals(run: Path) -> list[dict]:
    return [entry for entry in read_metrics(run) if "checkpoint" in entry and entry.get("eval")]


ROW_KEYS = ("policy", "shield_policy", "endgame_policy", "d3qn", "shield_d3qn", "endgame_d3qn", "modified", "apf")
"""The table rows an evaluation can fill: scripts/evaluate_all.py names its files KEY-ARENA-N.json."""


def _row_key(path: Path, data: dict) -> str | None:
    """Which row an evaluation fills: by its file name when scripts/evaluate_all.py named it,
    else by the controller its JSON names (a `dacoop eval --json` file as it is)."""
    named = path.stem.split("-")[0]
    if named in ROW_KEYS:
        return named
    controller = str(data.get("controller", ""))
    if controller.startswith("modified APF"):
        return "modified"
    if not controller.startswith("policy ("):
        return None
    base = "d3qn" if "heading actions" in controller else "policy"
    return f"endgame_{base}" if "+ endgame" in controller else f"shield_{base}" if "+ shield" in controller else base


def load_evals(folder: Path, warn=None) -> dict[tuple[str, str, int], dict]:
    """(row key, arena, pursuers) -> summary, from every JSON file in folder; each file left
    out is reported to warn (a function of one line) with the reason."""
    warn = warn or (lambda line: print(line, file=sys.stderr))
    out = {}
    for path in sorted(folder.glob("*.json")):
        try:
            data = json.loads(read_user_text(path))
        except ValueError as error:  # UserFileError and JSONDecodeError alike
            warn(f"dacoop report: skipped {path}: {error}")
            continue
        if not isinstance(data, dict) or not {"success", "arena", "n_pursuers"} <= data.keys():
            warn(f"dacoop report: skipped {path}: not a `dacoop eval --json` summary")
            continue
        key = _row_key(path, data)
        if key is None:
            warn(f"dacoop report: skipped {path}: its controller {data.get('controller')!r} fills no table row")
            continue
        cell = (key, data["arena"], data["n_pursuers"])
        if cell in out:  # two policies of one kind in one folder: the table cannot tell them apart
            warn(f"dacoop report: skipped {path}: {out[cell]['source']} fills the same cell "
                 f"({key}, {cell[1]}, {cell[2]} pursuers)")
            continue
        out[cell] = {**data, "source": str(path)}
    return out


def _pyplot():
    """matplotlib's pyplot on its file-only backend, imported only when a figure is made."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def evaluated_in(config) -> str:
    """Where a run's checkpoints are scored, in words (dacoop.learning.train.evaluate_policy)."""
    if config.generated_arenas:
        return f"the selection arenas, teams of {', '.join(map(str, sorted(set(config.team_sizes()))))} in turn"
    return f"arena {config.arena}, {config.n_pursuers} pursuers"


def learning_curve(runs: dict[str, Path], configs: dict, apf_success: float | None, out: Path) -> None:
    """Each run's checkpoints' greedy success against training episodes and against wall time,
    with the paper's curves where the runs are scored as the paper's were (arena (a), 3 pursuers)."""
    plt = _pyplot()
    fig, (by_episode, by_time) = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={"width_ratios": (3, 2)})
    for label, run in runs.items():
        rows = checkpoint_evals(run)
        success = [100 * r["eval"]["success"] for r in rows]
        line, = by_episode.plot([r["episode"] for r in rows], success, "o-", label=f"{label} (ours)")
        by_time.plot([r["wall_s"] / 3600 for r in rows], success, "o-", color=line.get_color())
    places = sorted({evaluated_in(config) for config in configs.values()})
    if places == ["arena training, 3 pursuers"]:
        for label, values in PAPER_CURVE.items():
            by_episode.plot(PAPER_CURVE_EPISODES, values, "--", alpha=0.6, label=f"{label} (paper)")
        if apf_success is not None:
            by_episode.axhline(100 * apf_success, color="grey", linestyle=":", label="modified APF (ours)")
    by_time.set_xlabel("wall time (h, on the machine that trained it)")
    by_time.set_ylim(0, 100)
    by_time.grid(alpha=0.3)
    by_episode.set_xlabel("training episodes")
    by_episode.set_ylabel("success rate (%)")
    by_episode.set_ylim(0, 100)
    by_episode.grid(alpha=0.3)
    by_time.legend(*by_episode.get_legend_handles_labels(), fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    title = "; ".join(places) if len(places) < 3 else "each run where it is scored"
    fig.suptitle(f"Greedy success of each checkpoint: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _save_over_episodes(fig, ax, ylabel: str, title: str, out: Path) -> None:
    """Finish and write a figure of percentages against training episodes."""
    ax.set_xlabel("training episodes")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    # Beside the plot, not on it: with several runs a legend inside covers their points.
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    _pyplot().close(fig)


def rolling_success(successes: list[bool], window: int) -> np.ndarray:
    """Share of successes among each episode and the window - 1 before it (fewer at the start)."""
    wins = np.cumsum(successes, dtype=float)
    before = np.concatenate([np.zeros(window), wins])[: len(wins)]
    return (wins - before) / np.minimum(np.arange(1, len(wins) + 1), window)


def run_progress(run: Path, title: str, out: Path, window: int = 100) -> None:
    """One run as it trains: the success of its last `window` training episodes, and each
    checkpoint's greedy success, collisions and time-outs (from its metrics.jsonl)."""
    played = [e for e in read_metrics(run) if "outcome" in e]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    if played:
        recent = rolling_success([e["outcome"] == "success" for e in played], window)
        ax.plot([e["episode"] for e in played], 100 * recent, color="tab:blue", alpha=0.4, linewidth=1,
                label=f"training: success of the last {window} (exploring)")
    rows = checkpoint_evals(run)
    episodes = [r["episode"] for r in rows]
    for outcome, style in (("success", "o-"), ("collision", "x--"), ("timeout", "s:")):
        ax.plot(episodes, [100 * r["eval"][outcome] for r in rows], style, label=f"checkpoints: {outcome} (greedy)")
    _save_over_episodes(fig, ax, "share of episodes (%)", title, out)


def bars(groups: list[str], series: dict[str, list[float | None]], title: str, out: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    width = 0.8 / max(1, len(series))
    for k, (label, values) in enumerate(series.items()):
        xs = [i + k * width for i in range(len(groups))]
        ax.bar(xs, [0 if v is None else v for v in values], width, label=label)
    ax.set_xticks([i + width * (len(series) - 1) / 2 for i in range(len(groups))], groups)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def arena_map(arena, points: dict[str, np.ndarray], title: str, out: Path) -> None:
    """The arena from above (walls, obstacles, spawn regions) with sets of points, (K, 2) each,
    in metres, one colour per set (e.g. where pursuers collided, by what they hit)."""
    from matplotlib.patches import Circle as Disc
    from matplotlib.patches import Polygon as Outline
    from matplotlib.patches import Rectangle

    plt = _pyplot()
    width, height = arena.size_m
    fig, ax = plt.subplots(figsize=(4.2, 5.4))
    ax.add_patch(Rectangle((0, 0), width, height, fill=False, edgecolor="black", linewidth=2))
    for region, colour in ((arena.spawn.pursuers, "tab:blue"), (arena.spawn.evader, "gold")):
        (x0, x1), (y0, y1) = region.x_m, region.y_m
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=colour, alpha=0.15, linewidth=0))
    for ob in arena.obstacles:
        shape = Disc(ob.center_m, ob.radius_m) if ob.type == "circle" else Outline(ob.polygon_vertices())
        shape.set_color("dimgrey")
        ax.add_patch(shape)
    colours = itertools.cycle(("tab:red", "tab:orange", "tab:purple", "tab:green"))  # a fifth set is not left out
    for (label, xy), colour in zip(points.items(), colours):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        ax.scatter(xy[:, 0], xy[:, 1], s=6, color=colour, alpha=0.3, label=f"{label} ({len(xy)})")
    ax.set_xlim(-0.05, width + 0.05)
    ax.set_ylim(-0.05, height + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    if points:
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def ablation_section(path: Path, figure: Path) -> list[str]:
    """A table and a bar chart of scripts/ablate_fast.py's variants."""
    variants = json.loads(read_user_text(path))
    bars(list(variants), {
        "training episodes, second half": [100 * v["train_success_second_half"] for v in variants.values()],
        "last checkpoint, greedy": [100 * (v["last_checkpoint_success"] or 0.0) for v in variants.values()],
    }, "Ablations of the fast recipe (same seed and episodes)", figure)
    lines = ["## Which of the fast recipe's choices matter", "",
             f"Made by `python scripts/ablate_fast.py` (`{path}`): each variant undoes one choice and trains "
             "from the same seed for the same episodes.", "",
             "| variant | change | training success, second half | last checkpoint | updates | wall time (s) |",
             "|---|---|---|---|---|---|"]
    for name, v in variants.items():
        change = ", ".join(f"{k} {x}" for k, x in v["change"].items()) or "none"
        last = "-" if v["last_checkpoint_success"] is None else f"{100 * v['last_checkpoint_success']:.0f} %"
        lines.append(f"| {name} | {change} | {100 * v['train_success_second_half']:.1f} % | {last} | "
                     f"{v['updates']} | {v['wall_s']:.0f} |")
    return lines + ["", f"![ablation]({figure.name})", ""]


def pct(summary: dict | None) -> str:
    if summary is None:
        return "not run"
    s = summary["success"]
    lo, hi = s["ci95"]
    return f"{100 * s['rate']:.1f} % ({100 * lo:.1f}-{100 * hi:.1f})"


def add_report_parser(subparsers) -> None:
    parser = subparsers.add_parser("report", help="turn runs and evaluations into a results page with figures")
    parser.add_argument("--run", dest="runs", action="append", type=_labelled_run, default=[],
                        help="LABEL=RUN_FOLDER (repeatable)")
    parser.add_argument("--evals", default="runs/eval", help="folder of `dacoop eval --json` files")
    parser.add_argument("--ablation", help="ablation.json written by scripts/ablate_fast.py")
    parser.add_argument("--out", default="report",
                        help="folder for results.md and its figures (default ./report; the project's own "
                             "tables, docs/generated/, are made by scripts/report_docs.py)")
    parser.set_defaults(run=report)


def _labelled_run(text: str) -> tuple[str, Path]:
    label, equals, folder = text.partition("=")
    if not (label and equals and folder):
        raise argparse.ArgumentTypeError(f"need LABEL=RUN_FOLDER, got {text!r}")
    return label, Path(folder)


def report(args: argparse.Namespace) -> int:
    runs = dict(args.runs)
    configs = {label: load_config(run) for label, run in runs.items()}  # before anything is written
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    evals = load_evals(Path(args.evals))

    apf = evals.get(("modified", "training", 3))
    learning_curve(runs, configs, apf["success"]["rate"] if apf else None, out / "learning-curve.png")
    labels = {"policy": "DACOOP", "shield_policy": f"DACOOP{SHIELDED}", "endgame_policy": f"DACOOP{PLANNED}",
              "d3qn": "D3QN", "shield_d3qn": f"D3QN{SHIELDED}", "endgame_d3qn": f"D3QN{PLANNED}",
              "modified": "modified APF"}
    labels = {key: label for key, label in labels.items()
              if key in ("policy", "d3qn", "modified") or any(k[0] == key for k in evals)}
    pursuers = [3, 4, 5, 6]
    series = {}
    for key, label in labels.items():
        series[f"{label} (ours)"] = [100 * evals[(key, "training", n)]["success"]["rate"]
                                     if (key, "training", n) in evals else None for n in pursuers]
    bars([f"{n} pursuers" for n in pursuers], series, "Arena (a): success against team size", out / "pursuers.png")
    arena_series = {f"{label} (ours)": [100 * evals[(key, a, 3)]["success"]["rate"] if (key, a, 3) in evals else None
                                        for a in ("training", "validation")] for key, label in labels.items()}
    bars(["arena (a) training", "arena (b) validation"], arena_series, "3 pursuers: training against validation arena",
         out / "arenas.png")

    command = ["dacoop", "report", *(x for label, run in args.runs for x in ("--run", f"{label}={run}")),
               "--evals", args.evals]
    if args.ablation:
        command += ["--ablation", args.ablation]
    lines = ["# Results", "", f"Made by `{shlex.join(command)}`. Success rates over 1000 evaluation episodes with 95 % intervals "
             "unless noted.", "", "## Training against validation arena (3 pursuers)", "",
             "| controller | arena (a) | paper | arena (b) | paper |", "|---|---|---|---|---|"]
    for key, label in labels.items():
        pa, pb = PAPER_ARENAS[label.removesuffix(PLANNED).removesuffix(SHIELDED)]
        lines.append(f"| {label} | {pct(evals.get((key, 'training', 3)))} | {pa} % | "
                     f"{pct(evals.get((key, 'validation', 3)))} | {pb} % |")
    lines += ["", "![arenas](arenas.png)", "", "## Success against the number of pursuers (arena (a))", "",
              "| controller | " + " | ".join(f"{n}" for n in pursuers) + " |", "|---" * (len(pursuers) + 1) + "|"]
    for key, label in labels.items():
        lines.append(f"| {label} (ours) | " + " | ".join(pct(evals.get((key, "training", n))) for n in pursuers) + " |")
        if label in PAPER_PURSUERS:
            lines.append(f"| {label} (paper) | " + " | ".join(f"{v} %" for v in PAPER_PURSUERS[label]) + " |")
    lines += ["", "![pursuers](pursuers.png)", "", "## Learning curve (arena (a), 3 pursuers)", "",
              "Each point is a checkpoint's greedy success over the run's own evaluation episodes "
              "(100 unless the run says otherwise, seeds not trained on).", "", "![learning curve](learning-curve.png)", ""]
    for label, run in runs.items():
        config = configs[label]
        team = f"{config.n_pursuers} pursuers"
        if config.teams:
            sizes = ", ".join(str(n) for n in config.teams)
            team = f"teams of {sizes} pursuers (checkpoints evaluated with {config.n_pursuers})"
        start = f", from `{config.init}`" if config.init else ""
        start += ", acting through the safety shield" if config.shield else ""
        arena = f"arena {config.arena}"
        if config.train_arenas:
            arena = f"arenas {', '.join(config.train_arenas)} (checkpoints evaluated in {config.arena})"
        lines += [f"### {label}: `{run}`", "", f"recipe `{config.recipe.name}`, seed {config.seed}, "
                  f"{arena}, {team}, {config.action_space} actions{start}", "",
                  "| episode | success | collision | time-out | wall time (s) |", "|---|---|---|---|---|"]
        for r in checkpoint_evals(run):
            e = r["eval"]
            lines.append(f"| {r['episode']} | {100 * e['success']:.0f} % | {100 * e['collision']:.0f} % | "
                         f"{100 * e['timeout']:.0f} % | {r['wall_s']:.0f} |")
        lines.append("")
    if args.ablation:
        lines += ablation_section(Path(args.ablation), out / "ablation.png")
    notes = out / "results-notes.md"  # hand-written: how the shipped policy was made, what differs and why
    if notes.exists():
        lines += ["The reasoning and the record of the experiments: [results-notes.md](results-notes.md)."]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'} and figures")
    return 0
