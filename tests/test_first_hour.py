"""What a new user does first, as the README says it: train the smoke recipe, evaluate the file
the last line names, watch it in the viewer."""

import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.conftest import served_url

REPO = Path(__file__).resolve().parent.parent


def _readme_command(prefix: str) -> list[str]:
    line = next(line for line in (REPO / "README.md").read_text().splitlines() if line.startswith(prefix))
    return line.split()


@pytest.mark.slow
def test_the_smoke_recipe_leaves_a_policy_to_evaluate_and_watch(tmp_path):
    command = _readme_command("dacoop train --recipe smoke")
    out = tmp_path / "try"
    command[command.index("--out") + 1] = str(out)
    cli = [sys.executable, "-m", "dacoop.cli"]
    started = time.monotonic()
    train = subprocess.run(cli + command[1:], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert train.returncode == 0, train.stderr[-2000:]
    assert time.monotonic() - started < 300  # "under five minutes"
    last = train.stdout.strip().splitlines()[-1]
    policy = re.search(r"its policy is (\S+);", last).group(1)
    assert policy == str(out / "best.pt") and f"dacoop view --policy {policy}" in last
    assert (out / "progress.png").read_bytes()[:4] == b"\x89PNG"
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["ep000040.pt"]
    assert "compiling the learner" in train.stderr

    evaluated = subprocess.run(cli + ["eval", "--policy", policy, "--episodes", "3", "--quiet"],
                               capture_output=True, text=True, timeout=300)
    assert evaluated.returncode == 0 and "3 episodes" in evaluated.stdout, evaluated.stderr

    view = subprocess.Popen(cli + ["view", "--policy", policy, "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        url, lines = served_url(view)
        assert any("policy (smoke" in line for line in lines), lines
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200
        time.sleep(3.0)
        assert view.poll() is None
    finally:
        view.terminate()
        view.wait(timeout=10)
