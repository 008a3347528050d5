"""The command line refuses a bad value before it starts work, naming the option and the reason."""

import signal
import subprocess
import sys
from unittest import mock

import pytest

from dacoop.cli import main
from dacoop.viewer.live import check_address


@pytest.mark.parametrize("argv, message", [
    (["eval", "--episodes", "0"], "argument --episodes: must be at least 1, got 0"),
    (["eval", "--workers", "two"], "argument --workers: must be an integer, got 'two'"),
    (["eval", "--seed", "-1"], "argument --seed: must be at least 0, got -1"),
    (["train", "--seed", "-3", "--out", "run"], "argument --seed: must be at least 0, got -3"),
    (["eval", "--controller", "apf", "--eta", "nan"], "argument --eta: must be a finite number >= 0, got nan"),
    (["eval", "--controller", "apf", "--lambda", "-0.5"], "argument --lambda: must be a finite number >= 0, got -0.5"),
    (["view", "--port", "70000"], "argument --port: must be 0 to 65535, got 70000"),
    (["eval", "--view", "--view-port", "-1"], "argument --view-port: must be 0 to 65535, got -1"),
    (["robots", "--simulate", "--view", "localhost:x"],
     "argument --view: need [HOST:]PORT, got 'localhost:x': the port must be an integer, got 'x'"),
    (["robots", "--simulate", "--duration", "-1"], "argument --duration: must be a finite number above 0, got -1"),
    (["tags", "1", "--size-mm", "0", "--out", "tags.png"], "argument --size-mm: must be a finite number above 0, got 0"),
    (["calibrate", "board.png", "--lab", "lab.json", "--squares", "9", "1"], "argument --squares: must be at least 2, got 1"),
])
def test_a_bad_value_stops_the_command_with_the_option_named(argv, message, capsys):
    with pytest.raises(SystemExit) as exit:
        main(argv)
    assert exit.value.code == 2
    assert message in capsys.readouterr().err


def test_sigterm_is_ctrl_c_while_a_command_runs_and_only_then(capsys):
    seen = []
    with mock.patch("dacoop.cli._arena_check", side_effect=lambda args: seen.append(signal.getsignal(signal.SIGTERM))
                    or 0):
        before = signal.getsignal(signal.SIGTERM)
        assert main(["arena", "check", "training"]) == 0
    assert seen == [signal.default_int_handler]
    assert signal.getsignal(signal.SIGTERM) is before


def test_recording_into_a_file_is_refused(tmp_path, capsys):
    file = tmp_path / "notes.txt"
    file.write_text("keep me")
    with pytest.raises(SystemExit):
        main(["view", "--record", str(file)])
    assert f"argument --record: {file} exists and is not a folder" in capsys.readouterr().err
    assert file.read_text() == "keep me"


def test_an_output_that_cannot_be_written_is_refused_before_the_work(tmp_path, capsys):
    file = tmp_path / "notes.txt"
    file.write_text("keep me")
    for argv, option in ((["eval", "--json", f"{file}/eval.json"], "--json"),
                         (["average", "default", "--out", f"{file}/sub/mean.pt"], "--out"),
                         (["robots", "--simulate", "--json", str(tmp_path)], "--json")):
        with pytest.raises(SystemExit) as exit:
            main(argv)
        assert exit.value.code == 2
        err = capsys.readouterr().err
        assert f"argument {option}: " in err
        assert f"{file} is a file, not a folder" in err or f"{tmp_path} is a folder, not a file" in err
    assert file.read_text() == "keep me"


def test_outputs_go_into_folders_made_for_them(tmp_path):
    out = tmp_path / "new" / "folder" / "tags.png"
    assert main(["tags", "3", "--size-mm", "40", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_address_nothing_can_listen_on_is_refused():
    # 192.0.2.1 is reserved for documentation (RFC 5737): no interface of a test machine has it.
    with pytest.raises(ValueError, match="cannot serve on host '192.0.2.1': Cannot assign requested address"):
        check_address("192.0.2.1", 8080)
    with pytest.raises(ValueError, match="port must be an integer from 0 to 65535, got 70000"):
        check_address("127.0.0.1", 70000)
    check_address("127.0.0.1", 0)


def test_the_viewer_exits_on_an_address_it_cannot_serve_on_instead_of_waiting():
    # viser binds on a thread of its own and, where it cannot, left `dacoop view` waiting forever.
    done = subprocess.run([sys.executable, "-m", "dacoop.cli", "view", "--host", "192.0.2.1", "--controller", "apf"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "dacoop view: error: cannot serve on host '192.0.2.1'" in done.stderr


def test_a_misspelt_option_gets_the_subcommands_usage_and_a_suggestion(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "--episods", "3"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: dacoop eval ")
    assert "dacoop eval: error: unrecognized arguments: --episods 3; --episods (did you mean --episodes?)" in err


def test_eval_takes_the_d3qn_baseline_as_a_controller(capsys):
    assert main(["eval", "--controller", "d3qn", "--episodes", "1", "--quiet"]) == 0
    assert capsys.readouterr().out.startswith("policy (fast, 2500 episodes, heading actions) on training")


def test_the_shared_options_are_declared_once_with_one_type_and_default(capsys):
    from dacoop.arguments import SHARED
    from dacoop.cli import build_parser

    subparsers = next(a for a in build_parser()._actions if a.dest == "command").choices
    for command in ("eval", "view", "train", "robots"):
        for action in subparsers[command]._actions:
            option = next((o for o in action.option_strings if o in SHARED), None)
            if option is None or (command, option) == ("train", "--episodes"):  # that one overrides the recipe's
                continue
            assert action.help.startswith(SHARED[option]["help"].split(" (default")[0]), (command, option)
            if option in ("--arena", "--json"):
                assert action.default == SHARED[option]["default"], (command, option)
    for argv in (["eval", "--pursuers", "0"], ["view", "--pursuers", "0"], ["train", "--pursuers", "0"]):
        with pytest.raises(SystemExit):
            main(argv)
        assert "argument --pursuers: must be at least 1, got 0" in capsys.readouterr().err
