"""The viewer's arena editor without a browser: the edits as pure functions, the overlap test with
hand-worked numbers, and the edit and save commands through the viewer's command queue.

The browser's drag, resize, add and save are in test_viewer_browser.py.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from dacoop.sim.arena import ArenaError, Box, Circle, Polygon, check_files, load_arena
from dacoop.viewer.app import Viewer
from dacoop.viewer.editor import NEW_BOX_M, extent, moved, overlap_m, overlaps, resized, snapped, with_box, without
from dacoop.viewer.settings import ViewerConfig
from tests.conftest import make_arena
from tests.test_viewer import wait_until

REPO = Path(__file__).resolve().parent.parent


def box(x, y) -> Box:
    return Box(type="box", x_m=x, y_m=y)


def circle(centre, r) -> Circle:
    return Circle(type="circle", center_m=centre, radius_m=r)


# -- overlaps, by hand ------------------------------------------------------------------------


def test_overlap_of_boxes_is_the_least_shift_that_parts_them():
    a = box((0.0, 1.0), (0.0, 1.0))
    # x overlaps 1.0 - 0.8 = 0.2, y 1.0 - 0.5 = 0.5: moving 0.2 along x parts them.
    assert overlap_m(a, box((0.8, 2.0), (0.5, 1.5))) == pytest.approx(0.2)
    assert overlap_m(a, box((1.0, 2.0), (0.0, 1.0))) == pytest.approx(0.0)  # a shared side: touching
    assert overlap_m(a, box((1.5, 2.0), (0.0, 1.0))) == pytest.approx(-0.5)  # 0.5 m apart


def test_overlap_of_a_circle_with_a_box_and_a_circle():
    a = box((0.0, 1.0), (0.0, 1.0))
    assert overlap_m(a, circle((1.3, 0.5), 0.5)) == pytest.approx(0.2)  # centre 0.3 m right of the side
    assert overlap_m(a, circle((2.0, 0.5), 0.5)) == pytest.approx(-0.5)
    # Beyond the corner (1, 1): the centre (1.3, 1.4) is 0.5 m from it, the circle touches it.
    assert overlap_m(a, circle((1.3, 1.4), 0.5)) == pytest.approx(0.0, abs=1e-12)
    # From (1.2, 1.2) the corner is 0.2 * sqrt(2) = 0.2828 m away: 0.5 - 0.2828 deep.
    assert overlap_m(circle((1.2, 1.2), 0.5), a) == pytest.approx(0.5 - 0.2 * math.sqrt(2))
    assert overlap_m(circle((0.0, 0.0), 1.0), circle((1.5, 0.0), 1.0)) == pytest.approx(0.5)
    assert overlap_m(circle((0.0, 0.0), 1.0), circle((0.0, 0.0), 0.5)) == pytest.approx(1.5)


def test_overlap_of_a_triangle_and_a_box():
    triangle = Polygon(type="polygon", vertices_m=((0.0, 0.0), (2.0, 0.0), (0.0, 2.0)))
    # The box's corner (0.9, 0.9) lies 0.2 / sqrt(2) = 0.1414 m inside the hypotenuse x + y = 2.
    assert overlap_m(triangle, box((0.9, 1.5), (0.9, 1.5))) == pytest.approx(0.2 / math.sqrt(2))
    assert overlap_m(triangle, box((1.0, 1.5), (1.0, 1.5))) == pytest.approx(0.0, abs=1e-12)


def test_an_edit_may_keep_an_overlap_the_arena_had_but_make_no_new_one():
    arena = make_arena([{"type": "box", "name": "a", "x_m": [1.0, 2.0], "y_m": [2.0, 2.5]},
                        {"type": "box", "x_m": [1.9, 2.5], "y_m": [2.4, 3.0]},  # crosses a by 0.1 m
                        {"type": "box", "x_m": [2.5, 3.0], "y_m": [2.4, 3.0]}])  # touches the second
    assert overlaps(arena, 1) == pytest.approx({0: 0.1}) and overlaps(arena, 2) == {}
    assert overlaps(moved(arena, 1, (0.0, 0.05)), 1) == pytest.approx({0: 0.05})  # crossing a still, as it was
    with pytest.raises(ArenaError, match=r"^edited arena: obstacles\[2\]: overlaps obstacles\[1\] by 0.05 m$"):
        moved(arena, 2, (-0.05, 0.0))
    with pytest.raises(ArenaError, match=r"obstacles\[3\]: overlaps obstacles\[0\] \(a\) by 0.15 m"):
        with_box(arena, (1.0, 2.25))  # a new box: any overlap is new


# -- edits ------------------------------------------------------------------------------------


def test_moving_and_resizing_keep_round_numbers():
    arena = load_arena("training")
    edited = moved(arena, 0, snapped((0.0512, -0.0049)))  # a drag of 51 x -5 mm snaps to 5 cm x 0
    assert edited.obstacles[0].x_m == (0.95, 1.6) and edited.obstacles[0].y_m == (1.0, 1.1)
    assert edited.obstacles[1:] == arena.obstacles[1:] and edited.spawn == arena.spawn
    grown = resized(edited, 2, (1.0, 0.2))  # o3 is 0.8 x 0.1 m about (1.8, 2.5)
    assert grown.obstacles[2].x_m == (1.3, 2.3) and grown.obstacles[2].y_m == (2.4, 2.6)
    assert grown.obstacles[2].name == "o3"


def test_resizing_a_polygon_stretches_it_about_its_centre_and_a_circle_takes_the_width():
    arena = make_arena([{"type": "polygon", "vertices_m": [[1.0, 2.0], [2.0, 2.0], [1.5, 3.0]]},
                        {"type": "circle", "center_m": [2.8, 3.0], "radius_m": 0.2}])
    edited = resized(arena, 0, (0.5, 2.0))  # 1 x 1 m about (1.5, 2.5): half as wide, twice as tall
    np.testing.assert_allclose(edited.obstacles[0].vertices_m, [[1.25, 1.5], [1.75, 1.5], [1.5, 3.5]])
    assert resized(arena, 1, (0.6, 9.9)).obstacles[1].radius_m == 0.3
    centre, size = extent(edited.obstacles[0])
    np.testing.assert_allclose([*centre, *size], [1.5, 2.5, 0.5, 2.0])


def test_adding_and_removing_a_box():
    arena = load_arena("training")
    added = with_box(arena, (0.5, 2.5))
    assert len(added.obstacles) == 6 and added.obstacles[5].x_m == (0.35, 0.65)
    np.testing.assert_allclose(extent(added.obstacles[5])[1], [NEW_BOX_M, NEW_BOX_M])
    assert without(added, 5).obstacles == arena.obstacles
    assert [ob.name for ob in without(arena, 0).obstacles] == ["o2", "o3", "o4", "o5"]


@pytest.mark.parametrize("edit, problem", [
    (lambda a: with_box(a, (1.8, 2.5)), "edited arena: obstacles[5]: overlaps obstacles[2] (o3) by 0.2 m"),
    (lambda a: moved(a, 0, (0.0, -0.5)), "edited arena: spawn.pursuers: overlaps obstacles[0] (o1)"),
    (lambda a: moved(a, 3, (0.0, 0.5)), "edited arena: spawn.evader: overlaps obstacles[3] (o4)"),
    (lambda a: moved(a, 1, (1.0, 0.0)), "edited arena: obstacles[1]: outside the arena [0, 3.6] x [0, 5] m"),
    (lambda a: resized(a, 0, (0.0, 0.1)), "edited arena: obstacles[0].x_m: need lo < hi"),
])
def test_an_edit_that_breaks_the_arena_says_what_breaks(edit, problem):
    with pytest.raises(ArenaError) as error:
        edit(load_arena("training"))
    assert str(error.value).startswith(problem)


# -- the commands -----------------------------------------------------------------------------


@pytest.fixture
def lab(tmp_path) -> Path:
    path = tmp_path / "lab.json"
    shutil.copy(REPO / "arenas" / "training.json", path)
    return path


@pytest.fixture
def viewer(lab):
    viewer = Viewer(ViewerConfig(arena=str(lab), port=0, seed=1, controller="apf")).start()
    viewer.commands.put(("pause",))
    yield viewer
    viewer.close()


def done(viewer) -> None:
    """Wait until the simulation thread has carried out every queued command (they run in
    order: a change of speed queued last shows when they have)."""
    speed = "2x" if viewer.speed != "2x" else "1x"
    viewer.commands.put(("speed", speed))
    wait_until(lambda: viewer.speed == speed, what="the commands")


def test_edit_commands_change_the_running_arena_and_refusals_change_nothing(viewer):
    viewer.commands.put(("move_obstacle", 0, (0.05, 0.0)))
    viewer.commands.put(("select_obstacle", 2))
    viewer.commands.put(("resize_obstacle", (1.0, 0.2)))
    viewer.commands.put(("click", np.array([0.5, 2.5])))
    viewer.commands.put(("add_box",))
    done(viewer)
    obstacles = viewer.env.arena.obstacles
    assert obstacles[0].x_m == (0.95, 1.6) and obstacles[2].x_m == (1.3, 2.3) and obstacles[5].x_m == (0.35, 0.65)
    assert viewer.selected == 5 and viewer.edited and viewer.env.step_count == 0  # each edit starts an episode
    assert viewer.controls.width.value == pytest.approx(0.3) and viewer.controls.obstacle.value == "obstacles[5]"
    arena = viewer.env.arena
    viewer.commands.put(("place_obstacle", (1.8, 2.5)))  # onto o3: refused
    viewer.commands.put(("move_obstacle", 3, (0.0, 0.6)))  # over the evader's spawn region: refused
    done(viewer)
    assert viewer.env.arena is arena
    viewer.commands.put(("remove_obstacle",))
    done(viewer)
    assert len(viewer.env.arena.obstacles) == 5 and viewer.selected is None


def test_save_writes_a_file_that_arena_check_passes_and_the_viewer_then_watches(viewer, lab, tmp_path, capsys):
    viewer.commands.put(("move_obstacle", 1, (0.0, 0.2)))
    out = lab.parent / "edited.json"
    viewer.commands.put(("save_arena", str(out)))
    done(viewer)
    assert check_files([str(out)]) == 0
    assert load_arena(out) == viewer.env.arena and load_arena(out).obstacles[1].y_m == (1.2, 1.3)
    assert viewer.watcher.path == out and not viewer.edited
    assert "Arena saved" in capsys.readouterr().err


@pytest.mark.parametrize("path, refusal", [
    ("", "type the path of the arena file"),
    ("/etc/edited.json", "is not a file this viewer may write"),
    (str(REPO / "arenas" / "training.json"), "is not a file this viewer may write"),  # shipped: never
    ("{lab}/../notes.txt", "is not a file this viewer may write"),
    ("{lab}/config.json", "exists and is no arena file: not overwritten"),
])
def test_save_writes_only_json_files_in_the_save_folders_and_replaces_only_arena_files(viewer, lab, path, refusal,
                                                                                        capsys):
    (lab.parent / "config.json").write_text('{"recipe": "fast"}')
    shipped = (REPO / "arenas" / "training.json").read_bytes()
    viewer.commands.put(("save_arena", path.format(lab=lab.parent)))
    done(viewer)
    assert refusal in capsys.readouterr().err
    assert (lab.parent / "config.json").read_text() == '{"recipe": "fast"}'
    assert (REPO / "arenas" / "training.json").read_bytes() == shipped
