"""Files and values a hostile or careless user hands the package: nothing runs, nothing opens
or is written that the user did not mean, and every refusal names what is wrong."""

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dacoop.control.policy import CheckpointMismatch, load_policy, resolve_policy
from dacoop.files import MAX_FILE_BYTES, UserFileError, inside, read_user_file, safe_file_name
from dacoop.learning.runs import RECIPES, TrainConfig
from dacoop.learning.train import train
from dacoop.sim.arena import ArenaError, load_arena

TINY = dataclasses.replace(RECIPES["fast"], episodes=2, n_envs=2, replay_capacity=20_000, learning_starts=300,
                           updates_per_step=0.5, epsilon_decay_episodes=8)
ARENA = Path(__file__).resolve().parent.parent / "arenas" / "training.json"


def _run(tmp_path: Path, episodes: int = 2) -> tuple[TrainConfig, Path]:
    config = TrainConfig(out=str(tmp_path / "run"), recipe=dataclasses.replace(TINY, episodes=episodes),
                         checkpoint_every=4, state_every=2, eval_episodes=0)
    train(config, progress=False, compile=False)
    return config, tmp_path / "run"


def _longer(config: TrainConfig, episodes: int) -> TrainConfig:
    return dataclasses.replace(config, recipe=dataclasses.replace(config.recipe, episodes=episodes))


class _Payload:
    """Unpickling this runs a shell command: what a crafted learner file would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


# --- 1. run folders: no code runs on resume, and no file outside the run is read -------------

def test_a_crafted_learner_file_does_not_run_its_payload_on_resume(tmp_path):
    config, run = _run(tmp_path)
    loop = json.loads((run / "state" / "loop.json").read_text())
    learner = run / "state" / loop["files"]["learner"]
    marker = tmp_path / "pwned"
    torch.save({"online": _Payload(marker)}, learner)
    config_before = (run / "config.json").read_text()
    with pytest.raises(ValueError, match=rf"^{learner}: not a learner state"):
        train(_longer(config, 4), resume=True, progress=False, compile=False)
    assert not marker.exists()
    assert (run / "config.json").read_text() == config_before  # nothing rewritten before the refusal


def test_a_state_file_named_outside_the_run_folder_is_refused(tmp_path):
    config, run = _run(tmp_path)
    path = run / "state" / "loop.json"
    loop = json.loads(path.read_text())
    outside = tmp_path / "elsewhere.pt"
    torch.save({}, outside)
    loop["files"]["learner"] = "../../elsewhere.pt"
    path.write_text(json.dumps(loop))
    with pytest.raises(ValueError, match=r"loop.json: files.learner is '../../elsewhere.pt', not a file inside"):
        train(_longer(config, 4), resume=True, progress=False, compile=False)
    loop["files"]["learner"] = loop["files"]["learner"].replace("..", "x")
    loop["files"]["replays"] = {"9": "/etc/passwd"}
    path.write_text(json.dumps(loop))
    with pytest.raises(ValueError, match=r"files.replays.9 is '/etc/passwd', not a file inside"):
        train(_longer(config, 4), resume=True, progress=False, compile=False)


def test_a_truncated_state_is_refused_with_its_file_named_before_anything_is_written(tmp_path):
    config, run = _run(tmp_path)
    loop = json.loads((run / "state" / "loop.json").read_text())
    replay = run / "state" / loop["files"]["replays"]["9"]
    replay.write_bytes(replay.read_bytes()[:1000])
    config_before = (run / "config.json").read_text()
    with pytest.raises(ValueError, match=rf"^{replay}: not a whole replay file"):
        train(_longer(config, 4), resume=True, progress=False, compile=False)
    assert (run / "config.json").read_text() == config_before
    (run / "state" / "loop.json").write_text('{"episodes": 2,')
    with pytest.raises(ValueError, match=r"state/loop.json: not a resume state \(JSONDecodeError"):
        train(_longer(config, 4), resume=True, progress=False, compile=False)
    loop["episodes"] = "2"
    (run / "state" / "loop.json").write_text(json.dumps(loop))
    with pytest.raises(ValueError, match=r"loop.json: not a resume state .*episodes should be int, found str '2'"):
        train(_longer(config, 4), resume=True, progress=False, compile=False)


def test_fewer_episodes_than_the_run_has_played_are_refused_with_both_numbers(tmp_path):
    config, run = _run(tmp_path, episodes=4)
    with pytest.raises(ValueError, match="--episodes 2 is fewer than the 4 episodes the run has already played"):
        train(_longer(config, 2), resume=True, progress=False, compile=False)
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())).recipe.episodes == 4


def test_the_package_never_loads_pickles_of_arbitrary_objects():
    package = Path(__file__).resolve().parent.parent / "dacoop"
    found = [f"{p}:{n}" for p in package.rglob("*.py") for n, line in enumerate(p.read_text().splitlines(), 1)
             if "weights_only=False" in line or "allow_pickle=True" in line]
    assert found == []


# --- 3. file names from file contents --------------------------------------------------------

def test_names_from_files_become_safe_file_names():
    assert safe_file_name("../../../../tmp/x/escaped") == "tmp_x_escaped"
    assert safe_file_name("..") == "unnamed" and safe_file_name("/") == "unnamed"
    assert safe_file_name("arena (b)-seed3") == "arena_b_-seed3"
    assert len(safe_file_name("x" * 500)) == 80
    with pytest.raises(ValueError, match="not a file inside"):
        inside("/tmp/run", "../etc/passwd")


# --- 4. bounded reads ------------------------------------------------------------------------

def _fifo(tmp_path: Path) -> Path:
    path = tmp_path / "pipe.json"
    os.mkfifo(path)
    return path


def _oversize(tmp_path: Path) -> Path:
    path = tmp_path / "huge.json"
    with open(path, "wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)
    return path


@pytest.mark.parametrize("make, reason", [
    (lambda tmp: Path("/dev/zero"), "is a device or socket, not a regular file"),
    (_fifo, "is a pipe, not a regular file"),
    (_oversize, f"{MAX_FILE_BYTES + 1} bytes, more than the {MAX_FILE_BYTES} this reads"),
])
def test_devices_pipes_and_huge_files_are_refused_at_once_as_arena_and_lab(tmp_path, make, reason):
    from dacoop.robots.lab import LabError, load_lab

    path = make(tmp_path)
    link = tmp_path / "link.json"
    link.symlink_to(path)
    for source in (path, link):
        start = time.perf_counter()
        with pytest.raises(ArenaError, match=f"cannot read: {reason}"):
            load_arena(source)
        with pytest.raises(LabError, match=f"cannot read: {reason}"):
            load_lab(source)
        assert time.perf_counter() - start < 1.0


def test_a_file_that_grows_past_the_cap_while_read_is_refused(tmp_path):
    path = tmp_path / "a.json"
    path.write_bytes(b"x" * 100)
    with pytest.raises(UserFileError, match="cannot read: 100 bytes, more than the 10"):
        read_user_file(path, max_bytes=10)


# --- 5. bad values ---------------------------------------------------------------------------

def _lab_with(tmp_path: Path, change) -> Path:
    from dacoop.robots.lab import lab_file

    source = lab_file("simulated-lab")
    data = json.loads(source.read_text())
    change(data)
    path = tmp_path / "lab.json"
    arena = data["arena"]
    if not Path(arena).is_absolute() and (source.parent / arena).exists():
        data["arena"] = str((source.parent / arena).resolve())
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("field, value", [("K", [[math.nan, 0, 640], [0, 800, 512], [0, 0, 1]]),
                                          ("K", [[800, math.inf, 640], [0, 800, 512], [0, 0, 1]]),
                                          ("dist", [0.0, math.nan, 0.0, 0.0, 0.0])])
def test_non_finite_camera_intrinsics_are_refused_with_the_field_named(tmp_path, field, value):
    from dacoop.robots.lab import LabError, load_lab

    def change(data):
        camera = data["cameras"][0]
        camera["intrinsics"] = {"K": [[800.0, 0.0, 640.0], [0.0, 800.0, 512.0], [0.0, 0.0, 1.0]],
                                "dist": [0.0, 0.0, 0.0, 0.0, 0.0], "width": 1280, "height": 1024}
        camera["intrinsics"][field] = value

    with pytest.raises(LabError, match=rf"cameras\[0\]\.intrinsics\.{field}.*finite"):
        load_lab(_lab_with(tmp_path, change))


def _checkpoint(tmp_path: Path, change_metadata=None, change_network=None) -> Path:
    data = torch.load(resolve_policy("default"), weights_only=True)
    if change_metadata:
        change_metadata(data["metadata"])
    if change_network:
        change_network(data["network"])
    path = tmp_path / "bad.pt"
    torch.save(data, path)
    return path


def test_non_finite_weights_are_refused(tmp_path):
    def poison(network):
        next(iter(network.values()))[0] = math.nan

    with pytest.raises(CheckpointMismatch, match="weights are not all finite numbers .NaN or infinite in"):
        load_policy(_checkpoint(tmp_path, change_network=poison))


@pytest.mark.parametrize("field, value, expected", [
    ("format_version", "1", "format_version should be an integer, found str '1'"),
    ("episodes", 3.5, "episodes should be an integer, found float 3.5"),
    ("arena", ["training"], "arena should be a string, found list"),
    ("success_rate", "high", "success_rate should be a number or null, found str 'high'"),
    ("action_table", [["a", "b"]], "action_table should be a list of number pairs"),
])
def test_metadata_of_the_wrong_type_says_expected_and_found(tmp_path, field, value, expected):
    with pytest.raises(CheckpointMismatch, match=f"bad.pt: metadata field {expected}"):
        load_policy(_checkpoint(tmp_path, change_metadata=lambda md: md.__setitem__(field, value)))


def test_overlapping_spawn_regions_are_refused(tmp_path):
    data = json.loads(ARENA.read_text())
    data["spawn"]["evader"] = {"x_m": [0.5, 1.5], "y_m": [0.3, 0.5]}
    path = tmp_path / "overlap.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ArenaError, match=r"spawn.evader: comes within 0 m of spawn.pursuers: the evader could start"):
        load_arena(path)


@pytest.mark.parametrize("args, message", [
    (["eval", "--policy", "{bad}", "--episodes", "1"], "metadata field episodes should be an integer"),
    (["arena", "check", "/dev/zero"], "cannot read: is a device or socket"),
])
def test_each_bad_value_exits_1_with_its_message(tmp_path, args, message):
    bad = _checkpoint(tmp_path, change_metadata=lambda md: md.__setitem__("episodes", "many"))
    args = [a.replace("{bad}", str(bad)) for a in args]
    result = subprocess.run([sys.executable, "-m", "dacoop.cli", *args], capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stderr
    assert message in result.stdout + result.stderr
    assert "Traceback" not in result.stderr
