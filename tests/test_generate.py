"""Procedural arenas and suites: valid, reproducible, never a shipped arena; a suite plays as a table."""

import json
from pathlib import Path

import pytest

from dacoop.cli import main
from dacoop.control.controllers import ControllerSpec
from dacoop.control.suites import SuiteError, load_suite, play_suite, suite_table
from dacoop.sim.arena import load_arena, shipped_arenas
from dacoop.sim.generate import FAMILIES, SEEDS, generate_arena


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_gives_valid_reproducible_rooms(family):
    for seed in range(5):
        arena = generate_arena(seed, family)
        assert arena == generate_arena(seed, family)  # the seed alone decides
        width, height = arena.size_m
        assert 3.0 <= width <= 5.0 and 4.0 <= height <= 6.0
        assert arena.obstacles and arena.max_pursuers() >= 6
        evader, pursuers = arena.spawn.evader, arena.spawn.pursuers
        assert evader.y_m[0] - pursuers.y_m[1] > 2.5  # far apart
    assert len({generate_arena(seed, family).obstacles for seed in range(5)}) == 5


def test_generated_arenas_are_never_shipped_ones_and_the_seed_sets_are_disjoint():
    shipped = {load_arena(name).obstacles for name in shipped_arenas()}
    assert not shipped & {generate_arena(seed).obstacles for seed in range(40)}
    ranges = list(SEEDS.values())
    assert all(set(a).isdisjoint(b) for i, a in enumerate(ranges) for b in ranges[i + 1:])


def test_the_generate_command_writes_a_file_that_loads(tmp_path, capsys):
    out = tmp_path / "room.json"
    assert main(["arena", "generate", "--seed", "3", "--family", "dead-ends", "--out", str(out)]) == 0
    assert load_arena(out) == generate_arena(3, "dead-ends")
    assert main(["arena", "check", str(out)]) == 0
    assert "generated-dead-ends-3" in capsys.readouterr().out


def test_a_suite_with_a_bad_case_is_refused_with_the_file_and_case_named(tmp_path):
    path = tmp_path / "suite.json"
    path.write_text(json.dumps({"name": "s", "cases": [{"arena": "training"}, {"arena": "no-such-arena"}]}))
    with pytest.raises(SuiteError, match=rf"^{path}: cases\[1\]: no-such-arena: no shipped arena"):
        load_suite(path)
    path.write_text(json.dumps({"name": "s", "cases": [{"arena": "training", "generated": 3}]}))
    with pytest.raises(SuiteError, match=rf"{path}: cases\[0\]: .*give either arena or generated"):
        load_suite(path)
    path.write_text(json.dumps({"name": "s", "cases": [{"arena": "training", "pursuers": 12}]}))
    with pytest.raises(SuiteError, match=rf"{path}: cases\[0\]: arena 'training' fits 1 to 9 pursuers"):
        load_suite(path)


def test_a_suite_plays_each_case_and_prints_one_table(tmp_path):
    path = tmp_path / "suite.json"
    path.write_text(json.dumps({"name": "tiny", "episodes": 2, "seed": 5,
                                "cases": [{"arena": "training", "pursuers": 3}, {"generated": 7, "pursuers": 4}]}))
    suite, results = play_suite(path, ControllerSpec("apf", 0.15, 0.5))
    assert [(r.arena, r.n_pursuers, len(r.episodes), r.seed) for r in results] == [
        ("training", 3, 2, 5), (generate_arena(7).name, 4, 2, 5)]
    table = suite_table(suite, results)
    assert "| training, 3 pursuers" in table and f"| {generate_arena(7).name}, 4 pursuers" in table
    assert table.splitlines()[-1].startswith("mean success over the 2 cases:")


def test_the_shipped_suites_load():
    for name, cases in (("paper", 5), ("generated", 20)):
        suite, arenas = load_suite(Path(__file__).resolve().parent.parent / "suites" / f"{name}.json")
        assert suite.name == name and len(arenas) == cases
