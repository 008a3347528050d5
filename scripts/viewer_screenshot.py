"""Make docs/viewer-screenshot.png again, on purpose: the browser test that checks the page
takes it (the viewer on the training arena, APF pursuers, seed 3, paused after about 100 steps).

    python scripts/viewer_screenshot.py
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

if __name__ == "__main__":
    out = REPO / "docs" / "viewer-screenshot.png"
    env = {**os.environ, "DACOOP_SCREENSHOT": str(out)}
    test = "tests/test_viewer_browser.py::test_page_connects_and_shows_the_robots"
    status = subprocess.run([sys.executable, "-m", "pytest", "-q", test], cwd=REPO, env=env).returncode
    print(f"wrote {out}" if status == 0 else "the browser test failed: the screenshot was not made")
    sys.exit(status)
