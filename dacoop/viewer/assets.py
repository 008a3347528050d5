"""The viewer's static assets, in the repository's web/ folder (installed as dacoop.web).

viser's server serves its own client and nothing else, so what dacoop adds to a page travels
inside what it sends: the styles with the panel's legend, the replay box inside the offline
page. Keeping them as files keeps markup and styles out of the Python code.
"""

from __future__ import annotations

import html
import string
from pathlib import Path

from dacoop.sim.arena import ShippedFiles

WEB = ShippedFiles("dacoop.web", Path(__file__).resolve().parents[2] / "web", "web asset")


def web_text(name: str) -> str:
    """The text of web/NAME."""
    return (WEB.folder() / name).read_text(encoding="utf-8")


def style_tag() -> str:
    """web/dacoop.css as a <style> element, for HTML the panel shows."""
    return f"<style>{web_text('dacoop.css')}</style>"


def replay_box(title: str, details: dict, legend: str) -> str:
    """web/replay.html filled in: the title line, the details as "name: value" lines, the legend."""
    lines = "<br>".join(f"{html.escape(str(k))}: {html.escape(str(v))}" for k, v in details.items())
    return string.Template(web_text("replay.html")).substitute(
        style=web_text("dacoop.css"), title=html.escape(title), details=lines, legend=legend)
