"""The viewer without a browser: drawing geometry, teleop, panel text, arena watching, recordings,
the simulation thread driven through its command queue, LiveView and the command line.

Browser tests are in test_viewer_browser.py.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from dacoop.control.controllers import FixedApf, controller_spec
from dacoop.sim.env import PursuitEnv
from dacoop.viewer.app import Viewer
from dacoop.viewer.cli import add_replay_parser, add_view_arguments, add_view_parser
from dacoop.viewer.commands import COMMANDS
from dacoop.viewer.live import LiveView
from dacoop.viewer.panel import WatchedEpisodes, q_grid_html, status_markdown
from dacoop.viewer.recording import Recording, RecordingError, load_recording, recording_html, save_recording
from dacoop.viewer.scene import (
    CAMERA_FOV_RAD,
    Frame,
    clip_to_arena,
    force_arrows,
    heading_wxyz,
    prism,
    ring,
    top_down_camera,
)
from dacoop.viewer.settings import ViewerConfig
from dacoop.viewer.teleop import ARRIVAL_M, TURN_STEP_RAD, Teleop, click_point
from dacoop.viewer.watch import ArenaWatcher
from tests.conftest import served_url

REPO = Path(__file__).resolve().parent.parent


def wait_until(condition, timeout_s: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


# -- scene geometry ---------------------------------------------------------------------------


def test_top_down_camera_frames_the_arena_from_above():
    env = PursuitEnv("training")
    position, look_at = top_down_camera(env.arena)
    # 1.15 x the 5 m side, seen in a 20 degree field of view: 2.875 m / tan(10 deg) above the centre.
    np.testing.assert_allclose(position, (1.8, 2.5, 16.3049), atol=1e-4)
    assert look_at == (1.8, 2.5, 0.0)
    assert position[2] * math.tan(CAMERA_FOV_RAD / 2) >= 2.5


def test_force_arrows_scale_cap_clip_and_hide():
    positions = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [0.5, 0.5], [3.4, 2.0]])
    forces = np.array([[1.0, 0.0], [0.0, -10.0], [0.0, 0.0], [3.0, 4.0], [10.0, 0.0]])
    points = force_arrows(positions, forces, 0.1, np.array([True, True, True, False, True]), (3.6, 5.0))
    np.testing.assert_allclose(points[0], [[1, 1, 0.1], [1.4, 1, 0.1]])  # 0.4 m per unit
    np.testing.assert_allclose(points[1], [[2, 2, 0.1], [2, 1, 0.1]])  # 4 m capped at 1 m
    assert (points[2:4, :, 2] == -1.0).all()  # zero force, captured: under the floor
    np.testing.assert_allclose(points[4], [[3.4, 2, 0.1], [3.6, 2, 0.1]])  # capped at 1 m, stopped by the wall


def test_arrows_are_clipped_where_they_leave_the_arena():
    starts = np.array([[3.4, 2.0], [0.1, 0.2], [1.0, 1.0], [1.0, 4.9], [2.0, 2.0]])
    ends = np.array([[4.4, 2.5], [-0.4, -0.8], [1.5, 1.5], [1.0, 5.9], [2.0, 2.0]])
    clipped = clip_to_arena(starts, ends, (3.6, 5.0))
    # Right wall after 0.2 m of the 1 m along x, so a fifth of the 0.5 m rise: (3.6, 2.1).
    np.testing.assert_allclose(clipped[0], [3.6, 2.1])
    # Both walls a fifth of the way (0.1 of 0.5 along x, 0.2 of 1.0 along y): the corner.
    np.testing.assert_allclose(clipped[1], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(clipped[2], [1.5, 1.5])  # inside: unchanged
    np.testing.assert_allclose(clipped[3], [1.0, 5.0])  # the top wall, 0.1 m up
    np.testing.assert_allclose(clipped[4], [2.0, 2.0])  # no length: unchanged


def test_heading_quaternions_turn_x_to_the_heading():
    wxyz = heading_wxyz(np.array([[0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]]))
    h = math.sqrt(0.5)
    np.testing.assert_allclose(wxyz, [[h, 0, 0, h], [0, 0, 0, 1], [1, 0, 0, 0]], atol=1e-12)


def test_prism_faces_point_outwards():
    vertices, faces = prism([(0, 0), (1, 0), (1, 2), (0, 2)], 0.1)
    assert vertices.shape == (8, 3) and faces.shape == (12, 3)
    centre = vertices.mean(axis=0)
    for face in faces:
        a, b, c = vertices[face]
        normal = np.cross(b - a, c - a)
        assert np.dot(normal, (a + b + c) / 3 - centre) > 0


def test_ring_has_the_radius():
    segments = ring(2.0, 96)
    assert segments.shape == (96, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(segments[:, :, :2], axis=2), 2.0)


def test_scene_view_draws_a_snapshot_into_its_nodes():
    from dacoop.viewer.live import make_server, stop_server
    from dacoop.viewer.scene import CAPTURED, SceneView

    server = make_server(port=0)
    try:
        s = _snapshot(3)
        s = dataclasses.replace(s, captured=np.array([False, True, False]), virtual_obstacles=s.pursuer_positions[[1]],
                                wall_following=np.array([True, False, True]),
                                wall_follow_by_teammates=np.array([True, False, False]),
                                F_a=np.array([[0.0, 1.0]] * 3))
        view = SceneView(server, s.arena, 3)
        view.draw(Frame(s, teleop_agent="evader", teleop_target=np.array([1.0, 2.0])))
        node = server.scene.get_handle_by_name
        for i in range(3):
            np.testing.assert_allclose(node(f"/robots/{i}").position, [*s.pursuer_positions[i], 0.0])
        np.testing.assert_allclose(node("/robots/evader").position, [*s.evader_position, 0.0])
        np.testing.assert_allclose(node("/robots/0/heading").wxyz, heading_wxyz(s.pursuer_headings[:1])[0])
        assert node("/robots/0/wall_follow_teammates").visible and not node("/robots/0/wall_follow_heading").visible
        assert node("/robots/2/wall_follow_heading").visible and not node("/robots/1/wall_follow_heading").visible
        assert tuple(node("/robots/1/heading/body").color) == CAPTURED
        assert node("/robots/evader/teleop").visible and not node("/robots/0/teleop").visible
        np.testing.assert_allclose(node("/teleop/target").position, (1.0, 2.0, 0.0))
        arrows = node("/forces/F_a").points
        np.testing.assert_allclose(arrows[0, 1, :2], s.pursuer_positions[0] + [0.0, 0.4], atol=1e-6)
        assert arrows[1, 0, 2] < 0  # the captured pursuer's arrow is hidden
        crosses = node("/virtual_obstacles").points.reshape(3, 2, 2, 3)
        np.testing.assert_allclose(crosses[0].mean(axis=(0, 1))[:2], s.pursuer_positions[1], atol=1e-6)
        assert (crosses[1:, :, :, 2] < 0).all()
        assert "wall-follow: by teammates" in node("/robots/0/label").text
        view.set_visible("F_r", False)
        assert not node("/forces/F_r").visible and node("/forces/F").visible
        view.remove()
        assert node("/robots/0") is None
    finally:
        stop_server(server)


# -- teleop -----------------------------------------------------------------------------------


def test_click_ray_meets_the_floor():
    np.testing.assert_allclose(click_point((1.0, 2.0, 10.0), (0.1, -0.2, -1.0)), (2.0, 0.0))
    assert click_point((1.0, 2.0, 10.0), (1.0, 0.0, 0.0)) is None
    assert click_point((1.0, 2.0, 10.0), (0.0, 0.0, 1.0)) is None


def test_teleop_turns_steers_and_stops_on_arrival():
    t = Teleop(0, np.array([1.0, 0.0]))
    t.turn(+1)
    np.testing.assert_allclose(t.heading, (math.cos(TURN_STEP_RAD), math.sin(TURN_STEP_RAD)))
    for _ in range(23):
        t.turn(+1)
    np.testing.assert_allclose(t.heading, (1.0, 0.0), atol=1e-12)  # 24 x 15 degrees
    t.steer_to((3.0, 4.0))
    np.testing.assert_allclose(t.override(np.zeros(2)), (0.6, 0.8))
    assert (t.override(np.array([3.0, 4.0 - ARRIVAL_M / 2])) == 0).all() and not t.moving and t.target is None
    t.toggle()
    np.testing.assert_allclose(t.override(np.zeros(2)), (0.6, 0.8))  # goes on along the last heading
    t.steer_to((5.0, 5.0))
    t.turn(-1)
    assert t.target is None


# -- panel ------------------------------------------------------------------------------------


def _snapshot(n: int = 3):
    env = PursuitEnv("training", n)
    env.reset(seed=1)
    return env.snapshot()


def test_status_names_the_wall_following_branch():
    s = dataclasses.replace(_snapshot(), wall_following=np.array([True, True, False]),
                            wall_follow_by_teammates=np.array([True, False, False]),
                            captured=np.array([False, False, True]), controlled=(1,))
    text = status_markdown(s)
    assert "| P0 | 0.00 | 0.00 | by teammates |  |" in text
    assert "| P1 | 0.00 | 0.00 | by heading | teleop |" in text
    assert "| P2 | 0.00 | 0.00 | — | captured |" in text
    assert "**step** 0" in text and "**evader** zigzag" in text


def test_q_grid_boxes_each_pursuers_greedy_action():
    q = np.zeros((2, 24))
    q[0, 9] = 5.0  # eta 0.15, lambda 0.1
    q[1, 23] = 1.5  # eta 0.3, lambda 3
    grid = q_grid_html(q, np.array([False, True]))
    cells = grid.split("<td ")
    boxed = [c for c in cells if "outline" in c]
    assert [c.split(">")[1].split("<")[0] for c in boxed] == ["5.0", "1.5"]
    assert grid.count("<tr>") == 2 * 4 and "captured: not acting" in grid
    assert "learned policy only" in q_grid_html(None)
    with pytest.raises(ValueError, match="q_values must be"):
        q_grid_html(np.zeros((2, 8)))


def test_watched_episodes_count_teleop_apart():
    watched = WatchedEpisodes()
    assert "no finished episode" in watched.summary_markdown()
    for outcome, teleop in (("success", False), ("timeout", False), ("success", True)):
        watched.add(outcome, 100, teleop)
    text = watched.summary_markdown()
    assert "**success** 1/2 = 50 %" in text and "**with teleop** 1 episode (1 success)" in text


# -- arena watching ---------------------------------------------------------------------------


def test_watcher_reports_broken_and_fixed_files(tmp_path):
    path = tmp_path / "lab.json"
    shutil.copy(REPO / "arenas" / "training.json", path)
    watcher = ArenaWatcher(str(path), interval_s=0.0)
    assert watcher.poll() is None
    data = json.loads(path.read_text())
    path.write_text(json.dumps(data | {"size_m": [3.6]}))
    update = watcher.poll()
    assert update.arena is None and update.error.startswith(f"{path}: size_m")
    assert watcher.poll() is None  # reported once
    path.write_text(json.dumps(data | {"default_pursuers": 4}))
    update = watcher.poll()
    assert update.error is None and update.arena.default_pursuers == 4
    assert ArenaWatcher("training").path.name == "training.json"


# -- recordings -------------------------------------------------------------------------------


def _short_recording() -> Recording:
    env, controller = PursuitEnv("training", 3), FixedApf(0.15, 0.5)
    obs, _ = env.reset(seed=5)
    frames = [Frame(env.snapshot())]
    for k in range(30):
        overrides = {"evader": (0.0, -1.0)} if k < 10 else None
        obs, *_ = controller.step(env, obs, overrides)
        frames.append(Frame(env.snapshot(), np.full((3, 24), float(k)) if k % 2 else None,
                            "evader" if k < 10 else None, np.array([1.0, 2.0]) if k < 5 else None))
    return Recording(frames, {"seed": 5, "teleop": True})


def test_recording_round_trip_gives_the_same_frames(tmp_path):
    recording = _short_recording()
    path = save_recording(tmp_path / "episode.npz", recording)
    loaded = load_recording(path)
    assert loaded.info == recording.info and len(loaded.frames) == len(recording.frames)
    for a, b in zip(recording.frames, loaded.frames):
        for f in dataclasses.fields(a.snapshot):
            x, y = getattr(a.snapshot, f.name), getattr(b.snapshot, f.name)
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y), f.name
            elif f.name != "arena":
                assert x == y and type(x) is type(y), f.name
        assert a.teleop_agent == b.teleop_agent
        assert (a.q_values is None and b.q_values is None) or np.array_equal(a.q_values, b.q_values)
        assert (a.teleop_target is None and b.teleop_target is None) or np.array_equal(a.teleop_target, b.teleop_target)
    assert loaded.arena.obstacles == recording.arena.obstacles
    assert loaded.frames[3].snapshot.controlled == ("evader",)


def test_a_file_that_is_no_recording_is_refused(tmp_path):
    bad = tmp_path / "x.npz"
    np.savez(bad, step=np.arange(3))
    with pytest.raises(RecordingError, match="no meta"):
        load_recording(bad)
    (tmp_path / "y.npz").write_text("hello")
    with pytest.raises(RecordingError, match="not a recording file"):
        load_recording(tmp_path / "y.npz")


def test_html_page_embeds_the_episode_with_its_box_and_legend():
    from dacoop.viewer.scene import LEGEND

    page = recording_html(_short_recording())
    assert page.startswith("<!doctype html>") and "window.__VISER_EMBED_DATA__=" in page
    box = page[page.index('<details class="dacoop-replay"'):]
    # The box is the page's last part, after the player, with web/dacoop.css inlined.
    assert box.index("</details>") < box.index("</body>")
    assert ".dacoop-swatch {" in page and "$style" not in page
    assert "<summary>training: not ended</summary>" in box  # 30 steps: the episode is running
    assert "seed: 5<br>outcome: not ended<br>length: 30 steps, 3.0 s<br>teleop: True" in box
    assert all(text in box for _, text in LEGEND)


# -- the simulation thread through its command queue ------------------------------------------


@pytest.fixture
def viewer(tmp_path):
    viewer = Viewer(ViewerConfig(port=0, seed=7, controller="apf", record_dir=str(tmp_path / "rec"),
                                 end_pause_s=0.0)).start()
    viewer.commands.put(("pause",))
    viewer.commands.put(("reset",))  # it may have stepped before the pause
    wait_until(lambda: viewer.commands.empty() and not viewer.playing and len(viewer._frames) == 1, what="pause")
    yield viewer
    viewer.close()


def test_steps_and_resets_replay_the_seeded_episode(viewer):
    for _ in range(5):
        viewer.commands.put(("step",))
    wait_until(lambda: viewer.env.step_count == 5, what="five steps")
    env, controller = PursuitEnv("training"), FixedApf(0.15, 0.5)
    obs, _ = env.reset(seed=7)
    for _ in range(5):
        obs, *_ = controller.step(env, obs)
    np.testing.assert_array_equal(viewer._frames[-1].snapshot.pursuer_positions, env.snapshot().pursuer_positions)
    viewer.commands.put(("reset",))
    wait_until(lambda: viewer.env.step_count == 0, what="reset")
    fresh = PursuitEnv("training")
    fresh.reset(seed=7)
    assert len(viewer._frames) == 1
    np.testing.assert_array_equal(viewer._frames[0].snapshot.evader_position, fresh.snapshot().evader_position)


def test_teleop_episode_is_counted_and_recorded_as_such(viewer):
    viewer.commands.put(("take", "evader"))
    viewer.commands.put(("click", np.array([1.8, 4.2])))
    viewer.commands.put(("step",))
    wait_until(lambda: viewer.env.step_count == 1, what="a step")
    s0, s1 = viewer._frames[0].snapshot, viewer._frames[1].snapshot
    assert s1.controlled == ("evader",) and s1.evader_mode == "external"
    expected = 0.4 * 0.1 * (np.array([1.8, 4.2]) - s0.evader_position) / np.linalg.norm([1.8, 4.2] - s0.evader_position)
    np.testing.assert_allclose(s1.evader_position - s0.evader_position, expected, atol=1e-3)
    viewer.commands.put(("stop_go",))  # the evader stands still: the pursuers end the episode
    viewer.commands.put(("speed", "max"))
    viewer.commands.put(("play",))
    wait_until(lambda: viewer.stats.episodes, timeout_s=20.0, what="the episode to end")
    viewer.commands.put(("pause",))
    first = viewer.stats.episodes[0]
    assert first.teleop and first.outcome in ("success", "collision", "timeout")
    wait_until(lambda: len(viewer.writer.saved) >= 2, timeout_s=20.0, what="the recording")
    npz = next(p for p in viewer.writer.saved if p.suffix == ".npz")
    recording = load_recording(npz)
    assert recording.info["teleop"] and recording.info["outcome"] == first.outcome and recording.info["seed"] == 7
    assert len(recording.frames) == first.steps + 1
    assert next(p for p in viewer.writer.saved if p.suffix == ".html").stat().st_size > 100_000


def test_save_button_writes_the_running_episode(viewer):
    for _ in range(3):
        viewer.commands.put(("step",))
    viewer.commands.put(("save", None))
    wait_until(lambda: len(viewer.writer.saved) == 2, what="the saved files")
    npz, html = viewer.writer.saved
    assert npz.name.startswith("training-seed7-") and npz.suffix == ".npz" and html.suffix == ".html"
    recording = load_recording(npz)
    assert [f.snapshot.step for f in recording.frames] == [0, 1, 2, 3] and recording.info["outcome"] is None


def test_setup_commands_rebuild_the_environment(viewer):
    viewer.commands.put(("pursuers", 5))
    wait_until(lambda: viewer.env.n == 5, what="five pursuers")
    viewer.commands.put(("pursuers", 99))  # does not fit: reported, nothing changes
    viewer.commands.put(("arena", "validation"))
    wait_until(lambda: viewer.env.arena.name == "validation", what="the validation arena")
    assert viewer.env.n == 5 and viewer.controls.pursuers.value == 5
    viewer.commands.put(("take", "pursuer 4"))
    viewer.commands.put(("pursuers", 2))
    wait_until(lambda: viewer.env.n == 2, what="two pursuers")
    assert viewer.teleop is None  # pursuer 4 left the team
    viewer.commands.put(("controller", "modified-apf"))
    viewer.commands.put(("eta", 0.3))
    wait_until(lambda: viewer.controller.name.startswith("modified APF (eta 0.3,"), what="modified APF, eta 0.3")
    viewer.commands.put(("arena", "no-such-arena"))
    viewer.commands.put(("step",))
    wait_until(lambda: viewer.env.step_count == 1, what="a step after the bad arena")
    assert viewer.env.arena.name == "validation"
    if "policy" in viewer.unavailable:  # refused with the reason; the run goes on as it was
        viewer.commands.put(("controller", "policy"))
        viewer.commands.put(("step",))
        wait_until(lambda: viewer.env.step_count == 2, what="a step after the refused controller")
        assert viewer.controller.name.startswith("modified APF")


def test_viewer_plays_in_real_time_at_1x(viewer):
    viewer.commands.put(("speed", "1x"))
    viewer.commands.put(("play",))
    time.sleep(0.2)
    step = viewer.env.step_count
    time.sleep(1.0)
    viewer.commands.put(("pause",))
    assert 8 <= viewer.env.step_count - step <= 12  # 10 steps of 0.1 s a second


# -- LiveView and the command line ------------------------------------------------------------


def test_live_view_wants_no_frame_without_a_browser_and_publishing_is_instant():
    view = LiveView(port=0)
    try:
        assert not view.wants_frame()
        s = _snapshot()
        start = time.perf_counter()
        for _ in range(1000):
            view.publish(s, "text")
        assert (time.perf_counter() - start) / 1000 < 1e-4
        assert view.renderer.frames_drawn == 0
    finally:
        view.close()


def test_the_learning_curve_is_the_success_of_the_last_100_and_the_return():
    from dacoop.viewer.curve import MAX_POINTS, curve_caption, curve_data

    entries = [{"episode": k, "outcome": "success" if k in (2, 3) else "timeout", "return": 0.5 * k} for k in (1, 2, 3)]
    entries += [{"checkpoint": "ep000003.pt", "episode": 3, "eval": {"success": 0.25}},
                {"episode": 4, "outcome": "collision", "return": -2.0}]
    data = curve_data(entries)
    assert list(data) == ["episode", "success, last 100 (%)", "return"]
    np.testing.assert_allclose(data["episode"], [1, 2, 3, 4])
    np.testing.assert_allclose(data["success, last 100 (%)"], [0, 50, 200 / 3, 50])  # 0/1, 1/2, 2/3, 2/4
    np.testing.assert_allclose(data["return"], [0.5, 1.0, 1.5, -2.0])
    assert curve_caption(entries) == ("**episode** 4 · **success of the last 4** 50 % · **return** -2.00  \n"
                                      "**ep000003.pt**: greedy success 25 %")
    assert "return" not in curve_data([{"episode": 1, "outcome": "success"}])  # a run that writes none
    many = curve_data([{"episode": k, "outcome": "success" if k > 100 else "timeout"} for k in range(1, 5001)])
    assert len(many["episode"]) == MAX_POINTS and many["episode"][[0, -1]].tolist() == [1, 5000]
    assert many["success, last 100 (%)"][-1] == 100.0


def test_train_view_follows_its_run_folder_and_eval_view_has_no_curve(tmp_path):
    from dacoop.viewer.cli import live_view_from_args

    for command, run in (("train", tmp_path / "run"), ("eval", None)):
        view = live_view_from_args(argparse.Namespace(view=True, view_host="127.0.0.1", view_port=0, command=command,
                                                      out=str(tmp_path / "run"), resume=None))
        try:
            assert (view.curve is None) if run is None else view.curve.file == run / "metrics.jsonl"
        finally:
            view.close()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dacoop")
    sub = parser.add_subparsers(dest="command", required=True)
    add_view_parser(sub)
    add_replay_parser(sub)
    train = sub.add_parser("train")
    add_view_arguments(train)
    return parser


def test_view_defaults_are_the_training_arena_on_loopback():
    args = _parser().parse_args(["view"])
    assert (args.arena, args.pursuers, args.controller, args.eta, args.lam) == ("training", None, None, None, None)
    # Unset parameters resolve to the controller's defaults.
    apf, modified = controller_spec(args.controller or "apf", args.eta, args.lam), controller_spec("modified-apf", None, 0.75)
    assert (apf.eta, apf.lam, modified.eta, modified.lam) == (0.15, 0.5, 0.15, 0.75)
    assert (args.host, args.port, args.speed, args.record) == ("127.0.0.1", 8080, "1x", None)
    assert _parser().parse_args(["train", "--view"]).view and not _parser().parse_args(["train"]).view


def test_replay_writes_an_offline_page(tmp_path):
    path = save_recording(tmp_path / "e.npz", _short_recording())
    args = _parser().parse_args(["replay", str(path), "--html", str(tmp_path / "e.html")])
    assert args.run(args) == 0
    assert "__VISER_EMBED_DATA__" in (tmp_path / "e.html").read_text()


def test_view_command_prints_the_real_address():
    code = ("import argparse, sys; from dacoop.viewer.cli import add_view_parser; p = argparse.ArgumentParser(); "
            "s = p.add_subparsers(); add_view_parser(s); a = p.parse_args(sys.argv[1:]); sys.exit(a.run(a))")
    process = subprocess.Popen([sys.executable, "-c", code, "view", "--port", "0"], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url, _ = served_url(process)
        assert url.startswith("http://127.0.0.1:") and not url.endswith(":0")
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read(2000).lower()
    finally:
        process.terminate()
        process.wait(timeout=10)


def test_playback_steps_through_the_recording():
    from dacoop.viewer.playback import Playback

    recording = _short_recording()
    playback = Playback(recording, port=0).start()
    try:
        playback.commands.put(("pause",))
        playback.commands.put(("seek", 10))
        wait_until(lambda: playback.index == 10 and playback.commands.empty(), what="seek")
        playback.commands.put(("move", -1))
        wait_until(lambda: playback.index == 9, what="a step back")
        assert not playback.playing and playback.gui_frame.value == 9
        playback.commands.put(("speed", "max"))
        playback.commands.put(("play",))
        wait_until(lambda: playback.index == len(recording.frames) - 1, what="the end")
        wait_until(lambda: not playback.playing, what="playback to stop at the end")
    finally:
        playback.close()



def _first_policy_step(viewer) -> Frame:
    """Start the viewer, pause it and take one step; the frame it drew."""
    viewer.start()
    viewer.commands.put(("pause",))
    viewer.commands.put(("step",))
    wait_until(lambda: viewer.env.step_count >= 1 and viewer.commands.empty(), what="a policy step")
    return viewer._frames[-1]

def test_learned_policies_drive_the_viewer_and_show_their_q_values(tmp_path):
    from dacoop.control.policy import PolicyMetadata, QNetwork, save_checkpoint

    paths = {}
    for space in ("dacoop", "heading"):
        paths[space] = tmp_path / f"{space}.pt"
        save_checkpoint(paths[space], QNetwork(), PolicyMetadata.create(space, "training", 3, "test", 0))
    config = ViewerConfig(port=0, policy=str(paths["dacoop"]), d3qn_policy=str(paths["heading"]))
    viewer = Viewer(config)
    try:
        assert viewer.unavailable == {} and viewer.kind == "policy"  # the learned policy by default
        frame = _first_policy_step(viewer)
        assert frame.q_values.shape == (3, 24)
        eta, lam = frame.snapshot.eta, frame.snapshot.lam
        best = frame.q_values.argmax(axis=1)
        np.testing.assert_allclose(eta, np.array([0.0, 0.15, 0.3])[best // 8])
        np.testing.assert_allclose(lam, np.array([0.03, 0.1, 0.25, 0.5, 0.75, 1.0, 2.0, 3.0])[best % 8])
        viewer.commands.put(("controller", "d3qn"))
        viewer.commands.put(("step",))
        wait_until(lambda: viewer.env.action_space == "heading" and getattr(viewer.env, "step_count", 0) == 1,
                   what="a D3QN step")  # (a new environment has no step count before its reset)
        assert viewer._frames[-1].q_values is None  # headings are no (eta, lambda) grid
    finally:
        viewer.close()


def test_the_shield_checkbox_turns_the_shield_on_for_the_learned_policies():
    viewer = Viewer(ViewerConfig(port=0, seed=3))  # the shipped policies
    try:
        assert viewer.controls.shield.visible and not viewer.controls.shield.value
        assert "shield" not in viewer.controller.name
        viewer.start()
        viewer.commands.put(("pause",))
        viewer.commands.put(("shield", True))
        viewer.commands.put(("step",))
        # (the thread may have stepped before the pause: wait for the step through the shield)
        wait_until(lambda: getattr(viewer.controller, "shielded", None) is not None, what="a shielded step")
        assert viewer.controller.name.endswith("+ shield (0.01 m)")
        viewer.commands.put(("controller", "d3qn"))
        viewer.commands.put(("controller", "apf"))
        # The APF has no actions to rank: the checkbox goes.
        wait_until(lambda: viewer.kind == "apf" and not viewer.controls.shield.visible, what="the APF controller")
        viewer.commands.put(("controller", "d3qn"))
        wait_until(lambda: viewer.kind == "d3qn" and viewer.controls.shield.visible, what="the D3QN baseline")
        assert "shield" in viewer.controller.name
    finally:
        viewer.close()


def test_the_endgame_checkbox_plans_through_the_shield_and_says_who_follows_the_plan():
    viewer = Viewer(ViewerConfig(port=0, seed=3))
    try:
        assert viewer.controls.endgame.visible and not viewer.controls.endgame.value
        viewer.start()
        viewer.commands.put(("pause",))
        viewer.commands.put(("endgame", True))
        wait_until(lambda: viewer.controller.name.endswith("+ endgame"), what="the endgame controller")
        assert "+ shield" in viewer.controller.name  # it acts through the shield
        viewer.controller.planned = (2,)  # as after a step with P2 on its way in
        assert "**endgame**: P2 on the planned way in" in viewer._panel_text()
        viewer.commands.put(("controller", "apf"))
        wait_until(lambda: viewer.kind == "apf" and not viewer.controls.endgame.visible, what="the APF controller")
    finally:
        viewer.close()


# -- what a browser may open and write on the server (the viewer may serve beyond loopback) ----


def _refusal(viewer, source: str) -> str:
    with pytest.raises(ValueError) as error:
        COMMANDS["arena"](viewer, source)
    return str(error.value).replace(repr(source), "SOURCE")


def test_the_arena_box_opens_only_shipped_arenas_and_allowed_folders(viewer, tmp_path):
    secret = tmp_path / "elsewhere" / "credentials.json"
    secret.parent.mkdir()
    secret.write_text('{"aws_secret_access_key": "AKIA-not-for-you"}')
    link = tmp_path / "rec" / "link.json"  # a link inside no allowed folder, to /dev/zero
    link.parent.mkdir(exist_ok=True)
    link.symlink_to("/dev/zero")
    refusals = {source: _refusal(viewer, source)
                for source in ("/etc/passwd", "/dev/zero", str(secret), str(tmp_path / "missing.json"), str(link),
                               str(REPO / "arenas" / ".." / "pyproject.toml"))}
    # One neutral message for all: nothing about whether the file exists or what it holds.
    assert len(set(refusals.values())) == 1, refusals
    message = next(iter(refusals.values()))
    assert "not an arena this viewer may open" in message and "aws" not in message
    assert viewer.env.arena.name == "training"
    COMMANDS["arena"](viewer, "validation")  # a shipped name
    assert viewer.env.arena.name == "validation"
    COMMANDS["arena"](viewer, str(REPO / "arenas" / "gap-left.json"))  # a file in the shipped arenas' folder
    assert viewer.env.arena.name == "gap-left"


def test_allow_dir_and_the_started_arenas_folder_may_be_opened(tmp_path):
    mine, other = tmp_path / "mine", tmp_path / "other"
    mine.mkdir(), other.mkdir()
    for folder, name in ((mine, "lab"), (other, "lab2")):
        data = json.loads((REPO / "arenas" / "training.json").read_text())
        data["name"] = name
        (folder / f"{name}.json").write_text(json.dumps(data))
    viewer = Viewer(ViewerConfig(arena=str(mine / "lab.json"), port=0, controller="apf", allow_dirs=(str(other),)))
    try:
        COMMANDS["arena"](viewer, str(other / "lab2.json"))
        assert viewer.env.arena.name == "lab2"
        COMMANDS["arena"](viewer, str(mine / "lab.json"))
        assert viewer.env.arena.name == "lab"
        with pytest.raises(ValueError, match="not an arena this viewer may open"):
            COMMANDS["arena"](viewer, str(tmp_path / "lab3.json"))
    finally:
        viewer.close()


def test_a_recording_of_an_arena_named_with_dots_and_slashes_stays_in_its_folder(tmp_path):
    data = json.loads((REPO / "arenas" / "training.json").read_text())
    data["name"] = "../../../../tmp/x/escaped"
    path = tmp_path / "arenas" / "evil.json"
    path.parent.mkdir()
    path.write_text(json.dumps(data))
    viewer = Viewer(ViewerConfig(arena=str(path), port=0, controller="apf", record_dir=str(tmp_path / "rec"),
                                 end_pause_s=0.0)).start()
    try:
        viewer.commands.put(("pause",))
        viewer.commands.put(("save", None))
        wait_until(lambda: len(viewer.writer.saved) == 2, what="the saved files")
    finally:
        viewer.close()
    for saved in viewer.writer.saved:
        assert saved.resolve().parent == (tmp_path / "rec").resolve()
        assert saved.name.startswith("tmp_x_escaped-seed0-")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arenas", "rec"]


def test_serving_beyond_loopback_warns_on_the_console():
    from dacoop.viewer.live import exposure_warning

    assert exposure_warning("127.0.0.1") is None and exposure_warning("localhost") is None
    warning = exposure_warning("0.0.0.0")
    assert "beyond this machine" in warning and "load the arenas this viewer allows" in warning


def test_reloads_and_errors_are_logged_on_the_terminal(tmp_path, capsys):
    path = tmp_path / "lab.json"
    shutil.copy(REPO / "arenas" / "training.json", path)
    viewer = Viewer(ViewerConfig(arena=str(path), port=0, controller="apf", speed="max", end_pause_s=0.0)).start()
    try:
        good = path.read_text()
        path.write_text(good.replace('"x_m": [0.90, 1.55]', '"x_m": [1.55, 0.90]', 1))
        wait_until(lambda: viewer.arena_error is not None, what="the broken file to be seen")
        post = '{"type": "circle", "name": "post", "center_m": [0.5, 2.5], "radius_m": 0.15}, '
        path.write_text(good.replace('{"type": "box", "name": "o1"', post + '{"type": "box", "name": "o1"', 1))
        wait_until(lambda: len(viewer.env.arena.obstacles) == 6, timeout_s=60.0, what="the fixed file to be reloaded")
    finally:
        viewer.close()
    err = capsys.readouterr().err
    assert f"dacoop view: Arena file error: still running the last good arena: {path}: obstacles[0].x_m" in err
    assert f"dacoop view: Arena file fixed: {path}: reloads at the next episode" in err
    assert f"dacoop view: Arena reloaded: {path}: training, 6 obstacles" in err


def test_the_viewer_plays_a_scan_layout_policy_with_side_actions(tmp_path):
    from dacoop.control.policy import load_policy, save_checkpoint, widen

    wide = widen(load_policy("default"), "scan", "dacoop-side")
    save_checkpoint(tmp_path / "wide.pt", wide.network, wide.metadata)
    viewer = Viewer(ViewerConfig(port=0, seed=3, policy=str(tmp_path / "wide.pt")))
    try:
        assert viewer.unavailable == {} and viewer.kind == "policy"
        assert (viewer.env.observation, viewer.env.action_space) == ("scan", "dacoop-side")
        frame = _first_policy_step(viewer)
        # The panel's grid shows each pair's best side: for the widened policy, the rule's.
        assert frame.q_values.shape == (3, 24)
        np.testing.assert_array_equal(frame.q_values, viewer.controller.q_values[:, :24])
        viewer.commands.put(("controller", "apf"))  # the APF reads the paper's layout again
        wait_until(lambda: viewer.kind == "apf" and viewer.env.observation == "paper", what="the APF controller")
    finally:
        viewer.close()
