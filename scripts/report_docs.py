"""Regenerate the project's own tables, docs/generated/results.md and its figures.

`dacoop report` over the runs and evaluations the current docs rest on (the simulator with
the release's sampled boundary, issue 27): the evaluations of `python scripts/evaluate_all.py
--out runs/eval-new` and the training runs below. docs/results.md, the findings, is written by
hand and cites these tables; this script never touches it. Usage:

    python scripts/report_docs.py [--evals runs/eval-new]
"""

from __future__ import annotations

import argparse
import sys

from dacoop.cli import main as dacoop

RUNS = {
    "DACOOP, fast from scratch": "runs/fid-fast-s0",
    "DACOOP, its fine-tune": "runs/fid-tune-s0",
    "DACOOP, the shipped policy fine-tuned with a value warm-up": "runs/fid-tune-warmup",
    "D3QN, fast from scratch": "runs/fid-d3qn-s0",
}
OUT = "docs/generated"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evals", default="runs/eval-new", help="folder of `dacoop eval --json` files")
    args = parser.parse_args()
    print(f"regenerating {OUT}/results.md and its figures from {', '.join(RUNS.values())} and {args.evals}")
    return dacoop(["report", *(x for label, run in RUNS.items() for x in ("--run", f"{label}={run}")),
                   "--evals", args.evals, "--out", OUT])


if __name__ == "__main__":
    sys.exit(main())
