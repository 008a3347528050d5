"""`dacoop sweep` (a grid of training runs on Ray Tune) and `dacoop eval --ray`."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dacoop.cli import _train_config, build_parser, main
from dacoop.learning.runs import TrainConfig

ROOT = Path(__file__).resolve().parent.parent

# Four trials of one smoke episode each, no learning update, scored on one and then two episodes.
TINY = {"grid": {"recipe": ["smoke"], "episodes": [1], "updates-per-step": [0], "eval-episodes": [1],
                 "no-compile": [True], "lr": [0.0003, 0.001], "seed": [0, 1]},
        "evaluation": {"arena": "training", "episodes": 2}}


def _needs_ray() -> None:
    pytest.importorskip("ray.tune", reason="Ray is not installed (pip install -e '.[ray]'; .ci/run installs it)")


def test_a_spec_with_an_unknown_option_or_value_fails_naming_it_before_anything_starts(tmp_path, capsys):
    out = tmp_path / "sweep"
    for grid, reason in (({"recipe": ["smoke"], "updates_per_step": [0.5]},
                          ("grid.updates_per_step: not a `dacoop train` option a sweep can set (did you mean "
                           "updates-per-step?)")),
                         ({"out": ["runs/x"]}, "grid.out: not a `dacoop train` option a sweep can set"),
                         ({"lr": [0.001, "fast"]}, "grid.lr[1]: argument --lr: invalid float value: 'fast'"),
                         ({"shield": ["yes"]}, "grid.shield[0]: 'yes' is not a value of this option")):
        spec = tmp_path / "bad.json"
        spec.write_text(json.dumps({"grid": grid}))
        assert main(["sweep", str(spec), "--out", str(out)]) == 1
        assert f"dacoop sweep: error: {spec}: {reason}" in capsys.readouterr().err
    assert not out.exists()


WARM = "--recipe generalist --init default --epsilon-start 0.1 --lr 0.0001 --lr-end 1e-05 --episodes 600 --checkpoint-every 300"


@pytest.mark.parametrize("name, options", [("generalist-seeds", "--recipe generalist"), ("generalist-warm-seeds", WARM)])
def test_the_shipped_sweep_specs_check(capsys, monkeypatch, name, options):
    monkeypatch.chdir(ROOT)  # their suite is named from the repository's root
    assert main(["sweep", f"sweeps/{name}.json", "--check"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"sweeps/{name}.json: 3 trials into ")
    assert [line.strip() for line in lines[1:]] == [f"{i}_seed-{i}: {options} --seed {i}" for i in range(3)]


@pytest.mark.parametrize("spec", sorted(p.name for p in (ROOT / "sweeps").glob("*.json")))
def test_every_shipped_sweep_spec_checks(capsys, monkeypatch, spec):
    monkeypatch.chdir(ROOT)
    assert main(["sweep", f"sweeps/{spec}", "--check"]) == 0
    assert capsys.readouterr().out.startswith(f"sweeps/{spec}: ")


def test_the_ablation_spec_lists_the_four_variants(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert main(["sweep", "sweeps/generalist-ablation.json", "--check"]) == 0
    lines = [line.strip() for line in capsys.readouterr().out.splitlines()[1:]]
    rest = WARM.removeprefix("--recipe generalist --init default ")
    variants = [(o, a) for o in ("paper", "scan") for a in ("dacoop", "dacoop-side")]
    assert lines == [f"{i}_observation-{o}_action-space-{a}: --recipe generalist --init default --observation {o} "
                     f"--action-space {a} {rest} --seed 0" for i, (o, a) in enumerate(variants)]


def test_a_killed_sweep_resumes_and_ends_with_every_trial_its_run_folder_and_the_table(tmp_path):
    _needs_ray()
    spec = tmp_path / "tiny.json"
    spec.write_text(json.dumps(TINY))
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "dacoop.cli", "sweep", str(spec), "--out", str(out)]
    with open(tmp_path / "killed.log", "w") as log:
        first = subprocess.Popen(command, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not list(out.glob("runs/*/sweep-eval.json")):  # a trial's last file
            assert first.poll() is None, (tmp_path / "killed.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "no trial finished"
            time.sleep(0.2)
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # the sweep and the local Ray it started, without a word
        first.wait()
    assert not (out / "sweep.json").exists()

    resumed = subprocess.run(command, check=False, cwd=tmp_path, capture_output=True, text=True, timeout=400)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert "dacoop sweep: resuming the sweep in" in resumed.stdout
    names = ["0_lr-0.0003_seed-0", "1_lr-0.0003_seed-1", "2_lr-0.001_seed-0", "3_lr-0.001_seed-1"]
    assert sorted(run.name for run in (out / "runs").iterdir()) == names
    for name in names:  # each the run folder `dacoop train` with the trial's options makes
        run = out / "runs" / name
        lr, seed = name.split("_")[1][3:], name.split("_")[2][5:]
        args = build_parser().parse_args(["train", "--recipe", "smoke", "--episodes", "1", "--updates-per-step", "0",
                                          "--eval-episodes", "1", "--lr", lr, "--seed", seed])
        assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())) == _train_config(args, str(run))
        assert (run / "last.pt").exists() and (run / "best.pt").exists()
        assert json.loads((run / "sweep-eval.json").read_text())["episodes"] == 2
    summary = json.loads((out / "sweep.json").read_text())
    assert [point["label"] for point in summary["points"]] == ["lr 0.0003", "lr 0.001"]
    assert [[trial["seed"] for trial in point["trials"]] for point in summary["points"]] == [[0, 1], [0, 1]]
    assert summary["failed"] == []
    table = (out / "sweep.md").read_text()
    assert "| lr 0.0003 | 0, 1 |" in table and "| lr 0.001 | 0, 1 |" in table and "![sweep](sweep.png)" in table
    assert (out / "sweep.png").read_bytes().startswith(b"\x89PNG")


def test_eval_on_ray_gives_the_numbers_of_worker_processes(tmp_path):
    _needs_ray()
    argv = ["eval", "--episodes", "20", "--seed", "7", "--quiet"]  # two chunks of ten episodes
    assert main([*argv, "--workers", "2", "--json", str(tmp_path / "workers.json")]) == 0
    assert main([*argv, "--workers", "2", "--ray", "--json", str(tmp_path / "ray.json")]) == 0
    workers, ray = (json.loads((tmp_path / f"{name}.json").read_text()) for name in ("workers", "ray"))
    assert ray == workers and len(ray["per_episode"]) == 20
