"""Evaluation statistics, controllers, and the eval command line."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.control.controllers import ControllerSpec, ModifiedApf
from dacoop.control.evaluate import EnvSpec, EpisodeResult, EvalResult, episode_seed, evaluate, wilson_interval
from tests.conftest import make_arena


def test_wilson_interval_by_hand():
    # k = 5 of n = 20, z = 1.96: centre (0.25 + 3.8416/40) / (1 + 3.8416/20) = 0.29028,
    # half-width 1.96 sqrt(0.25 * 0.75 / 20 + 3.8416 / 1600) / 1.19208 = 0.17842.
    lo, hi = wilson_interval(5, 20)
    assert lo == pytest.approx(0.11186, abs=1e-4)
    assert hi == pytest.approx(0.46871, abs=1e-4)
    # 0 of 1000: z^2 / (n + z^2) = 3.8416 / 1003.8416 = 0.00383 above, nothing below.
    assert wilson_interval(0, 1000) == pytest.approx((0.0, 0.00383), abs=1e-5)


def test_episode_seeds_are_distinct_across_evaluation_seeds():
    a = {episode_seed(0, k) for k in range(1000)}
    b = {episode_seed(1, k) for k in range(1000)}
    assert len(a) == 1000 and not a & b


def test_results_do_not_depend_on_the_number_of_workers():
    spec = ControllerSpec("apf", 0.15, 0.5)
    one = evaluate(EnvSpec("training", 3), spec, 4, seed=7)
    two = evaluate(EnvSpec("training", 3), spec, 4, seed=7, workers=2)
    assert one.episodes == two.episodes


def test_capture_summary_counts_episodes_with_any_capture_by_hand():
    result = EvalResult("x", "training", 4, 0)
    # Captured pursuers at the end: 4 (a success), 2 and 0 (collisions), 3 (a time-out), and
    # one episode that did not record it (a viewer's), left out of both numbers.
    for k, (outcome, captured) in enumerate([("success", 4), ("collision", 2), ("collision", 0),
                                             ("timeout", 3), ("collision", None)]):
        result.episodes.append(EpisodeResult(k, outcome, 100, captured))
    summary = result.summary()["any_capture"]
    assert summary["count"] == 3 and summary["rate"] == 0.75
    assert summary["ci95"] == list(wilson_interval(3, 4))
    assert summary["mean_pursuers"] == 2.25  # (4 + 2 + 0 + 3) / 4
    assert "at least one pursuer captured in 75.0 %" in result.format()
    assert "2.25 of 4 pursuers captured per episode" in result.format()
    assert EvalResult("x", "training", 3, 0).summary()["any_capture"] is None


def test_evaluation_records_how_many_pursuers_captured():
    result = evaluate(EnvSpec("training", 4), ControllerSpec("policy"), 10, seed=1000)
    for e in result.episodes:
        assert 0 <= e.captured <= 4
        # A success needs every pursuer; a time-out or collision leaves one at least still hunting.
        assert (e.captured == 4) == (e.outcome == "success")
    # Teams of 4 fail mostly after a capture (docs/results.md): some of these end part-captured.
    assert any(0 < e.captured < 4 for e in result.episodes)


def test_controller_labels_name_the_kind_the_policy_and_the_layers():
    assert ControllerSpec("modified-apf").label == "modified-apf"
    assert ControllerSpec("policy", policy="d3qn").label == "policy d3qn"
    assert ControllerSpec("policy", shield=True).label == "policy default + shield"
    # The endgame planner acts through the shield, so both are named.
    assert ControllerSpec("policy", endgame=True).label == "policy default + shield + endgame"


def test_modified_apf_scales_parameters_linearly_with_distance():
    env = PursuitEnv(make_arena(), n_pursuers=2)
    obs, _ = env.reset(seed=0, options={"pursuers": [[1.8, 0.5], [1.8, 3.5]], "evader": [1.8, 4.5]})
    ModifiedApf(0.3, 2.0).step(env, obs, {"evader": (0, 0)})
    snap = env.snapshot()
    # Pursuer 0 is 4 m away (beyond 2 m: full strength); pursuer 1 is 1 m away: half.
    np.testing.assert_allclose(snap.eta, [0.3, 0.15])
    np.testing.assert_allclose(snap.lam, [2.0, 1.0])


def test_eval_command_writes_json(tmp_path):
    out = tmp_path / "not" / "yet" / "apf.json"  # folders are made, not the evaluation lost
    proc = subprocess.run([sys.executable, "-m", "dacoop.cli", "eval", "--controller", "apf", "--episodes", "3",
                           "--arena", "validation", "--quiet", "--json", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "success" in proc.stdout and "95 % CI" in proc.stdout
    data = json.loads(out.read_text())
    assert data["episodes"] == 3 and data["arena"] == "validation"
    assert sum(data[o]["count"] for o in ("success", "collision", "timeout")) == 3


def test_eval_command_names_a_bad_arena(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x"')
    proc = subprocess.run([sys.executable, "-m", "dacoop.cli", "eval", "--controller", "apf", "--episodes", "1",
                           "--arena", str(bad), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 1
    assert "bad.json" in proc.stderr and "invalid JSON" in proc.stderr


@pytest.mark.parametrize("stop", ["ctrl-c", "kill"])
def test_an_interruption_reports_the_episodes_played_and_stops_the_workers(tmp_path, stop):
    out = tmp_path / "eval.json"
    # Its own process group, as a shell gives a command: Ctrl-C reaches the workers too, while
    # `kill PID` (SIGTERM) reaches the command alone.
    proc = subprocess.Popen([sys.executable, "-m", "dacoop.cli", "eval", "--controller", "apf", "--episodes", "5000",
                             "--workers", "2", "--quiet", "--json", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(12)
    if stop == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "of 5000 episodes (interrupted)" in stdout
    data = json.loads(out.read_text())
    assert data["interrupted"] == {"requested": 5000} and data["episodes"] < 5000
    # What is kept is the evaluation's first episodes, as a shorter one would have played them.
    assert [e["episode"] for e in data["per_episode"]] == list(range(data["episodes"]))
    # No worker left; multiprocessing's resource tracker takes a moment to see the command gone.
    deadline = time.monotonic() + 10.0
    while _running_in_group(proc.pid):
        assert time.monotonic() < deadline, f"processes outlived the evaluation: {_running_in_group(proc.pid)}"
        time.sleep(0.1)


def _running_in_group(pgid: int) -> list[int]:
    """Pids of the live (not zombie) processes of a process group, from /proc."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, _, group = stat.read_text().rpartition(")")[2].split()[:3]
        except (OSError, ValueError):  # gone while we looked
            continue
        if int(group) == pgid and state != "Z":
            pids.append(int(stat.parent.name))
    return pids
