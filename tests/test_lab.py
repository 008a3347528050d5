"""Lab description files (dacoop.robots.lab), and the `dacoop tags` and `dacoop calibrate`
commands that work on them (dacoop.robots.cli)."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from dacoop.robots.cli import main
from dacoop.robots.lab import LabError, load_lab, parse_lab, shipped_labs
from dacoop.robots.tags import TagDetector

REPO = Path(__file__).resolve().parent.parent
SIMULATED = json.loads((REPO / "labs" / "simulated-lab.json").read_text())


def test_shipped_labs_load():
    assert {"example-lab", "simulated-lab"} <= set(shipped_labs())
    for name in shipped_labs():
        lab = load_lab(name)
        assert lab.arena_model.name == "training" and lab.path == REPO / "labs" / f"{name}.json"
        assert all(c.intrinsics is not None for c in lab.cameras)
    example = load_lab(REPO / "labs" / "example-lab.json")
    assert [r.name for r in example.agents()] == ["p0", "p1", "p2", "evader"]
    assert example.evader_robot().robot_id == 9 and example.simulated_evader is None
    assert [c.source for c in example.cameras] == [0, 1]
    simulated = load_lab("simulated-lab")
    assert simulated.evader_robot() is None and simulated.loop_hz == 15.0
    assert simulated.safety.tag_lost_s == 0.5 and simulated.safety.shield_margin_m == 0.04


def test_conversions_to_tracking_objects():
    lab = load_lab("simulated-lab")
    tag = lab.robots[1].robot_tag()
    assert (tag.robot_id, tag.tag_id, tag.tag_size_m, tag.height_m) == (2, 11, 0.16, 0.12)
    assert tag.heading_offset_rad == pytest.approx(math.pi / 2)
    reference = lab.reference_tags[0].reference_tag()
    np.testing.assert_allclose(reference.corners_m[0], [0.13, 0.37, 0.0])
    model = lab.cameras[1].camera_model()
    assert (model.width, model.height, model.K[0, 0]) == (800, 640, 443.75)
    data = copy.deepcopy(SIMULATED)
    data["cameras"][0]["intrinsics"] = None
    with pytest.raises(ValueError, match="camera 'cam0' has no intrinsics: run `dacoop calibrate`"):
        parse_lab(json.dumps(data), "lab.json").cameras[0].camera_model()


def edit(path, value=None, delete=False):
    """A mutation of the simulated lab: set (or delete) the item at a path of keys and indices."""
    def apply(data):
        *parents, last = path
        for key in parents:
            data = data[key]
        if delete:
            del data[last]
        else:
            data[last] = value
    return apply


CASES = [
    (edit(["cameras", 0, "source"], True),
     'cameras[0].source: need a device index (integer >= 0), a video file or recording, a stream URL or "synthetic", '
     "got True"),
    (edit(["cameras", 0, "source"], -1), "cameras[0].source: need a device index (integer >= 0)"),
    (edit(["cameras", 0, "source"], "runs/take1.npy"),
     'cameras[0]: the key "synthetic" is only for source "synthetic", got source \'runs/take1.npy\''),
    (edit(["cameras", 1, "synthetic"], delete=True),
     'cameras[1]: source "synthetic" needs the key "synthetic" (eye_m, target_m)'),
    (edit(["cameras", 0, "intrinsics", "dist"], [0.1, 0.0, 0.0]),
     "cameras[0].intrinsics.dist: need 4, 5, 8, 12 or 14 OpenCV distortion coefficients, got 3"),
    (edit(["cameras", 0, "intrinsics", "K", 2], [0.0, 1.0, 1.0]),
     "cameras[0].intrinsics.K: must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]"),
    (edit(["cameras", 0, "intrinsics", "K", 0, 0], -437.5),
     "cameras[0].intrinsics.K: focal lengths fx, fy must be positive, got -437.5, 437.938"),
    (edit(["cameras", 0, "intrinsics", "width"], 320),
     "cameras[0].intrinsics: the principal point (397.812, 321.562) of K must lie inside the 320x640 image"),
    (edit(["cameras", 0, "latency_s"], 2.0), "cameras[0].latency_s: input should be less than or equal to 1, got 2.0"),
    (edit(["cameras", 1, "name"], "cam0"), "cameras[1].name: camera name 'cam0' is already used by cameras[0].name"),
    (edit(["reference_tags", 2, "corners_m"], SIMULATED["reference_tags"][2]["corners_m"][::-1]),
     "reference_tags[2].corners_m: counter-clockwise seen from above: give the printed top-left, top-right, "
     "bottom-right, bottom-left corners of the face-up tag"),
    (edit(["reference_tags", 0, "corners_m", 1], [0.37, 0.73, 0.0]),
     "reference_tags[0].corners_m: not a square: sides 0.4327, 0.6, 0.24, 0.24 m"),
    (edit(["reference_tags", 0, "corners_m", 3], [0.13, 0.13]), "reference_tags[0].corners_m[3][2]: missing item"),
    (edit(["reference_tags"], SIMULATED["reference_tags"][:1]),
     "reference_tags: tuple should have at least 2 items after validation, not 1"),
    (edit(["robots", 1, "tag_id"], 2), "robots[1].tag_id: tag id 2 is already used by reference_tags[2].tag_id"),
    (edit(["robots", 1, "tag_id"], 587), "robots[1].tag_id: input should be less than 587, got 587"),
    (edit(["robots", 2, "robot_id"], 1), "robots[2].robot_id: robot id 1 is already used by robots[0].robot_id"),
    (edit(["robots", 2, "robot_id"], 255), "robots[2].robot_id: input should be less than or equal to 254, got 255"),
    (edit(["robots", 0, "role"], "chaser"), "robots[0].role: input should be 'pursuer' or 'evader', got \"chaser\""),
    (edit(["robots", 0, "height_m"], "0.12"), 'robots[0].height_m: input should be a valid number, got "0.12"'),
    (edit(["robots", 0, "heading_offset"], 90), "robots[0].heading_offset: unknown key"),
    (edit(["robots", 0, "port"], delete=True), "robots[0].port: missing required key"),
    (edit(["robots", 2, "role"], "evader"), "simulated_evader: the evader is a robot (robots[2]); remove this key"),
    (edit(["simulation"], {"robot_starts": {"p7": [1.0, 1.0, 90.0]}}),
     "simulation.robot_starts.p7: no robot of that name; robots: p0, p1, p2"),
    (edit(["simulation"], {"robot_starts": {"p0": [0.05, 1.0, 90.0]}}),
     "simulation.robot_starts.p0: (0.05, 1) is not inside arena 'training': a robot centre needs x within 0.1-3.5, "
     "y within 0.1-4.9"),
    (edit(["simulated_evader", "start_m"], [1.0, 5.2]),
     "simulated_evader.start_m: (1, 5.2) is not inside arena 'training'"),
    (edit(["arena"], "missing.json"), "arena: labs/missing.json: no such file"),
    (edit(["arena"], "lab-floor"), "arena: lab-floor: no shipped arena of that name; shipped: gap-left, gap-middle, staggered, training, validation"),
    (edit(["loop_hz"], 0.5), "loop_hz: input should be greater than or equal to 1, got 0.5"),
    (edit(["safety", "tag_lost_s"], 0), "safety.tag_lost_s: input should be greater than 0, got 0"),
    (edit(["safety", "shield_margin_m"], 0.5), "safety.shield_margin_m: input should be less than or equal to 0.2"),
]


@pytest.mark.parametrize("mutate, message", CASES)
def test_errors_name_file_field_and_reason(mutate, message):
    data = copy.deepcopy(SIMULATED)
    mutate(data)
    with pytest.raises(LabError) as caught:
        parse_lab(json.dumps(data), "labs/my-lab.json", "labs")
    lines = str(caught.value).splitlines()
    assert any(line.startswith(f"labs/my-lab.json: {message}") for line in lines), lines


def test_two_evaders_and_no_pursuer():
    data = copy.deepcopy(SIMULATED)
    del data["simulated_evader"]
    for robot in data["robots"]:
        robot["role"] = "evader"
    with pytest.raises(LabError) as caught:
        parse_lab(json.dumps(data), "lab.json")
    assert caught.value.problems == [("robots", "need at least one robot with role pursuer"),
                                     ("robots[1].role", "only one evader, robots[0] is one already"),
                                     ("robots[2].role", "only one evader, robots[0] is one already")]


def test_too_many_pursuers_for_the_arena():
    data = copy.deepcopy(SIMULATED)
    data["robots"] = [dict(data["robots"][0], name=f"r{i}", robot_id=i, tag_id=30 + i) for i in range(10)]
    with pytest.raises(LabError, match="robots: 10 pursuers, arena 'training' fits at most 9"):
        parse_lab(json.dumps(data), "lab.json")


def test_files_arena_paths_and_json_errors(tmp_path):
    shutil.copy(REPO / "arenas" / "validation.json", tmp_path / "floor.json")
    data = dict(SIMULATED, arena="floor.json")
    (tmp_path / "lab.json").write_text(json.dumps(data))
    assert load_lab(tmp_path / "lab.json").arena_model.name == "validation"  # relative to the lab file
    with pytest.raises(LabError, match=r"nowhere\.json: no such file"):
        load_lab(tmp_path / "nowhere.json")
    with pytest.raises(LabError, match="no shipped lab of that name; shipped: example-lab, simulated-lab"):
        load_lab("my-lab")
    (tmp_path / "broken.json").write_text('{"name": "x",')
    with pytest.raises(LabError, match=r"broken\.json: invalid JSON"):
        load_lab(tmp_path / "broken.json")


# --- dacoop tags, dacoop calibrate --------------------------------------------------------------


def test_tags_command_writes_one_sheet_per_tag_size(tmp_path, capsys):
    assert main(["tags", "--lab", "example-lab", "--out", str(tmp_path / "tags.pdf")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tags-100mm.pdf", "tags-160mm.pdf"]
    out = capsys.readouterr().out
    assert "tags [10, 11, 12, 20] at 100 mm" in out and "tags [0, 1, 2, 3] at 160 mm" in out
    assert main(["tags", "5", "7", "--size-mm", "50", "--out", str(tmp_path / "two.png"), "--dpi", "100"]) == 0
    sheet = cv2.imread(str(tmp_path / "two.png"), cv2.IMREAD_GRAYSCALE)
    assert sheet.shape == (int(0.297 / 0.0254 * 100), int(0.210 / 0.0254 * 100))  # A4 at 100 dpi
    assert [d.tag_id for d in TagDetector().detect(sheet)] == [5, 7]
    assert main(["tags", "5", "--out", str(tmp_path / "x.pdf")]) == 1
    assert "give tag ids and --size-mm, or --lab FILE" in capsys.readouterr().err


def test_calibrate_writes_intrinsics_into_the_lab_file(tmp_path, capsys):
    from dacoop.robots.calibration import CharucoBoardSpec, render_charuco_views

    lab_path = tmp_path / "lab.json"
    data = copy.deepcopy(SIMULATED)
    true_K = np.array(data["cameras"][1]["intrinsics"]["K"])
    data["cameras"][1]["intrinsics"] = None
    lab_path.write_text(json.dumps(data))
    model = load_lab("simulated-lab").cameras[1].camera_model()
    shots = tmp_path / "shots"
    shots.mkdir()
    for k, image in enumerate(render_charuco_views(CharucoBoardSpec(), model, n_views=10, seed=1)):
        cv2.imwrite(str(shots / f"view{k:02d}.png"), image)
    assert main(["calibrate", "--lab", str(lab_path), "--camera", "cam1", str(shots)]) == 0
    assert "RMS reprojection" in capsys.readouterr().out
    intrinsics = load_lab(lab_path).cameras[1].intrinsics
    assert intrinsics.views_used == 10 and intrinsics.rms_px < 0.3
    assert (intrinsics.width, intrinsics.height) == (800, 640)
    np.testing.assert_allclose(np.array(intrinsics.K)[[0, 1], [0, 1]], true_K[[0, 1], [0, 1]], rtol=0.005)
    assert main(["calibrate", "--lab", str(lab_path), str(shots)]) == 1
    assert "give --camera, one of cam0, cam1" in capsys.readouterr().err
