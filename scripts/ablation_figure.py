"""Issue 28's ablation in one figure: each sweep's variants beside the policy they started from.

Reads the sweeps' sweep.json (`dacoop sweep` writes it) and one `dacoop eval --suite ...
--json` file, the reference, and draws each variant's success on the suite (one bar each,
with its 95 % Wilson interval over the evaluation episodes; the mean of its seeds where it
has several) against the reference's, a dashed line. Usage:

    python scripts/ablation_figure.py --reference runs/base-generated-50.json \\
        --sweep runs/sweep-ablation --sweep runs/sweep-gentle --sweep runs/sweep-value-warmup \\
        --out docs/generalist-ablation.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dacoop.control.evaluate import wilson_interval
from dacoop.learning.report import _pyplot


def pooled(cases: list[dict]) -> tuple[float, tuple[float, float]]:
    """The success over all of a suite's cases together, with its Wilson interval."""
    k = sum(case["success"]["count"] for case in cases)
    n = sum(case["episodes"] for case in cases)
    return k / n, wilson_interval(k, n)


def bars(sweep: Path) -> list[tuple[str, float, tuple[float, float]]]:
    """(label, success, interval) for each grid point of a finished sweep."""
    summary = json.loads((sweep / "sweep.json").read_text())
    rows = []
    for point in summary["points"]:
        trials = point["trials"]
        if not trials:
            continue
        k, n = sum(t["successes"] for t in trials), sum(t["episodes"] for t in trials)
        rows.append((f"{Path(summary['spec']).stem}: {point['label']}", k / n, wilson_interval(k, n)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", type=Path, required=True, help="a `dacoop eval --suite --json` file")
    parser.add_argument("--sweep", type=Path, action="append", required=True, help="a sweep folder (repeatable)")
    parser.add_argument("--reference-label", default="the shipped policy, not fine-tuned")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args()
    reference = json.loads(args.reference.read_text())
    ref, (ref_low, ref_high) = pooled(reference["cases"])
    rows = [row for sweep in args.sweep for row in bars(sweep)]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(rows) + 2.0))
    for y, (label, success, (low, high)) in enumerate(rows):
        ax.barh(y, 100 * success, color="tab:blue", alpha=0.7)
        ax.errorbar(100 * success, y, xerr=[[100 * (success - low)], [100 * (high - success)]], color="black", capsize=3)
    ax.axvspan(100 * ref_low, 100 * ref_high, color="tab:red", alpha=0.12)
    ax.axvline(100 * ref, color="tab:red", linestyle="--",
               label=f"{args.reference_label}: {100 * ref:.1f} %")
    ax.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 60)
    ax.set_xlabel(f"success on suite {reference['suite']!r} (%)\n"
                  f"{sum(c['episodes'] for c in reference['cases'])} episodes a bar, 95 % Wilson interval")
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("The variants against the reference", fontsize=10)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    plt.close(fig)
    print(f"wrote {args.out}: {len(rows)} variants, reference {100 * ref:.1f} %")


if __name__ == "__main__":
    main()
