"""The sim-to-real report: the simulator's rates against the robot loop's, effect by effect.

How often the policy captures, collides and times out in the simulator, on the robot loop, and
on the robot loop with each of the robots' effects alone, from the same starts.

Every row plays episodes 0..N-1 of one seed: `dacoop eval`'s episodes (the kinematic simulator)
and `dacoop robots --simulate --episodes N`'s (the robot loop of the simulated lab on the virtual
clock, dacoop.robots.virtual), which start where the simulator's do. The rows:

- simulator: `dacoop eval` (10 Hz, robots that turn at once, exact positions, shield margin 0.01 m);
- robot loop: everything the robots have (the fake robots' heading PID, the cameras' frame
  timing, latency and detection error with the tracker's fusion, the command delay, 15 Hz);
- one effect alone: the loop with only the PID's turns, only the tracking, or only the 15 Hz
  tick (with the shield, also only the lab's wider shield margin); "no effect": the loop with
  none of them, which gives the simulator's episodes back;
- closing the gap: the robot loop with other shield margins, and with turn-aware speeds (a robot
  turns before it drives on: dacoop.robots.backend.turn_aware_speed), also with the PID's turns alone.

For each controller (the shipped policy, and with the shield) it prints a Markdown table of the
success, collision and time-out rates with 95 % Wilson intervals and how many episodes ended as
in the simulator, writes a PNG of the rates side by side, and a JSON of every row (the demo,
`dacoop robots --simulate`, reads the recommended row's numbers from it: STATS_FILE).

    python scripts/sim_to_real.py                       # 200 episodes a row, seed 0
    python scripts/sim_to_real.py --episodes 40 --png /tmp/gap.png --json /tmp/gap.json
    python scripts/sim_to_real.py --episodes 10 --real-time 10 --json /tmp/rt.json   # against the ptys
    python scripts/sim_to_real.py --tables-from dacoop/robots/sim_to_real.json --png /tmp/gap.png  # no playing
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from tqdm import tqdm

from dacoop.arguments import add_shared, integer_at_least, output_file
from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import OUTCOMES, EnvSpec, EvalResult, evaluate
from dacoop.control.shield import ShieldParams
from dacoop.robots.lab import load_lab
from dacoop.robots.simulate import Simulation
from dacoop.robots.virtual import STATS_FILE, Effects, play_episodes, rate_text
from dacoop.sim.params import WorldParams

REPO = Path(__file__).resolve().parent.parent
CONTROLLERS = {"policy": ControllerSpec("policy", policy="default"),
               "policy + shield": ControllerSpec("policy", policy="default", shield=True)}
NO_EFFECT = Effects(turn_dynamics=False, tracking=False, loop_hz=10.0)


@dataclass(frozen=True)
class Row:
    label: str
    effects: Effects | None
    """None: the simulator."""
    safety: dict = field(default_factory=dict)
    """Changes to the simulated lab's safety limits."""
    turn_aware: bool = False
    """The backend's turn-aware speeds (dacoop.robots.backend.turn_aware_speed)."""


def rows(shield: bool) -> list[Row]:
    """The table's rows. With the shield, the wider margin the lab keeps (0.04 m) is one more
    effect: the rows of one effect alone keep the simulator's 0.01 m."""
    alone = {"shield_margin_m": ShieldParams().margin_m} if shield else {}
    table = [
        Row("simulator (`dacoop eval`)", None),
        Row("robot loop", Effects()),
        Row("PID turns alone", Effects(tracking=False, loop_hz=10.0), alone),
        Row("tracking alone", Effects(turn_dynamics=False, loop_hz=10.0), alone),
        Row("15 Hz tick alone", Effects(turn_dynamics=False, tracking=False), alone),
        Row("no effect", NO_EFFECT, alone),
    ]
    if shield:
        table += [Row("shield margin 0.04 m alone", NO_EFFECT),
                  Row("robot loop, shield margin 0.03 m", Effects(), {"shield_margin_m": 0.03}),
                  Row("robot loop, shield margin 0.05 m", Effects(), {"shield_margin_m": 0.05}),
                  Row("PID turns alone, turn-aware speed", Effects(tracking=False, loop_hz=10.0), alone, True),
                  Row("robot loop, turn-aware speed", Effects(), turn_aware=True)]
    return table


def play_row(row: Row, spec: ControllerSpec, episodes: int, seed: int) -> EvalResult:
    if row.effects is None:
        env = EnvSpec(action_space=spec.action_space())
        return evaluate(env, spec, episodes, seed, progress=True)
    lab = load_lab("simulated-lab")
    if row.safety:
        lab = lab.model_copy(update={"safety": lab.safety.model_copy(update=row.safety)})
    return play_episodes(lab, spec, episodes, seed, row.effects, turn_aware=row.turn_aware, progress=True)


def row_data(name: str, label: str, result: EvalResult) -> dict:
    """A row as the JSON keeps it: its rates, and each episode's outcome and steps."""
    return {**result.summary(), "table": name, "row": label, "per_episode": [e.outcome for e in result.episodes],
            "per_episode_steps": [e.steps for e in result.episodes]}


def capture_time(row: dict) -> str:
    steps = row["mean_capture_steps"]
    dt_s = row.get("dt_s", WorldParams().dt_s)  # the simulator's rows keep no step: theirs is its own
    return "-" if steps is None else f"{steps * dt_s:.1f} s"


def table(name: str, rows: list[dict]) -> str:
    simulator = rows[0]["per_episode"]
    lines = [f"**{name}**", "", "| | success | collision | time-out | mean capture time | as in the simulator |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        cells = [rate_text(row[outcome]).replace("95 % CI ", "") for outcome in OUTCOMES]
        same = sum(a == b for a, b in zip(row["per_episode"], simulator))
        lines.append(f"| {row['row']} | " + " | ".join(cells) + f" | {capture_time(row)} | {same} of {len(simulator)} |")
    return "\n".join(lines)


def plot(tables: dict[str, list[dict]], path: str) -> None:
    fig, axes = plt.subplots(1, len(tables), figsize=(6.5 * len(tables), 4.8), sharey=True, squeeze=False)
    colours = {"success": "tab:green", "collision": "tab:red", "timeout": "tab:grey"}
    for ax, (name, rows) in zip(axes[0], tables.items()):
        width = 0.8 / len(OUTCOMES)
        for j, outcome in enumerate(OUTCOMES):
            rates = [100 * row[outcome]["rate"] for row in rows]
            low = [100 * (row[outcome]["rate"] - row[outcome]["ci95"][0]) for row in rows]
            high = [100 * (row[outcome]["ci95"][1] - row[outcome]["rate"]) for row in rows]
            ax.bar([k + (j - 1) * width for k in range(len(rows))], rates, width, yerr=[low, high], capsize=2,
                   color=colours[outcome], label=outcome)
        ax.set_xticks(range(len(rows)), [row["row"].replace(" (`dacoop eval`)", "") for row in rows],
                      rotation=30, ha="right")
        ax.set_title(name)
        ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("episodes, % (95 % intervals)")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def real_time(spec: ControllerSpec, virtual: dict, runs: int, seed: int) -> str:
    """The first runs episodes again in real time over the pseudo-terminals (`dacoop robots
    --simulate`): how many end as on the virtual clock (the row virtual)."""
    outcomes = []
    for k in tqdm(range(runs), unit="run", desc="real time"):
        with open(os.devnull, "w") as quiet:
            outcomes.append(Simulation(load_lab("simulated-lab"), seed=seed, episode=k).run(spec, out=quiet)["outcome"])
    same = sum(a == b for a, b in zip(outcomes, virtual["per_episode"]))
    return (f"real time over the ptys, episodes 0-{runs - 1}: {outcomes.count('success')} captures, "
            f"{same} of {runs} ended as on the virtual clock ({', '.join(outcomes)})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_shared(parser, "--episodes", "--seed", episodes=200)
    parser.add_argument("--real-time", type=integer_at_least(0), default=0, metavar="K",
                        help="also play each table's first K episodes in real time over the ptys, against the robot loop row")
    parser.add_argument("--png", type=output_file, default=str(REPO / "docs" / "sim-to-real.png"),
                        help="the rates side by side")
    parser.add_argument("--json", type=output_file, default=str(STATS_FILE),
                        help="every row's numbers (default: the file the demo reads)")
    parser.add_argument("--tables-from", metavar="FILE", default=None,
                        help="play nothing: print the tables and draw the PNG of a JSON this script wrote")
    args = parser.parse_args()
    if args.tables_from:
        tables: dict[str, list[dict]] = {}
        for row in json.loads(Path(args.tables_from).read_text(encoding="utf-8"))["rows"]:
            tables.setdefault(row["table"], []).append(row)
    else:
        tables = {name: play_table(name, spec, args) for name, spec in CONTROLLERS.items()}
        data = {"episodes": args.episodes, "seed": args.seed, "rows": [r for rows in tables.values() for r in rows]}
        Path(args.json).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    for name, rows in tables.items():
        print(table(name, rows) + "\n")
    plot(tables, args.png)


def play_table(name: str, spec: ControllerSpec, args) -> list[dict]:
    """Every row of one controller's table, played."""
    table_rows = []
    for row in rows(spec.shield):
        print(f"{name}: {row.label}", flush=True)
        table_rows.append(row_data(name, row.label, play_row(row, spec, args.episodes, args.seed)))
    print(table(name, table_rows) + "\n", flush=True)
    if args.real_time:
        loop = next(r for r in table_rows if r["row"] == "robot loop")
        print(real_time(spec, loop, args.real_time, args.seed) + "\n", flush=True)
    return table_rows


if __name__ == "__main__":
    main()
