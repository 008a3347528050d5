"""Arena files: the shipped arenas against the spec, every kind of broken file, fuzzing, schema."""

from __future__ import annotations

import copy
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from dacoop.sim.arena import (
    ROBOT_RADIUS_M,
    Arena,
    ArenaError,
    Box,
    Circle,
    Polygon,
    arena_schema,
    check_files,
    load_arena,
    main,
    parse_arena,
    shipped_arenas,
)

ROOT = Path(__file__).resolve().parents[1]
ARENAS = ROOT / "arenas"
TRAINING = json.loads((ARENAS / "training.json").read_text())


# --- the shipped arenas -------------------------------------------------------------------------

def test_shipped_arenas_are_listed_and_declare_the_schema():
    assert shipped_arenas() == ["gap-left", "gap-middle", "staggered", "training", "validation"]
    for name in shipped_arenas():
        assert json.loads((ARENAS / f"{name}.json").read_text())["$schema"] == "./arena.schema.json"


def test_training_arena_is_arena_a():
    arena = load_arena("training")
    assert arena.name == "training"
    assert arena.size_m == (3.6, 5.0)
    assert all(isinstance(ob, Box) for ob in arena.obstacles)
    assert {ob.name: (ob.x_m, ob.y_m) for ob in arena.obstacles} == {
        "o1": ((0.90, 1.55), (1.00, 1.10)),
        "o2": ((2.05, 2.70), (1.00, 1.10)),
        "o3": ((1.40, 2.20), (2.45, 2.55)),
        "o4": ((0.90, 1.55), (3.90, 4.00)),
        "o5": ((2.05, 2.70), (3.90, 4.00)),
    }
    o1, o2 = arena.obstacles[:2]
    assert o1.x_m[0] - 0.0 == pytest.approx(0.9)
    assert arena.size_m[0] - o2.x_m[1] == pytest.approx(0.9)
    assert o2.x_m[0] - o1.x_m[1] == pytest.approx(0.5)
    pursuers, evader = arena.spawn.pursuers, arena.spawn.evader
    assert (pursuers.x_m, pursuers.y_m, pursuers.row_spacing_m) == ((0.2, 3.4), (0.2, 0.8), 0.4)
    assert (evader.x_m, evader.y_m) == ((0.2, 3.4), (4.2, 4.8))
    assert arena.default_pursuers == 3
    # The spec's U[0.2, 2.6] for the first of three pursuers.
    assert pursuers.x_m[1] - pursuers.row_spacing_m * 2 == pytest.approx(2.6)


def test_validation_arena_is_arena_b():
    arena, training = load_arena("validation"), load_arena("training")
    assert arena.size_m == (3.6, 5.0)
    (o6,) = arena.obstacles
    assert (o6.name, o6.x_m, o6.y_m) == ("o6", (0.0, 3.2), (1.00, 1.10))
    assert arena.size_m[0] - o6.x_m[1] == pytest.approx(0.4)
    assert arena.spawn == training.spawn
    assert arena.default_pursuers == 3


def test_a_row_of_nine_fits_the_shipped_arenas():
    # 3.2 m of x range at 0.4 m spacing: 8 gaps, 9 pursuers; the 9th needs the float tolerance.
    arena = load_arena("training")
    assert arena.max_pursuers() == 9
    arena.check_pursuers(1)
    arena.check_pursuers(9)
    for n in (0, 10):
        with pytest.raises(ValueError, match=rf"'training' fits 1 to 9 pursuers .* got {n}"):
            arena.check_pursuers(n)


def test_the_documented_example_is_a_valid_arena():
    doc = (ROOT / "docs" / "arena-format.md").read_text()
    arena = parse_arena(re.search(r"```json\n(.*?)```", doc, re.S).group(1), "arena-format.md")
    assert [type(ob) for ob in arena.obstacles] == [Box, Circle, Polygon]
    assert arena.max_pursuers() == 10  # 3.6 m of range at 0.4 m spacing


def test_load_arena_by_name_path_and_object():
    by_name = load_arena("training")
    assert load_arena(ARENAS / "training.json") == by_name
    assert load_arena(str(ARENAS / "training.json")) == by_name
    assert load_arena(by_name) is by_name


def test_polygon_vertices_are_counter_clockwise():
    box = Box(type="box", x_m=(1.0, 2.0), y_m=(3.0, 3.5))
    assert box.polygon_vertices() == [(1.0, 3.0), (2.0, 3.0), (2.0, 3.5), (1.0, 3.5)]
    clockwise = Polygon(type="polygon", vertices_m=[(0.0, 0.0), (0.0, 1.0), (1.0, 0.0)])
    assert clockwise.polygon_vertices() == [(1.0, 0.0), (0.0, 1.0), (0.0, 0.0)]


def test_spawn_positions_follow_the_row_rule():
    arena = load_arena("training")
    pursuers, evader = arena.spawn_positions(3, np.random.default_rng(7))
    assert pursuers.shape == (3, 2) and evader.shape == (2,)
    assert 0.2 <= pursuers[0, 0] <= 2.6 and 0.2 <= pursuers[0, 1] <= 0.8
    np.testing.assert_allclose(np.diff(pursuers, axis=0), [[0.4, 0.0], [0.4, 0.0]])
    assert 0.2 <= evader[0] <= 3.4 and 4.2 <= evader[1] <= 4.8
    again = arena.spawn_positions(3, np.random.default_rng(7))
    np.testing.assert_array_equal(again[0], pursuers)
    np.testing.assert_array_equal(again[1], evader)
    full_row, _ = arena.spawn_positions(9, np.random.default_rng(0))
    assert full_row[0, 0] == 0.2 and full_row[-1, 0] == pytest.approx(3.4)
    with pytest.raises(ValueError, match="got 10"):
        arena.spawn_positions(10, np.random.default_rng(0))


def test_arena_built_in_python_is_validated_and_frozen():
    with pytest.raises(ValidationError, match=r"obstacles\[0\]: outside the arena"):
        Arena(name="x", size_m=(1.0, 1.0), obstacles=[Circle(type="circle", center_m=(1.0, 0.5), radius_m=0.2)],
              spawn=TRAINING["spawn"], default_pursuers=1)
    with pytest.raises(ValidationError):
        load_arena("training").name = "changed"


# --- broken files ----------------------------------------------------------------------------

def _training_with(edit) -> dict:
    data = copy.deepcopy(TRAINING)
    edit(data)
    return data


def _add_obstacle(obstacle: dict):
    return lambda d: d["obstacles"].append(obstacle)


def _set(value, *path):
    def edit(d):
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value
    return edit


def _delete(*path):
    def edit(d):
        for key in path[:-1]:
            d = d[key]
        del d[path[-1]]
    return edit


BROKEN = {
    "missing field": (_delete("spawn", "evader"), "spawn.evader: missing required key"),
    "missing top-level field": (_delete("default_pursuers"), "default_pursuers: missing required key"),
    "mistyped number": (_set("3.6", "size_m", 0), 'size_m[0]: input should be a valid number, got "3.6"'),
    "float for an int": (_set(3.0, "default_pursuers"), "default_pursuers: input should be a valid integer, got 3.0"),
    "bool for an int": (_set(True, "default_pursuers"), "default_pursuers: input should be a valid integer, got true"),
    "short pair": (_set([0.2], "spawn", "evader", "x_m"), "spawn.evader.x_m[1]: missing item"),
    "long pair": (_set([0.2, 0.3, 0.4], "spawn", "evader", "x_m"), "spawn.evader.x_m: tuple should have at most 2 items"),
    "zero size": (_set(0, "size_m", 1), "size_m[1]: input should be greater than 0"),
    "NaN": (_set(math.nan, "size_m", 0), "size_m[0]: input should be a finite number, got NaN"),
    "infinity": (_set(math.inf, "obstacles", 2, "y_m", 1), "obstacles[2].y_m[1]: input should be a finite number"),
    "huge number": (_set(1e300, "obstacles", 2, "y_m", 1), "obstacles[2].y_m[1]: input should be less than or equal to 1000"),
    "unknown key": (_set("red", "obstacles", 1, "colour"), "obstacles[1].colour: unknown key"),
    "unknown top-level key": (_set([], "obstacle"), "obstacle: unknown key"),
    "unknown obstacle type": (_set("triangle", "obstacles", 0, "type"),
                              'obstacles[0].type: need one of box, polygon, circle, got "triangle"'),
    "missing obstacle type": (_delete("obstacles", 0, "type"), "obstacles[0].type: missing required key"),
    "reversed range": (_set([4.8, 4.2], "spawn", "evader", "y_m"), "spawn.evader.y_m: need lo < hi, got [4.8, 4.2]"),
    "empty range": (_set([1.2, 1.2], "obstacles", 0, "x_m"), "obstacles[0].x_m: need lo < hi, got [1.2, 1.2]"),
    "polygon of 2 points": (_add_obstacle({"type": "polygon", "vertices_m": [[1, 2], [2, 2]]}),
                            "obstacles[5].vertices_m: need at least 3 points, got 2"),
    "non-convex polygon": (_add_obstacle({"type": "polygon",
                                          "vertices_m": [[0.5, 2.0], [1.0, 2.2], [0.5, 2.4], [0.7, 2.2]]}),
                           "obstacles[5].vertices_m: not convex: the outline turns the other way at vertex 3"),
    "self-crossing polygon": (_add_obstacle({"type": "polygon", "vertices_m": [
        [1.8 + 0.3 * math.cos(math.pi / 2 + k * 4 * math.pi / 5), 1.8 + 0.3 * math.sin(math.pi / 2 + k * 4 * math.pi / 5)]
        for k in range(5)]}), "obstacles[5].vertices_m: not convex: the outline crosses itself (winds 2 times)"),
    "collinear polygon": (_add_obstacle({"type": "polygon", "vertices_m": [[0.5, 2.0], [0.7, 2.0], [0.9, 2.0], [0.7, 2.3]]}),
                          "obstacles[5].vertices_m: degenerate at vertex 1"),
    "box outside the arena": (_set([2.05, 3.7], "obstacles", 4, "x_m"),
                              "obstacles[4]: outside the arena [0, 3.6] x [0, 5] m: spans x 2.05-3.7, y 3.9-4"),
    "circle outside the arena": (_add_obstacle({"type": "circle", "center_m": [0.05, 2.5], "radius_m": 0.1}),
                                 "obstacles[5]: outside the arena"),
    "spawn region at the wall": (_set([0.05, 3.4], "spawn", "pursuers", "x_m"),
                                 "spawn.pursuers: centres must keep the robot radius 0.1 m from the walls"),
    "spawn region inside an obstacle": (_set([3.8, 4.8], "spawn", "evader", "y_m"),
                                        "spawn.evader: overlaps obstacles[3] (o4): a robot centred in the region "
                                        "comes within 0 m of it, need at least 0.1 m"),
    "spawn region too close to an obstacle": (_set([0.2, 0.95], "spawn", "pursuers", "y_m"),
                                              "spawn.pursuers: overlaps obstacles[0] (o1): a robot centred in the "
                                              "region comes within 0.05 m of it"),
    "spawn region too small for the row": (_set([0.2, 0.9], "spawn", "pursuers", "x_m"),
                                           "spawn.pursuers.x_m: too narrow for a row of 3 pursuers (default_pursuers) "
                                           "at 0.4 m spacing: 0.7 m wide, fits up to 2"),
    "too many default pursuers": (_set(10, "default_pursuers"), "spawn.pursuers.x_m: too narrow for a row of 10"),
    "overlapping row": (_set(0.15, "spawn", "pursuers", "row_spacing_m"),
                        "spawn.pursuers.row_spacing_m: must be at least two robot radii (0.2 m)"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_file_names_file_field_and_reason(case, tmp_path):
    edit, expected = BROKEN[case]
    path = tmp_path / "lab.json"
    path.write_text(json.dumps(_training_with(edit)))
    with pytest.raises(ArenaError) as caught:
        load_arena(path)
    lines = str(caught.value).splitlines()
    assert any(line.startswith(f"{path}: {expected}") for line in lines), lines


def test_every_problem_gets_its_own_line(tmp_path):
    path = tmp_path / "lab.json"
    path.write_text(json.dumps(_training_with(lambda d: (_set([0.2, 0.95], "spawn", "pursuers", "y_m")(d),
                                                          _set([2.05, 3.7], "obstacles", 4, "x_m")(d)))))
    with pytest.raises(ArenaError) as caught:
        load_arena(path)
    lines = str(caught.value).splitlines()
    assert [line.split(": ")[1] for line in lines] == ["obstacles[4]", "spawn.pursuers", "spawn.pursuers"]
    assert "(o1)" in lines[1] and "(o2)" in lines[2]
    assert caught.value.source == str(path) and len(caught.value.problems) == 3


def test_invalid_json_names_line_and_column(tmp_path):
    path = tmp_path / "lab.json"
    path.write_text('{\n  "name": "lab"\n  "size_m": [1, 2]\n}\n')
    with pytest.raises(ArenaError, match=rf"^{path}: invalid JSON: .* at line 3 column 3$"):
        load_arena(path)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ArenaError, match=rf"^{tmp_path / 'nope.json'}: no such file$"):
        load_arena(tmp_path / "nope.json")
    with pytest.raises(ArenaError, match=r"^lab: no shipped arena of that name; shipped: gap-left, gap-middle, staggered, training, validation"):
        load_arena("lab")
    with pytest.raises(ArenaError, match="cannot read"):
        load_arena(tmp_path)


# --- geometry of the spawn-clearance check, worked by hand ---------------------------------------

def _with_obstacle(obstacle: dict) -> str:
    return json.dumps(_training_with(_add_obstacle(obstacle)))


@pytest.mark.parametrize("radius_m, ok", [(0.01, True), (0.02, False)])
def test_circle_near_a_region_corner_is_checked_exactly(radius_m, ok):
    # Pursuer region corner (3.4, 0.8); centre 0.08 m off in x and y: 0.1131 m away, so a circle
    # of 0.01 m leaves 0.1031 m (clear) and one of 0.02 m leaves 0.0931 m. An inflated
    # rectangle would reject both.
    text = _with_obstacle({"type": "circle", "center_m": [3.48, 0.88], "radius_m": radius_m})
    if ok:
        parse_arena(text)
    else:
        with pytest.raises(ArenaError, match=r"spawn.pursuers: overlaps obstacles\[5\]: .* within 0.0931 m"):
            parse_arena(text)


@pytest.mark.parametrize("shift_m, ok", [(0.0, True), (-0.02, False), (-0.2, False)])
def test_polygon_near_a_region_corner_is_checked_exactly(shift_m, ok):
    # A triangle whose tip points at the corner (3.4, 0.8) from 0.08 m off in x and y: 0.1131 m,
    # clear; shifted 0.02 m closer, 0.0849 m; shifted 0.2 m it crosses the region.
    tip = [[3.48, 0.88], [3.58, 0.90], [3.50, 0.98]]
    text = _with_obstacle({"type": "polygon", "vertices_m": [[x + shift_m, y + shift_m] for x, y in tip]})
    if ok:
        parse_arena(text)
    else:
        with pytest.raises(ArenaError, match=r"spawn.pursuers: overlaps obstacles\[5\]: .* within (0.0849|0) m"):
            parse_arena(text)


def test_touching_is_allowed():
    # Region top 0.9 m leaves exactly the radius below o1/o2 (y 1.0); o6 touches the left wall.
    parse_arena(json.dumps(_training_with(_set([0.2, 0.9], "spawn", "pursuers", "y_m"))))
    assert load_arena("validation").obstacles[0].x_m[0] == 0.0


# --- the evader must be within the pursuers' reach -----------------------------------------------

UNREACHABLE = "spawn.evader: out of the pursuers' reach: no way from their spawn row to this region"


def _wall_across(y_m: float, gap_m: float = 0.0) -> dict:
    """A 0.1 m thick wall across arena (a) at height y_m, leaving gap_m open at the right wall."""
    return {"type": "box", "x_m": [0.0, 3.6 - gap_m], "y_m": [y_m, y_m + 0.1]}


@pytest.mark.parametrize("obstacle, ok", [
    (_wall_across(1.8), False),  # closes the arena from wall to wall, clear of o1-o5
    (_wall_across(1.8, gap_m=0.3), True),  # a robot (0.2 m) passes
    (_wall_across(1.8, gap_m=0.1), False),
    # The evader's region (x 0.2-3.4, y 4.2-4.8) walled off under it: a band from the left wall
    # rising to the right wall, between o4/o5 (top 4.0) and the region's lowest centres (4.2 - 0.1).
    ({"type": "polygon", "vertices_m": [[0.0, 4.02], [3.6, 4.02], [3.6, 4.08], [0.0, 4.06]]}, False),
    ({"type": "polygon", "vertices_m": [[0.0, 4.02], [3.3, 4.02], [3.3, 4.08], [0.0, 4.06]]}, True),
    ({"type": "circle", "center_m": [1.8, 1.8], "radius_m": 0.5}, True),
])
def test_an_evader_the_pursuers_cannot_reach_is_refused(obstacle, ok):
    text = _with_obstacle(obstacle)
    if ok:
        parse_arena(text)
    else:
        with pytest.raises(ArenaError, match=re.escape(UNREACHABLE)):
            parse_arena(text)


def test_a_row_of_circles_closes_the_way_where_its_gaps_are_too_narrow():
    # Circles of radius 0.2 m across arena (a) (its boxes removed), from the left wall to the
    # right one (centres 0.2 and 3.4 m): 0.5 m apart they leave 0.1 m gaps, too narrow for a
    # robot 0.2 m across; 0.8 m apart, 0.4 m gaps.
    def row(step_m):
        xs = [*np.arange(0.2, 3.4, step_m), 3.4]
        return {"obstacles": [{"type": "circle", "center_m": [float(x), 3.85], "radius_m": 0.2} for x in xs]}

    base = _training_with(_set([], "obstacles"))
    with pytest.raises(ArenaError, match=re.escape(UNREACHABLE)):
        parse_arena(json.dumps(base | row(0.5)))
    assert len(parse_arena(json.dumps(base | row(0.8))).obstacles) == 5


# --- any input gives an Arena or an ArenaError --------------------------------------------------

KEYS = ["name", "description", "size_m", "obstacles", "spawn", "default_pursuers", "type", "box", "polygon",
        "circle", "x_m", "y_m", "vertices_m", "center_m", "radius_m", "pursuers", "evader", "row_spacing_m", "$schema"]
EXTREMES = [0, -0.0, 5e-324, -5e-324, 1e-12, 1e308, -1e308, math.inf, -math.inf, math.nan, 10**400, -(10**30),
            -1, 1, True, False, None, "", "0.4", [], {}, [0.2, 0.2], [1e308, -1e308]]
json_scalars = (st.none() | st.booleans() | st.integers() | st.floats() | st.sampled_from(EXTREMES[:14])
                | st.text(max_size=8))
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6),
                                                                inner, max_size=5),
    max_leaves=25)


def _node_paths(node, prefix=()):
    yield prefix
    children = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in children:
        yield from _node_paths(child, prefix + (key,))


# The training arena plus one circle and one polygon, so every obstacle type gets mutated.
FUZZ_BASE = _training_with(lambda d: d["obstacles"].extend([
    {"type": "circle", "center_m": [1.8, 1.8], "radius_m": 0.2},
    {"type": "polygon", "vertices_m": [[0.3, 3.0], [0.7, 3.0], [0.5, 3.3]]}]))


@st.composite
def mutated_training(draw):
    data = copy.deepcopy(FUZZ_BASE)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_node_paths(data))[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        key, value = path[-1], parent[path[-1]]
        action = draw(st.sampled_from(["drop", "replace", "extreme", "nudge", "nudge", "nudge"]))
        if action == "drop":
            del parent[key]
        elif action == "replace":
            parent[key] = draw(json_values)
        elif action == "extreme":
            # A copy: EXTREMES holds lists and dicts that a later nudge would change for good,
            # and with them what the next examples draw (Hypothesis calls that flaky).
            parent[key] = copy.deepcopy(draw(st.sampled_from(EXTREMES)))
        elif isinstance(value, float):
            parent[key] = value + draw(st.floats(-1.0, 1.0))
        elif isinstance(value, int):
            parent[key] = value + draw(st.integers(-3, 8))
    return data


def _point_box_distance(p, box: Box) -> float:
    dx = max(box.x_m[0] - p[0], 0.0, p[0] - box.x_m[1])
    dy = max(box.y_m[0] - p[1], 0.0, p[1] - box.y_m[1])
    return math.hypot(dx, dy)


def _assert_arena_or_arena_error(text):
    try:
        arena = parse_arena(text, "fuzz.json")
    except ArenaError as error:
        assert error.problems
        assert all(line.startswith("fuzz.json: ") for line in str(error).splitlines())
        return
    # Whatever was accepted spawns robots inside the walls and clear of the boxes.
    assert 1 <= arena.default_pursuers <= arena.max_pursuers()
    pursuers, evader = arena.spawn_positions(arena.default_pursuers, np.random.default_rng(0))
    width, height = arena.size_m
    for p in [*pursuers, evader]:
        r = ROBOT_RADIUS_M - 1e-9
        assert r <= p[0] <= width - r and r <= p[1] <= height - r
        assert all(_point_box_distance(p, ob) >= r for ob in arena.obstacles if isinstance(ob, Box))


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(json_values)
def test_random_json_gives_arena_or_arena_error(value):
    _assert_arena_or_arena_error(json.dumps(value))


def test_fuzz_base_is_valid():
    assert len(parse_arena(json.dumps(FUZZ_BASE)).obstacles) == 7


@FUZZ
@given(mutated_training())
def test_mutated_training_arena_gives_arena_or_arena_error(data):
    _assert_arena_or_arena_error(json.dumps(data))


@FUZZ
@given(st.binary(max_size=40) | st.text(max_size=40).map(lambda t: '{"name": ' + t))
def test_random_bytes_give_arena_error(raw):
    with pytest.raises(ArenaError):
        parse_arena(raw, "fuzz.json")


# --- schema and check_files ---------------------------------------------------------------------

def test_committed_schema_matches_the_model(tmp_path):
    committed = (ARENAS / "arena.schema.json").read_text()
    assert json.loads(committed) == arena_schema()
    assert main(["--write-schema", str(tmp_path / "schema.json")]) == 0
    assert (tmp_path / "schema.json").read_text() == committed
    assert "$schema" in arena_schema()["properties"]


def test_check_files_reports_each_file(tmp_path):
    bad = tmp_path / "lab.json"
    bad.write_text(json.dumps(_training_with(_delete("spawn", "evader"))))
    good = [str(ARENAS / "training.json"), str(ARENAS / "validation.json")]
    out = io.StringIO()
    assert check_files(good, out) == 0
    assert out.getvalue().splitlines() == [
        f"{good[0]}: ok — training, 3.6 x 5.0 m, 5 obstacles, 3 pursuers (fits up to 9)",
        f"{good[1]}: ok — validation, 3.6 x 5.0 m, 1 obstacle, 3 pursuers (fits up to 9)",
    ]
    out = io.StringIO()
    assert check_files([good[0], str(bad), str(tmp_path / "gone.json")], out) == 1
    assert out.getvalue().splitlines()[1:] == [
        f"{bad}: error: spawn.evader: missing required key",
        f"{tmp_path / 'gone.json'}: error: no such file",
    ]
    assert check_files([], io.StringIO()) == 0


def test_module_command_line_checks_files(tmp_path):
    bad = tmp_path / "lab.json"
    bad.write_text("[]")
    run = subprocess.run([sys.executable, "-m", "dacoop.sim.arena", "arenas/training.json", str(bad)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 1
    assert run.stdout.splitlines() == [
        "arenas/training.json: ok — training, 3.6 x 5.0 m, 5 obstacles, 3 pursuers (fits up to 9)",
        f"{bad}: error: input should be an object",
    ]


def test_a_copied_arena_is_told_its_schema_path_is_gone_and_how_to_write_one(tmp_path):
    copy = tmp_path / "mine" / "training.json"
    copy.parent.mkdir()
    copy.write_text((ARENAS / "training.json").read_text())
    out = io.StringIO()
    assert check_files([str(copy)], out) == 0  # a warning, not an error: the arena loads
    ok, warning = out.getvalue().splitlines()
    assert ok.startswith(f"{copy}: ok")
    assert warning.startswith(f"{copy}: warning: $schema './arena.schema.json' is not a file beside it")
    assert f"dacoop arena schema --out {copy.parent / 'arena.schema.json'}" in warning
    run = subprocess.run([sys.executable, "-m", "dacoop.cli", "arena", "schema", "--out", str(copy.parent / "arena.schema.json")],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert json.loads((copy.parent / "arena.schema.json").read_text()) == arena_schema()
    out = io.StringIO()
    assert check_files([str(copy)], out) == 0
    assert len(out.getvalue().splitlines()) == 1
