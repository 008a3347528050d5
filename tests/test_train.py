"""Training loop: n-step windows, reward scaling, exact kill-and-resume, a short run that learns."""

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dacoop.learning.runs import RECIPES, TrainConfig, load_config, saved_state
from dacoop.learning.train import NStep, RunningStd, train
from dacoop.sim.arena import ArenaError

TINY = dataclasses.replace(RECIPES["fast"], episodes=8, n_envs=2, replay_capacity=20_000, learning_starts=300,
                           updates_per_step=0.5, epsilon_decay_episodes=8)


def test_running_std_matches_numpy():
    values = np.random.default_rng(0).normal(3.0, 2.0, 1000)
    rs = RunningStd()
    for chunk in np.array_split(values, 37):
        rs.update(chunk)
    assert rs.std == pytest.approx(values.std(), rel=1e-12)
    assert RunningStd().std == 1.0


def test_nstep_windows():
    ns = NStep(3, 0.5)
    assert ns.add("k", "s0", 0, 1.0, "s1", False) == []
    assert ns.add("k", "s1", 1, 2.0, "s2", False) == []
    # Third step: (s0, 0, 1 + 0.5 * 2 + 0.25 * 4 = 3, s3, not done).
    assert ns.add("k", "s2", 2, 4.0, "s3", False) == [("s0", 0, 3.0, "s3", 0.0)]
    # A capture flushes the rest, each with done = 1: from s1: 2 + 0.5 * 4 + 0.25 * 20 = 9.
    out = ns.add("k", "s3", 3, 20.0, "s4", True)
    assert out == [("s1", 1, 9.0, "s4", 1.0), ("s2", 2, 14.0, "s4", 1.0), ("s3", 3, 20.0, "s4", 1.0)]


def _config(out: Path) -> TrainConfig:
    return TrainConfig(out=str(out), recipe=TINY, checkpoint_every=4, state_every=2, eval_episodes=2)


def _weights(path: Path) -> dict:
    return torch.load(path, weights_only=True)["network"]


@pytest.mark.slow
def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path):
    straight = train(_config(tmp_path / "a"), progress=False)  # compiled, as users train
    killed = tmp_path / "b"
    code = (f"from dacoop.learning.runs import TrainConfig; from dacoop.learning.train import train; import json; "
            f"train(TrainConfig.from_dict(json.loads({json.dumps(json.dumps(_config(killed).to_dict()))})), progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code])
    loop = killed / "state" / "loop.json"
    deadline = time.time() + 120
    while time.time() < deadline and not (loop.exists() and json.loads(loop.read_text())["episodes"] >= 4):
        time.sleep(0.05)
    time.sleep(0.5)  # somewhere inside the next block
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "last.pt").exists(), "the run finished before it could be killed"
    train(_config(killed), resume=True, progress=False)
    a, b = (json.loads((p / "state" / "loop.json").read_text()) for p in (straight, killed))
    assert a["episodes"] == b["episodes"] == 8 and a["env_steps"] == b["env_steps"]
    wa, wb = _weights(straight / "last.pt"), _weights(killed / "last.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    ra, rb = (np.load(*saved_state(p)[2].values()) for p in (straight, killed))
    assert len(ra["obs"]) == len(rb["obs"]) and np.array_equal(ra["priorities"], rb["priorities"])
    lines = (killed / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["episode"] for x in lines if "outcome" in x] == list(range(1, 9))


def test_each_state_save_replaces_the_last_one_whole(tmp_path):
    run = tmp_path / "run"
    train(dataclasses.replace(_config(run), recipe=dataclasses.replace(TINY, episodes=4)), progress=False,
          compile=False)
    loop, learner, replays = saved_state(run)
    assert loop["episodes"] == 4 and learner.name == "learner-ep000004.pt"
    assert [p.name for p in replays.values()] == ["replay-ep000004.npz"]
    # A save killed half-way leaves files of its own that loop.json does not name: the run
    # resumes from the state it names, and the next save clears them.
    (run / "state" / "replay-ep000006.npz").write_bytes(b"half a replay")
    train(dataclasses.replace(_config(run), recipe=dataclasses.replace(TINY, episodes=6)), resume=True,
          progress=False, compile=False)
    assert sorted(p.name for p in (run / "state").iterdir()) == ["learner-ep000006.pt", "loop.json",
                                                                 "replay-ep000006.npz"]
    # A state saved before states named their files (learner.pt, replay.npz) still resumes.
    folder = run / "state"
    loop = json.loads((folder / "loop.json").read_text())
    del loop["files"]
    (folder / "loop.json").write_text(json.dumps(loop))
    (folder / "learner-ep000006.pt").rename(folder / "learner.pt")
    (folder / "replay-ep000006.npz").rename(folder / "replay.npz")
    train(dataclasses.replace(_config(run), recipe=dataclasses.replace(TINY, episodes=8)), resume=True,
          progress=False, compile=False)
    assert saved_state(run)[0]["episodes"] == 8 and not (folder / "learner.pt").exists()


def test_no_threads_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="threads must be at least 1, got 0"):
        train(_config(tmp_path / "run"), progress=False, compile=False, threads=0)
    assert not (tmp_path / "run").exists()


def test_a_folder_that_is_not_a_run_is_refused_with_its_reason(tmp_path):
    with pytest.raises(ValueError, match="not a run folder .it has no config.json."):
        load_config(tmp_path)
    (tmp_path / "config.json").write_text('{"seed": 0,')
    with pytest.raises(ValueError, match="config.json: not a run configuration .JSONDecodeError"):
        load_config(tmp_path)
    (tmp_path / "config.json").write_text('{"seed": 0}')
    with pytest.raises(ValueError, match="config.json: not a run configuration .KeyError: 'recipe'"):
        load_config(tmp_path)
    file = tmp_path / "notes.txt"
    file.write_text("not a folder")
    with pytest.raises(ValueError, match="notes.txt: exists and is not a folder"):
        train(_config(file), progress=False, compile=False)
    assert file.read_text() == "not a folder"


def test_resume_refuses_a_different_configuration(tmp_path):
    config = _config(tmp_path / "run")
    train(dataclasses.replace(config, recipe=dataclasses.replace(TINY, episodes=2)), progress=False, compile=False)
    with pytest.raises(ValueError, match="already holds a run"):
        train(config, progress=False, compile=False)
    with pytest.raises(ValueError, match="own configuration"):
        train(dataclasses.replace(config, seed=1), resume=True, progress=False, compile=False)


@pytest.mark.slow
def test_a_short_run_on_a_small_arena_beats_random_actions(tmp_path):
    from dacoop.control.evaluate import episode_seed
    from dacoop.control.policy import PolicyController, load_policy
    from tests.conftest import make_arena

    arena = make_arena(size=(2.4, 2.4), pursuer_region=((0.2, 2.2), (0.2, 0.5)),
                       evader_region=((0.2, 2.2), (1.9, 2.2)), default_pursuers=2, name="small")
    arena_file = tmp_path / "small.json"
    arena_file.write_text(arena.model_dump_json(by_alias=True))
    recipe = dataclasses.replace(RECIPES["fast"], episodes=160, n_envs=4, replay_capacity=50_000,
                                 learning_starts=2000, epsilon_decay_episodes=100)
    config = TrainConfig(out=str(tmp_path / "run"), arena=str(arena_file), n_pursuers=2, recipe=recipe,
                         checkpoint_every=1000, state_every=40, eval_episodes=0)
    run = train(config, progress=False, compile=False)

    from dacoop import PursuitEnv

    env = PursuitEnv(arena, 2, mode="eval")
    learned = PolicyController(load_policy(run / "last.pt"))
    rng = np.random.default_rng(0)

    class Random:
        def step(self, env, obs, overrides=None):
            return env.step(rng.integers(0, 24, 2), overrides)

    def successes(controller):
        wins = 0
        for k in range(40):
            obs, _ = env.reset(seed=episode_seed(99, k))
            while True:
                obs, _, terminated, truncated, info = controller.step(env, obs)
                if terminated or truncated:
                    wins += info["outcome"] == "success"
                    break
        return wins

    assert successes(learned) > successes(Random()) + 4


def test_a_resumed_run_may_train_longer_with_more_updates_but_change_nothing_else(tmp_path):
    config = _config(tmp_path / "run")
    train(dataclasses.replace(config, recipe=dataclasses.replace(TINY, episodes=2)), progress=False, compile=False)
    longer = dataclasses.replace(config, recipe=dataclasses.replace(TINY, episodes=4, updates_per_step=2.0))
    train(longer, resume=True, progress=False, compile=False)
    assert json.loads((tmp_path / "run" / "state" / "loop.json").read_text())["episodes"] == 4
    assert TrainConfig.from_dict(json.loads((tmp_path / "run" / "config.json").read_text())) == longer
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert {"changed": {"episodes": [2, 4], "updates_per_step": [0.5, 2.0]}, "episode": 2} in lines
    # The checkpoint at episode 4 drew the run's progress figure.
    assert (tmp_path / "run" / "progress.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="only episodes, updates_per_step of its recipe, not lr"):
        train(dataclasses.replace(longer, recipe=dataclasses.replace(longer.recipe, lr=1e-3)), resume=True,
              progress=False, compile=False)


def test_each_episode_line_is_in_the_metrics_file_as_the_episode_ends(tmp_path):
    from dacoop.learning.train import _Metrics

    # What `train --view`'s curve and a `tail -f` read, with no flush between episodes.
    metrics = _Metrics(tmp_path, 0)
    try:
        for k in (1, 2):
            metrics.write({"episode": k, "outcome": "timeout", "steps": 1000, "epsilon": 1.0, "loss": None})
            assert [json.loads(x)["episode"] for x in (tmp_path / "metrics.jsonl").read_text().splitlines()] == \
                list(range(1, k + 1))
    finally:
        metrics.close()


def test_tensorboard_scalars_follow_the_metrics_when_installed(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = train(dataclasses.replace(_config(tmp_path / "run"), recipe=dataclasses.replace(TINY, episodes=4)),
                progress=False, compile=False)
    board = EventAccumulator(str(run / "tensorboard"))
    board.Reload()
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    episodes = [x for x in lines if "outcome" in x]
    success = board.Scalars("train/success")
    assert [e.step for e in success] == [x["episode"] for x in episodes]
    assert [e.value for e in success] == [float(x["outcome"] == "success") for x in episodes]
    checkpoint = next(x for x in lines if "checkpoint" in x)
    [evaluated] = board.Scalars("eval/success")
    assert (evaluated.step, evaluated.value) == (checkpoint["episode"], pytest.approx(checkpoint["eval"]["success"]))


def test_mixed_teams_keep_one_replay_per_team_size_and_resume_exactly(tmp_path):
    config = dataclasses.replace(_config(tmp_path / "a"), recipe=dataclasses.replace(TINY, episodes=4), teams=(3, 5))
    straight = train(config, progress=False, compile=False)
    # Environment 0 has 3 pursuers (observations 5 + 2 * 2 wide), environment 1 has 5 (5 + 2 * 4).
    replays = {width: np.load(path) for width, path in saved_state(straight)[2].items()}
    assert sorted(replays) == [9, 13]
    assert replays[9]["obs"].shape[1] == 9 and replays[13]["obs"].shape[1] == 13
    assert all(len(r["obs"]) > 1000 for r in replays.values())
    assert TrainConfig.from_dict(json.loads((straight / "config.json").read_text())) == config

    resumed = dataclasses.replace(config, out=str(tmp_path / "b"))
    train(resumed, progress=False, compile=False, stop_after_episodes=2)
    train(resumed, resume=True, progress=False, compile=False)
    wa, wb = _weights(straight / "last.pt"), _weights(tmp_path / "b" / "last.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    for width, a in replays.items():
        b = np.load(saved_state(tmp_path / "b")[2][width])
        assert np.array_equal(a["obs"], b["obs"]) and np.array_equal(a["priorities"], b["priorities"])


def test_environments_take_the_training_arenas_in_turn(tmp_path):
    from unittest import mock

    import dacoop.learning.train

    config = dataclasses.replace(_config(tmp_path / "run"), recipe=dataclasses.replace(TINY, episodes=2, n_envs=3),
                                 train_arenas=("training", "gap-left"))
    assert config.env_arenas() == ("training", "gap-left", "training")
    assert dataclasses.replace(config, train_arenas=()).env_arenas() == ("training",) * 3
    with mock.patch.object(dacoop.learning.train, "PursuitEnv", wraps=dacoop.learning.train.PursuitEnv) as built:
        run = train(config, progress=False, compile=False)
    assert [call.args[0] for call in built.call_args_list] == ["training", "gap-left", "training"]
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())) == config
    # Checkpoints are evaluated in config.arena only, and say so.
    from dacoop.control.policy import read_metadata

    assert read_metadata(run / "last.pt").arena == "training"


@pytest.mark.parametrize("change, error, message", [
    ({"recipe": RECIPES["paper"], "teams": (3, 4)}, ValueError,
     "teams: 2 team sizes, but the paper recipe steps only 1 environment$"),
    ({"recipe": RECIPES["paper"], "train_arenas": ("training", "gap-left")}, ValueError,
     "train_arenas: 2 arenas, but the paper recipe steps only 1 environment$"),
    ({"train_arenas": ("training", "no-such")}, ArenaError, "no-such: no shipped arena of that name"),
    ({"init": "no/such.pt"}, FileNotFoundError, "no/such.pt: no such checkpoint"),
    ({"init": "d3qn"}, ValueError, "heading"),
    ({"recipe": dataclasses.replace(TINY, epsilon_start=1.5)}, ValueError,
     "epsilon_start must be between 0 and 1, got 1.5"),
    ({"recipe": dataclasses.replace(TINY, episodes=0)}, ValueError, "episodes must be at least 1, got 0"),
    ({"recipe": dataclasses.replace(TINY, lr_end=0.0)}, ValueError, "lr_end must be above 0, got 0.0"),
    ({"recipe": dataclasses.replace(TINY, value_warmup_updates=-1)}, ValueError,
     "value_warmup_updates must be at least 0, got -1"),
    ({"recipe": dataclasses.replace(TINY, gamma=1.0)}, ValueError,
     r"gamma must be between 0 and 1 \(both excluded\), got 1.0"),
    ({"checkpoint_every": 0}, ValueError, "checkpoint_every must be at least 1, got 0"),
])
def test_bad_settings_are_refused_before_anything_is_written(tmp_path, change, error, message):
    config = dataclasses.replace(_config(tmp_path / "run"), **change)
    with pytest.raises(error, match=message):
        train(config, progress=False, compile=False)
    assert not (tmp_path / "run").exists()


def test_init_starts_both_networks_from_the_policy(tmp_path):
    from dacoop.control.policy import load_policy, read_metadata

    # No update is made (learning never starts), so the run ends with the weights it began with.
    recipe = dataclasses.replace(TINY, episodes=2, learning_starts=10**9)
    run = train(dataclasses.replace(_config(tmp_path / "run"), recipe=recipe, init="default"),
                progress=False, compile=False)
    shipped = load_policy("default").network.state_dict()
    learner = torch.load(saved_state(run)[1], weights_only=True)
    for weights in (_weights(run / "last.pt"), learner["online"], learner["target"]):
        assert all(torch.equal(weights[k], shipped[k]) for k in shipped)
    # Its checkpoints count the shipped policy's episodes as well as its own.
    assert read_metadata(run / "last.pt").episodes == load_policy("default").metadata.episodes + 2


def test_a_value_warmup_fine_tunes_the_value_stream_only(tmp_path):
    from dacoop.control.policy import load_policy

    recipe = dataclasses.replace(TINY, episodes=2, value_warmup_updates=10**9)
    run = train(dataclasses.replace(_config(tmp_path / "run"), recipe=recipe, init="default"),
                progress=False, compile=False)
    shipped, tuned = load_policy("default").network.state_dict(), _weights(run / "last.pt")
    assert torch.load(saved_state(run)[1], weights_only=True)["updates"] > 0
    for name, weights in shipped.items():
        assert torch.equal(tuned[name], weights) != name.startswith("value."), name


def test_the_learning_rate_falls_linearly_over_the_episodes(tmp_path):
    from unittest import mock

    from dacoop.learning.learner import D3QNLearner

    recipe = dataclasses.replace(TINY, lr=1e-3, lr_end=2e-4)
    with mock.patch.object(D3QNLearner, "set_learning_rate", autospec=True,
                           side_effect=D3QNLearner.set_learning_rate) as set_lr:
        train(dataclasses.replace(_config(tmp_path / "run"), recipe=recipe), progress=False, compile=False)
    rates = [call.args[1] for call in set_lr.call_args_list]
    # Set before each burst of updates, at episodes k of 8: 1e-3 - 1e-4 k.
    assert rates and rates == sorted(rates, reverse=True)
    assert all(any(rate == pytest.approx(1e-3 - 1e-4 * k) for k in range(9)) for rate in rates)
    assert rates[-1] < 1e-3


def test_train_command_reads_team_sizes_and_arenas_and_names_bad_ones(capsys):
    from dacoop.cli import _recipe_changes, build_parser

    args = build_parser().parse_args(["train", "--teams", "3,4,5,6", "--init", "default", "--epsilon-start", "0.1",
                                      "--lr", "1e-4", "--lr-end", "1e-5", "--checkpoint-every", "250",
                                      "--train-arenas", "training,gap-left", "--gamma", "0.995", "--value-warmup", "5000",
                                      "--out", "runs/x"])
    assert (args.teams, args.init, args.epsilon_start) == ((3, 4, 5, 6), "default", 0.1)
    assert args.train_arenas == ("training", "gap-left")
    assert (args.lr, args.lr_end, args.checkpoint_every, args.gamma) == (1e-4, 1e-5, 250, 0.995)
    assert _recipe_changes(args)["value_warmup_updates"] == 5000
    for bad, reason in (("3,x", "integers separated by commas, got '3,x'"), ("3,0", "at least 1, got '3,0'")):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["train", "--teams", bad])
        assert f"argument --teams: team sizes must be {reason}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--train-arenas", "training,"])
    assert "argument --train-arenas: arenas must be names or files separated by commas, got 'training,'" in (
        capsys.readouterr().err)


def test_a_shielded_run_acts_through_the_shield_and_says_so(tmp_path):
    from unittest import mock

    import dacoop.control.shield
    from dacoop.control.shield import shield_actions

    recipe = dataclasses.replace(TINY, episodes=2, learning_starts=10**9)
    config = dataclasses.replace(_config(tmp_path / "run"), recipe=recipe, init="default", shield=True,
                                 checkpoint_every=2)
    with mock.patch.object(dacoop.control.shield, "shield_actions", wraps=shield_actions) as shield:
        run = train(config, progress=False, compile=False)
    # Every step of both environments goes through it; the exploring actions are its nominal ones.
    steps = sum(json.loads(line)["steps"] for line in (run / "metrics.jsonl").read_text().splitlines()
                if '"outcome"' in line)
    assert shield.call_count >= steps and all(call.args[4] is not None for call in shield.call_args_list[:steps])
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())).shield is True


def test_ctrl_c_says_how_to_go_on(tmp_path, capsys):
    from unittest import mock

    from dacoop.cli import main

    run = tmp_path / "run"
    with mock.patch("dacoop.learning.train.train", side_effect=KeyboardInterrupt):
        assert main(["train", "--out", str(run)]) == 130
        assert "dacoop train: interrupted; before the run began" in capsys.readouterr().err
        run.mkdir()
        (run / "config.json").write_text(json.dumps(_config(run).to_dict()))
        assert main(["train", "--resume", str(run)]) == 130
        assert (f"interrupted; no state was saved yet (one is every 2 episodes): `dacoop train --resume {run}` "
                f"starts it again") in capsys.readouterr().err
        (run / "state").mkdir()
        (run / "state" / "loop.json").write_text(json.dumps({"episodes": 200}))
        assert main(["train", "--resume", str(run)]) == 130
        assert (f"interrupted; `dacoop train --resume {run}` continues from its last saved state, at episode 200"
                ) in capsys.readouterr().err
