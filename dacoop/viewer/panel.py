"""The episode panel's contents: status text, per-pursuer table, Q-value grids, watched-episode stats.

Pure formatting from a Snapshot (and the viewer's counts) to Markdown or HTML strings, so it is
cheap to test and the same for the live viewer, training runs and replays.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field

import numpy as np

from dacoop.control.evaluate import EpisodeResult, wilson_interval
from dacoop.sim.env import Snapshot
from dacoop.sim.params import ETAS, LAMBDAS


def status_markdown(s: Snapshot, heading: str = "") -> str:
    """Step, time, outcome and the evader's mode, then one table row per pursuer."""
    outcome = s.outcome or "running"
    lines = [heading] if heading else []
    lines.append(f"**step** {s.step} · **time** {s.time_s:.1f} s · **outcome** {outcome}  ")
    lines.append(f"**evader** {s.evader_mode} · capture distance {s.capture_distance_m:.2f} m")
    lines.append("")
    lines.append("| | η | λ | wall following | |")
    lines.append("|---|---|---|---|---|")
    for i in range(len(s.eta)):
        if s.captured[i]:
            wall, state = "—", "captured"
        else:
            wall = ("by teammates" if s.wall_follow_by_teammates[i] else "by heading") if s.wall_following[i] else "—"
            state = "collided" if s.collided[i] else ""
        if i in s.controlled:
            state = (state + " teleop").strip()
        lines.append(f"| P{i} | {s.eta[i]:.2f} | {s.lam[i]:.2f} | {wall} | {state} |")
    return "\n".join(lines)


def _cell_color(fraction: float) -> str:
    """White (lowest Q of the pursuer) to green (highest)."""
    r = int(255 - 175 * fraction)
    g = int(255 - 60 * fraction)
    b = int(255 - 175 * fraction)
    return f"rgb({r},{g},{b})"


def q_grid_html(q_values: np.ndarray | None, captured: np.ndarray | None = None) -> str:
    """One 3 x 8 table per pursuer (rows eta, columns lambda), shaded by Q, the greedy choice boxed."""
    if q_values is None:
        return "<p style='font-size:0.8em;color:#777'>Q-values: shown for the learned policy only.</p>"
    q = np.asarray(q_values, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(ETAS) * len(LAMBDAS):
        raise ValueError(f"q_values must be (N, {len(ETAS) * len(LAMBDAS)}), got shape {q.shape}")
    style = "border-collapse:collapse;font-size:0.68em;margin:2px 0 6px 0"
    cell = "padding:1px 3px;text-align:right;"
    parts = []
    for i, row in enumerate(q):
        lo, hi = row.min(), row.max()
        span = hi - lo if hi > lo else 1.0
        best = int(row.argmax())
        done = captured is not None and bool(captured[i])
        title = f"P{i} Q-values" + (" (captured: not acting)" if done else "")
        table = [f"<div style='font-size:0.75em'><b>{html.escape(title)}</b></div><table style='{style}'>",
                 "<tr><th style='" + cell + "'>η\\λ</th>"
                 + "".join(f"<th style='{cell}'>{lam:g}</th>" for lam in LAMBDAS) + "</tr>"]
        for e, eta in enumerate(ETAS):
            table.append(f"<tr><th style='{cell}'>{eta:g}</th>")
            for k in range(len(LAMBDAS)):
                a = e * len(LAMBDAS) + k
                border = "outline:2px solid #111;" if a == best else ""
                table.append(f"<td style='{cell}{border}background:{_cell_color((row[a] - lo) / span)}'>"
                             f"{row[a]:.1f}</td>")
            table.append("</tr>")
        table.append("</table>")
        parts.append("".join(table))
    return "".join(parts)


@dataclass
class WatchedEpisodes:
    """Outcomes of the episodes watched to their end; teleop episodes are counted apart."""

    episodes: list[EpisodeResult] = field(default_factory=list)

    def add(self, outcome: str, steps: int, teleop: bool) -> None:
        self.episodes.append(EpisodeResult(len(self.episodes), outcome, steps, teleop=teleop))

    def summary_markdown(self) -> str:
        own = [e for e in self.episodes if not e.teleop]
        teleop = len(self.episodes) - len(own)
        if not own:
            text = "**watched** no finished episode yet"
        else:
            k = sum(e.outcome == "success" for e in own)
            lo, hi = wilson_interval(k, len(own))
            text = (f"**success** {k}/{len(own)} = {100 * k / len(own):.0f} % "
                    f"(95 % CI {100 * lo:.0f}-{100 * hi:.0f} %) over watched episodes")
        if teleop:
            won = sum(e.outcome == "success" for e in self.episodes if e.teleop)
            text += f"  \n**with teleop** {teleop} episode{'s' * (teleop != 1)} ({won} success), not counted above"
        return text
