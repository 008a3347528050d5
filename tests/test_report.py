"""dacoop report: runs, evaluations and ablations into docs/results.md with its figures."""

import json

import pytest

from dacoop.cli import build_parser, main
from dacoop.control.evaluate import EpisodeResult, EvalResult
from dacoop.learning.report import rolling_success
from dacoop.learning.runs import TrainConfig


def _evaluation(path, controller, arena, n, outcomes):
    result = EvalResult(controller, arena, n, 1000)
    result.episodes = [EpisodeResult(k, outcome, 300) for k, outcome in enumerate(outcomes)]
    result.write_json(path)


def test_report_writes_tables_and_figures_from_real_files(tmp_path):
    run, evals, out = tmp_path / "run", tmp_path / "eval", tmp_path / "docs"
    run.mkdir()
    evals.mkdir()
    (run / "config.json").write_text(json.dumps(TrainConfig(out=str(run), action_space="heading").to_dict()))
    lines = [{"episode": 1, "outcome": "success", "steps": 300},
             {"checkpoint": "ep000500.pt", "episode": 500, "wall_s": 100.0,
              "eval": {"success": 0.25, "collision": 0.5, "timeout": 0.25}}]
    # A run being written may end in half a line: it is left out.
    (run / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines) + '{"episode": 2, "outc')
    # 3 of 4 captures: 75.0 %; its Wilson interval (z 1.96) is 30.1-95.4 %.
    _evaluation(evals / "policy-training-3.json", "policy", "training", 3, ["success"] * 3 + ["collision"])
    _evaluation(evals / "modified-apf-training.json", "modified", "training", 3, ["success", "timeout"])
    ablation = tmp_path / "ablation.json"
    ablation.write_text(json.dumps({"fast": {"change": {}, "train_success_second_half": 0.5,
                                            "last_checkpoint_success": 0.4, "updates": 10, "wall_s": 5.0},
                                   "n_step_1": {"change": {"n_step": 1}, "train_success_second_half": 0.25,
                                                "last_checkpoint_success": None, "updates": 10, "wall_s": 6.0}}))
    (out).mkdir()
    (out / "results-notes.md").write_text("## Notes by hand\n")

    args = build_parser().parse_args(["report", "--run", f"DACOOP={run}", "--evals", str(evals), "--out", str(out),
                                      "--ablation", str(ablation)])
    assert args.run(args) == 0
    text = (out / "results.md").read_text()
    assert "| DACOOP | 75.0 % (30.1-95.4) | 94 % | not run | 58 % |" in text
    assert "| modified APF | 50.0 % (9.5-90.5) | 14.6 % |" in text
    assert "| 500 | 25 % | 50 % | 25 % | 100 |" in text
    assert "recipe `fast`, seed 0, arena training, 3 pursuers, heading actions" in text
    assert "| n_step_1 | n_step 1 | 25.0 % | - | 10 | 6 |" in text
    # The hand-written notes are linked, not pasted (they are edited in one place).
    assert text.rstrip().endswith("[results-notes.md](results-notes.md).") and "Notes by hand" not in text
    for figure in ("learning-curve.png", "pursuers.png", "arenas.png", "ablation.png"):
        assert (out / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # A run trained for several team sizes, in several arenas, from a shipped policy says so.
    config = json.loads((run / "config.json").read_text()) | {"teams": [3, 5], "init": "default",
                                                               "train_arenas": ["training", "gap-left"]}
    (run / "config.json").write_text(json.dumps(config))
    assert args.run(args) == 0
    assert ("recipe `fast`, seed 0, arenas training, gap-left (checkpoints evaluated in training), "
            "teams of 3, 5 pursuers (checkpoints evaluated with 3), heading actions, from `default`"
            ) in (out / "results.md").read_text()

    # A shielded evaluation gets its own rows, compared with the paper's policy without one.
    assert "+ shield" not in text
    _evaluation(evals / "shield_policy-training-3.json", "policy + shield", "training", 3, ["success"] * 4)
    (run / "config.json").write_text(json.dumps(config | {"teams": [], "init": None, "train_arenas": [],
                                                          "shield": True}))
    assert args.run(args) == 0
    text = (out / "results.md").read_text()
    assert "| DACOOP + shield | 100.0 % (51.0-100.0) | 94 % | not run | 58 % |" in text
    assert "| DACOOP + shield (ours) | 100.0 % (51.0-100.0) | not run | not run | not run |" in text
    assert "DACOOP + shield (paper)" not in text
    assert "endgame" not in text
    _evaluation(evals / "endgame_d3qn-validation-3.json", "d3qn + shield + endgame", "validation", 3, ["success"] * 4)
    assert args.run(args) == 0
    text = (out / "results.md").read_text()
    assert "| D3QN + shield + endgame | not run | 93 % | 100.0 % (51.0-100.0) | 40 % |" in text
    assert "3 pursuers, heading actions, acting through the safety shield" in text


def test_rolling_success_by_hand():
    # Window 3 over S S F F S: 1/1, 2/2, 2/3, 1/3, 1/3.
    assert rolling_success([True, True, False, False, True], 3) == pytest.approx([1, 1, 2 / 3, 1 / 3, 1 / 3])


def test_report_refuses_a_folder_that_is_not_a_run_before_writing(tmp_path, capsys):
    out = tmp_path / "docs"
    assert main(["report", "--run", f"DACOOP={tmp_path}", "--out", str(out)]) == 1
    assert f"{tmp_path}: not a run folder (it has no config.json)" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(SystemExit) as exit:
        main(["report", "--run", str(tmp_path)])
    assert exit.value.code == 2
    assert f"argument --run: need LABEL=RUN_FOLDER, got '{tmp_path}'" in capsys.readouterr().err


def test_arena_map_draws_the_points_over_the_arena(tmp_path):
    import matplotlib.image

    from dacoop.learning.report import arena_map
    from dacoop.sim.arena import load_arena

    arena = load_arena("validation")
    bare, marked = tmp_path / "bare.png", tmp_path / "marked.png"
    arena_map(arena, {}, "no points", bare)
    # Twenty collisions in one spot, the corner left of o6: drawn over each other they are opaque.
    arena_map(arena, {"hit an obstacle": [(0.1, 0.9)] * 20}, "twenty points", marked)

    def red_pixels(path) -> int:
        rgb = matplotlib.image.imread(path)[..., :3]
        return int(((rgb[..., 0] - rgb[..., 1] > 0.5) & (rgb[..., 0] - rgb[..., 2] > 0.5)).sum())

    assert bare.read_bytes()[:8] == marked.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert red_pixels(bare) == 0  # walls grey, spawn regions pale: nothing red without points
    assert red_pixels(marked) > 10
    # The obstacle o6 is drawn: dim grey pixels, in both.
    grey = matplotlib.image.imread(bare)[..., :3]
    assert (abs(grey - 105 / 255).max(axis=2) < 0.02).sum() > 500


def test_a_bare_report_writes_to_report_leaves_docs_alone_and_says_what_it_skipped(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    docs, evals = tmp_path / "docs", tmp_path / "runs" / "eval"
    docs.mkdir()
    evals.mkdir(parents=True)
    (docs / "results.md").write_text("the project's own\n")
    # A `dacoop eval --json` file under a name of the user's: read as it is, by its controller.
    _evaluation(evals / "my-first-eval.json", "policy (smoke, 40 episodes, dacoop actions)", "training", 3,
                ["success", "collision"])
    (evals / "notes.json").write_text('{"todo": 1}')
    (evals / "broken.json").write_text('{"success": ')
    assert main(["report"]) == 0
    assert (docs / "results.md").read_text() == "the project's own\n"
    text = (tmp_path / "report" / "results.md").read_text()
    assert "| DACOOP | 50.0 % (9.5-90.5) | 94 % | not run | 58 % |" in text
    err = capsys.readouterr().err
    assert "skipped runs/eval/notes.json: not a `dacoop eval --json` summary" in err
    assert "skipped runs/eval/broken.json: Expecting value" in err and "my-first-eval" not in err



def test_two_evaluations_of_one_cell_keep_the_first_and_say_so(tmp_path, capsys):
    from dacoop.learning.report import load_evals

    name = "policy (smoke, 40 episodes, dacoop actions)"
    _evaluation(tmp_path / "a-shipped.json", name, "training", 3, ["success", "success"])
    _evaluation(tmp_path / "b-candidate.json", name, "training", 3, ["collision", "collision"])
    evals = load_evals(tmp_path)
    assert evals[("policy", "training", 3)]["success"]["rate"] == 1.0
    assert (f"skipped {tmp_path / 'b-candidate.json'}: {tmp_path / 'a-shipped.json'} fills the same cell "
            "(policy, training, 3 pursuers)") in capsys.readouterr().err
