"""The viewer in a real browser: Debian chromium driven by playwright, software WebGL.

One browser and one viewer serve the whole module; the tests run in file order, each leaving
the viewer paused. The viewer watches a copy of the training arena in a temporary folder,
which the arena tests break and fix. The first test takes the screenshot that
`python scripts/viewer_screenshot.py` saves as docs/viewer-screenshot.png.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip("chromium is not installed (apt-get install -y chromium): browser tests skipped",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")

from PIL import Image  # noqa: E402

from dacoop.viewer.app import Viewer  # noqa: E402
from dacoop.viewer.live import LAYER_LABELS  # noqa: E402
from dacoop.viewer.scene import CAMERA_FOV_RAD, CAPTURED, EVADER_COLOR, PURSUER, top_down_camera  # noqa: E402
from dacoop.viewer.settings import ViewerConfig  # noqa: E402
from dacoop.viewer.teleop import TURN_STEP_RAD  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SCREENSHOT = "DACOOP_SCREENSHOT"
"""Where the first test saves its screenshot, if set (scripts/viewer_screenshot.py sets it to
docs/viewer-screenshot.png); otherwise a temporary folder, so the tests leave the docs alone."""
WIDTH, HEIGHT = 1280, 800
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
NODE_XY = """name => { const n = window.__viserMutable.nodeRefFromName[name];
                       return n ? [n.position.x, n.position.y] : null; }"""


def wait_until(condition, timeout_s: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def arena_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("arena") / "lab.json"
    shutil.copy(REPO / "arenas" / "training.json", path)
    return path


@pytest.fixture(scope="module")
def viewer(arena_file):
    viewer = Viewer(ViewerConfig(arena=str(arena_file), port=0, seed=3, speed="5x", controller="apf")).start()
    yield viewer
    viewer.close()


@pytest.fixture(scope="module")
def page(viewer):
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        page = browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        page.goto(viewer.url)
        page.wait_for_function("!document.body.innerText.includes('Connecting...')", timeout=30_000)
        page.wait_for_function("window.__viserMutable?.nodeRefFromName?.['/robots/0'] !== undefined", timeout=30_000)
        yield page
        browser.close()


def latest(viewer):
    return viewer._frames[-1].snapshot


def browser_xy(page, name: str) -> np.ndarray:
    return np.array(page.evaluate(NODE_XY, name))


def robots_match(page, viewer) -> bool:
    s = latest(viewer)
    positions = {**{f"/robots/{i}": p for i, p in enumerate(s.pursuer_positions)}, "/robots/evader": s.evader_position}
    return all(np.allclose(browser_xy(page, name), xy, atol=1e-6) for name, xy in positions.items())


def px_per_m(arena) -> float:
    """Scale of the floor in the page under the top-down camera (vertical field of view)."""
    (_, _, distance_m), _ = top_down_camera(arena)
    return (HEIGHT / 2) / (distance_m * math.tan(CAMERA_FOV_RAD / 2))


def pixel(arena, xy) -> tuple[int, int]:
    """Where a floor point appears in the page: the top-down camera's perspective projection."""
    (cx, cy, _), _ = top_down_camera(arena)
    scale = px_per_m(arena)
    return round(WIDTH / 2 + (xy[0] - cx) * scale), round(HEIGHT / 2 - (xy[1] - cy) * scale)


def click_button(page, name: str) -> None:
    page.get_by_role("button", name=name, exact=True).click()


def pause(page, viewer) -> None:
    click_button(page, "Pause")
    wait_until(lambda: not viewer.playing, what="the simulation to pause")
    wait_until(lambda: robots_match(page, viewer), what="the browser to show the paused state")


def restart_paused(page, viewer) -> None:
    """Paused at the start of the episode: steps taken next stay in it (an episode that ended
    while playing would make the next Step start another)."""
    pause(page, viewer)
    click_button(page, "Reset")
    wait_until(lambda: viewer.env.step_count == 0 and len(viewer._frames) == 1, what="the reset")
    wait_until(lambda: robots_match(page, viewer), what="the browser to show the reset")


def share_of_colour(image: np.ndarray, arena, xy, colour) -> float:
    """Share of the pixels within 8 cm of the floor point xy that show this colour."""
    x, y = pixel(arena, xy)
    r = round(0.08 * px_per_m(arena))
    patch = image[y - r:y + r + 1, x - r:x + r + 1].astype(int)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    close = (np.abs(patch - np.array(colour)) <= 30).all(axis=2)
    return close[xx**2 + yy**2 <= r**2].mean()


def set_checkbox(page, label: str, checked: bool) -> None:
    box = page.get_by_label(label, exact=True)
    if box.is_checked() != checked:
        box.click()


def test_page_connects_and_shows_the_robots(page, viewer, tmp_path):
    time.sleep(2.0)  # 5x speed: about 100 steps, so arrows and trails show in the screenshot
    pause(page, viewer)
    page.get_by_text("Software WebGL rendering detected").locator("xpath=../..").locator("button").click()
    time.sleep(2.5)  # the scene fades in
    shot = Path(os.environ.get(SCREENSHOT) or tmp_path / "viewer-screenshot.png")
    page.screenshot(path=str(shot))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # Labels and arrows drawn over a robot would hide its colour: switch them off to look.
    page.get_by_text("Show", exact=True).click()
    toggled = [LAYER_LABELS[layer] for layer in ("labels", "F_a", "F_r", "F_in", "F")]
    for label in toggled:
        set_checkbox(page, label, False)
    wait_until(lambda: not any(page.evaluate(f"window.__viserMutable.nodeRefFromName['{name}'].visible")
                               for name in ("/forces/F_a", "/forces/F_r", "/forces/F_in", "/forces/F")),
               what="the arrows to hide")
    time.sleep(0.5)
    image = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
    s = latest(viewer)
    for xy, captured in zip(s.pursuer_positions, s.captured):
        assert share_of_colour(image, s.arena, xy, CAPTURED if captured else PURSUER) > 0.6
    assert share_of_colour(image, s.arena, s.evader_position, EVADER_COLOR) > 0.6
    assert np.linalg.norm(s.pursuer_positions - [0.2, 2.5], axis=1).min() > 0.3
    assert share_of_colour(image, s.arena, (0.2, 2.5), PURSUER) == 0.0  # bare floor is not robot-coloured
    for label in toggled:
        set_checkbox(page, label, True)
    wait_until(lambda: page.evaluate("window.__viserMutable.nodeRefFromName['/forces/F_r'].visible"),
               what="the arrows to show again")


def test_browser_positions_match_the_simulation(page, viewer):
    s = latest(viewer)
    for i, xy in enumerate(s.pursuer_positions):
        np.testing.assert_allclose(browser_xy(page, f"/robots/{i}"), xy, atol=1e-6)
    np.testing.assert_allclose(browser_xy(page, "/robots/evader"), s.evader_position, atol=1e-6)


def test_pause_and_step_from_the_gui(page, viewer):
    step = viewer.env.step_count
    time.sleep(0.5)
    assert viewer.env.step_count == step  # paused
    restart_paused(page, viewer)
    step = 0
    before = browser_xy(page, "/robots/0")
    click_button(page, "Step")
    wait_until(lambda: viewer.env.step_count == step + 1, what="one step")
    wait_until(lambda: robots_match(page, viewer), what="the browser to show the step")
    assert not np.allclose(browser_xy(page, "/robots/0"), before)
    time.sleep(0.3)
    assert viewer.env.step_count == step + 1 and not viewer.playing
    click_button(page, "Play")
    wait_until(lambda: viewer.env.step_count > step + 3, what="playing again")
    pause(page, viewer)


def test_scene_click_steers_a_taken_over_pursuer(page, viewer):
    restart_paused(page, viewer)
    page.get_by_label("Take over").click()
    page.get_by_role("option", name="pursuer 0", exact=True).click()
    wait_until(lambda: viewer.teleop is not None and viewer.teleop.agent == 0, what="teleop of pursuer 0")
    wait_until(lambda: page.evaluate("window.__viserMutable.nodeRefFromName['/robots/0/teleop'].visible"),
               what="the teleop mark")
    target = np.array([1.2, 2.0])
    page.mouse.click(*pixel(viewer.env.arena, target))
    wait_until(lambda: viewer.teleop.target is not None, what="the clicked target")
    np.testing.assert_allclose(viewer.teleop.target, target, atol=0.02)  # a pixel is about 7 mm
    start = latest(viewer).pursuer_positions[0]
    step = viewer.env.step_count
    for k in range(1, 4):
        click_button(page, "Step")
        wait_until(lambda k=k: viewer.env.step_count == step + k, what="a teleop step")
    wait_until(lambda: robots_match(page, viewer), what="the browser to follow")
    s = latest(viewer)
    assert s.controlled == (0,)
    expected = (viewer.teleop.target - start) / np.linalg.norm(viewer.teleop.target - start)
    np.testing.assert_allclose(s.pursuer_headings[0], expected, atol=0.05)


def test_hotkey_turns_the_taken_over_pursuer(page, viewer):
    heading = latest(viewer).pursuer_headings[0].copy()
    page.mouse.move(5, HEIGHT - 5)
    page.keyboard.press("j")
    wait_until(lambda: viewer.teleop.target is None, what="the turn key")
    c, s_ = math.cos(TURN_STEP_RAD), math.sin(TURN_STEP_RAD)
    turned = np.array([c * heading[0] - s_ * heading[1], s_ * heading[0] + c * heading[1]])
    np.testing.assert_allclose(viewer.teleop.heading, turned, atol=1e-9)
    step = viewer.env.step_count
    click_button(page, "Step")
    wait_until(lambda: viewer.env.step_count == step + 1, what="a step")
    np.testing.assert_allclose(latest(viewer).pursuer_headings[0], turned, atol=1e-9)
    page.keyboard.press("k")  # stop
    wait_until(lambda: not viewer.teleop.moving, what="the stop key")
    position = latest(viewer).pursuer_positions[0].copy()
    click_button(page, "Step")
    wait_until(lambda: viewer.env.step_count == step + 2, what="a step")
    np.testing.assert_allclose(latest(viewer).pursuer_positions[0], position, atol=1e-9)
    assert viewer._episode_teleop
    click_button(page, "Release")
    wait_until(lambda: viewer.teleop is None, what="the release")


def notification(page, title: str):
    """The browser notification with this title (the panel repeats the message elsewhere)."""
    return page.locator(".mantine-Notification-root", has_text=title)


def test_broken_arena_file_notifies_and_the_old_arena_runs_on(page, viewer, arena_file):
    good = json.loads(arena_file.read_text())
    broken = json.loads(json.dumps(good))
    broken["obstacles"][0]["x_m"] = [1.55, 0.90]
    arena = viewer.env.arena
    arena_file.write_text(json.dumps(broken))
    note = notification(page, "Arena file error")
    note.wait_for(timeout=10_000)
    assert f"{arena_file}: obstacles[0].x_m: need lo < hi, got [1.55, 0.9]" in note.inner_text()
    step = viewer.env.step_count
    click_button(page, "Play")
    wait_until(lambda: viewer.env.step_count > step + 3, what="the old arena to keep running")
    pause(page, viewer)
    assert viewer.env.arena is arena and viewer.pending_arena is None
    click_button(page, "Reset")  # a new episode: still the last good arena
    wait_until(lambda: viewer.env.step_count == 0, what="the reset")
    assert viewer.env.arena is arena


def test_fixed_arena_file_reloads_at_the_next_episode(page, viewer, arena_file):
    fixed = json.loads(arena_file.read_text())
    fixed["obstacles"][0]["x_m"] = [0.90, 1.55]
    fixed["obstacles"].append({"type": "circle", "name": "post", "center_m": [0.5, 2.5], "radius_m": 0.15})
    arena_file.write_text(json.dumps(fixed))
    wait_until(lambda: viewer.pending_arena is not None, what="the fixed file to load")
    assert len(viewer.env.arena.obstacles) == 5  # the running episode is left alone
    # The fixed file's notice takes the red one's place; the reload at the next episode, the fixed one's.
    notification(page, "Arena file fixed").wait_for(timeout=10_000)
    notification(page, "Arena file error").wait_for(state="detached", timeout=10_000)
    click_button(page, "Reset")
    wait_until(lambda: len(viewer.env.arena.obstacles) == 6, what="the new arena")
    notification(page, "Arena reloaded").wait_for(timeout=10_000)
    notification(page, "Arena file fixed").wait_for(state="detached", timeout=10_000)
    page.wait_for_function("window.__viserMutable.nodeRefFromName['/arena/obstacles/5'] !== undefined",
                           timeout=10_000)
    # The node can exist a moment before its position arrives.
    wait_until(lambda: np.allclose(browser_xy(page, "/arena/obstacles/5"), (0.5, 2.5), atol=1e-6),
               what="the post at (0.5, 2.5) in the browser")
    assert "arena file error" not in viewer._panel_text()


def test_the_legend_names_every_colour_and_mark(page, viewer):
    from dacoop.viewer.scene import LEGEND

    page.get_by_text("Legend", exact=True).click()
    for _, text in LEGEND:
        page.get_by_text(text, exact=True).wait_for(timeout=10_000)
    # web/dacoop.css reached the page: an empty span is only a square because of it.
    size = page.locator(".dacoop-swatch").first.evaluate("e => [e.offsetWidth, e.offsetHeight]")
    assert size[0] > 5 and size[0] == size[1]
    page.get_by_text("Legend", exact=True).click()  # folded again, as the next tests expect


def test_a_replay_page_plays_offline_with_its_box_and_legend(page, viewer, tmp_path):
    from dacoop.viewer.recording import recording_html
    from dacoop.viewer.scene import LEGEND

    file = tmp_path / "episode.html"
    file.write_text(recording_html(viewer.episode_recording()), encoding="utf-8")
    context = page.context.browser.new_context(offline=True)  # nothing but the file
    other = context.new_page()
    try:
        other.goto(file.as_uri())
        other.wait_for_function("window.__viserMutable?.nodeRefFromName?.['/robots/0'] !== undefined",
                                timeout=30_000)
        box = other.locator("details.dacoop-replay")
        assert box.locator("summary").inner_text().startswith("training: ")
        assert "controller: APF" in box.inner_text() and "seed: 3" in box.inner_text()
        legend = box.get_by_text(LEGEND[0][1], exact=True)
        assert legend.is_visible()
        box.locator("summary").click()  # folds to its title line
        wait_until(lambda: not legend.is_visible(), what="the box to fold")
    finally:
        context.close()


def field(page, label: str):
    """The input of a panel field (viser's label is not tied to its input: find it in the label's row)."""
    return page.locator(".mantine-Flex-root", has=page.locator("label", has_text=label)).locator("input").last


def test_the_arena_box_refuses_a_server_file_outside_the_allowed_folders(page, viewer):
    box = field(page, "Arena file")
    box.fill("/etc/passwd")
    box.press("Tab")  # the value reaches the server when the box loses focus
    click_button(page, "Load arena file")
    note = notification(page, "Cannot do that")
    note.wait_for(timeout=10_000)
    text = note.inner_text()
    assert "'/etc/passwd' is not an arena this viewer may open" in text and "root" not in text
    assert viewer.env.arena.name == "training"


def _open(browser_page, url: str):
    other = browser_page.context.browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
    other.goto(url)
    other.wait_for_function("window.__viserMutable?.nodeRefFromName?.['/robots/0'] !== undefined", timeout=30_000)
    return other


def test_a_second_browser_gets_the_scene_and_leaving_changes_nothing(page, viewer):
    other = _open(page, viewer.url)
    wait_until(lambda: robots_match(other, viewer), what="the second browser to show the current state")
    assert len(viewer.server.get_clients()) == 2
    position, _ = top_down_camera(viewer.env.arena)
    wait_until(lambda: all(np.allclose(c.camera.position, position, atol=1e-3)
                           for c in viewer.server.get_clients().values()), what="top-down cameras")
    other.close()
    wait_until(lambda: len(viewer.server.get_clients()) == 1, what="the second browser to leave")
    step = viewer.env.step_count
    click_button(page, "Step")
    wait_until(lambda: viewer.env.step_count == step + 1, what="a step")
    wait_until(lambda: robots_match(page, viewer), what="the first browser to follow")


def test_live_view_draws_what_a_loop_publishes(page):
    from dacoop.control.controllers import FixedApf
    from dacoop.sim.env import PursuitEnv
    from dacoop.viewer.live import LiveView

    view = LiveView(port=0)
    try:
        assert not view.wants_frame()
        env, controller = PursuitEnv("training", 4), FixedApf(0.15, 0.5)
        obs, _ = env.reset(seed=2)
        other = page.context.browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        other.goto(view.url)
        wait_until(view.wants_frame, what="LiveView to want a frame")
        published, start = 0, time.monotonic()
        for _ in range(60):
            obs, *_ = controller.step(env, obs)
            if view.wants_frame():
                view.publish(env.snapshot(), "training episode 1")
                published += 1
            time.sleep(0.005)
        assert 1 <= published <= 30 * (time.monotonic() - start) + 1  # at most 30 a second
        view.publish(env.snapshot(), "training episode 1")
        s = env.snapshot()
        wait_until(lambda: other.evaluate(NODE_XY, "/robots/3") is not None
                   and np.allclose(browser_xy(other, "/robots/3"), s.pursuer_positions[3], atol=1e-6),
                   what="the published frame")
        other.wait_for_function("document.body.innerText.includes('training episode 1')", timeout=10_000)
        # A generalist run's next block plays another arena with another team: the view follows.
        from dacoop.sim.generate import SEEDS, generate_arena

        env = PursuitEnv(generate_arena(SEEDS["train"][1]), 5)
        env.reset(seed=0)
        s = env.snapshot()
        view.publish(s, "training episode 101")
        last = f"/arena/obstacles/{len(s.arena.obstacles) - 1}"
        wait_until(lambda: other.evaluate(NODE_XY, "/robots/4") is not None
                   and np.allclose(browser_xy(other, "/robots/4"), s.pursuer_positions[4], atol=1e-6)
                   and other.evaluate(NODE_XY, last) is not None, what="the next block's arena and team")
        other.close()
    finally:
        view.close()


def test_operator_controls_stop_and_drive_robots_from_the_browser(page):
    """The real-robot loop's e-stop and teleop, clicked and keyed in a browser: each reaches the
    loop as the call it names (here recorded instead of a loop)."""
    from dacoop.sim.env import PursuitEnv
    from dacoop.viewer.live import LiveView

    calls, lock = [], threading.Lock()

    def record(*call):
        with lock:
            calls.append(call)

    def recorded(kind):
        with lock:
            return [c for c in calls if c[0] == kind]

    view = LiveView(port=0)
    other = None
    try:
        view.add_operator_controls(3, lambda: record("estop"), lambda agent, xy: record("teleop", agent, xy),
                                   lambda agent: record("release", agent))
        env = PursuitEnv("training", 3)
        env.reset(seed=1)
        view.publish(env.snapshot())  # every robot faces +y
        other = page.context.browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        other.goto(view.url)
        other.wait_for_function("!document.body.innerText.includes('Connecting...')", timeout=30_000)
        assert recorded("teleop") == []  # nobody taken over: nothing is sent

        click_button(other, "E-STOP all robots")
        wait_until(lambda: recorded("estop"), what="the e-stop call")

        other.get_by_label("Take over").click()
        other.get_by_role("option", name="pursuer 1", exact=True).click()
        wait_until(lambda: recorded("teleop"), what="teleop of pursuer 1")
        agent, xy = recorded("teleop")[-1][1:]
        assert agent == 1
        np.testing.assert_allclose(xy, (0.0, 1.0), atol=1e-12)  # along its last published heading

        other.mouse.click(5, HEIGHT - 5)  # on the scene: the hotkeys go to the page, not the dropdown
        other.keyboard.press("l")  # turn right
        turned = (math.cos(math.pi / 2 - TURN_STEP_RAD), math.sin(math.pi / 2 - TURN_STEP_RAD))
        wait_until(lambda: np.allclose(recorded("teleop")[-1][2], turned, atol=1e-12), what="the turned heading")
        other.keyboard.press("k")  # stop
        wait_until(lambda: recorded("teleop")[-1][2] == (0.0, 0.0), what="the stop")

        other.get_by_label("Take over").click()
        other.get_by_role("option", name="nobody", exact=True).click()
        wait_until(lambda: recorded("release"), what="the release")
        assert recorded("release") == [("release", 1)]
        sent = len(recorded("teleop"))
        time.sleep(0.5)
        assert len(recorded("teleop")) == sent  # released: nothing more is sent
    finally:
        if other is not None:
            other.close()
        view.close()


# -- the labels, the arena editor, the learning curve -----------------------------------------

SCENE_TEXT = "name => window.__viserSceneTree.getState()[name]?.message.props.text ?? null"
NODE_BOUNDS = """name => { const node = window.__viserMutable.nodeRefFromName[name];
  if (!node) return null;
  node.updateMatrixWorld(true);
  const world = node.parent.matrixWorld.clone().invert();  // three.js' world to the scene's (z up)
  const lo = [Infinity, Infinity], hi = [-Infinity, -Infinity], p = new node.position.constructor();
  node.traverse(o => { const at = o.geometry?.attributes?.position; if (!at) return;
    for (let i = 0; i < at.count; i++) {
      p.fromBufferAttribute(at, i).applyMatrix4(o.matrixWorld).applyMatrix4(world);
      lo[0] = Math.min(lo[0], p.x); lo[1] = Math.min(lo[1], p.y);
      hi[0] = Math.max(hi[0], p.x); hi[1] = Math.max(hi[1], p.y);
    } });
  return [lo, hi]; }"""
"""The (x, y) bounds of a scene node's geometry in the browser's world, in metres."""


def test_labels_reach_the_browser_with_the_positions(page, viewer):
    """The label under a pursuer is sent in the same batch as the robots' positions (the panel's
    text is not; see docs/viewer.md, "Labels and the panel", for what the browser then does)."""
    from dacoop.viewer.scene import pursuer_label

    restart_paused(page, viewer)
    page.get_by_label("Take over").click()
    page.get_by_role("option", name="pursuer 1", exact=True).click()
    wait_until(lambda: page.evaluate(SCENE_TEXT, "/robots/1/label").endswith("TELEOP"), what="the teleop label")
    for _ in range(3):
        step = viewer.env.step_count
        click_button(page, "Step")
        wait_until(lambda step=step: viewer.env.step_count == step + 1, what="a step")
        wait_until(lambda: robots_match(page, viewer), what="the browser to show the step")
        s = latest(viewer)
        assert page.evaluate(SCENE_TEXT, "/robots/1/label") == pursuer_label(1, s, True)
    click_button(page, "Release")
    wait_until(lambda: page.evaluate(SCENE_TEXT, "/robots/1/label") == pursuer_label(1, latest(viewer), False),
               what="the label without TELEOP")


def drag(page, arena, start_xy, end_xy, steps: int = 12) -> None:
    page.mouse.move(*pixel(arena, start_xy))
    page.mouse.down()
    for k in range(1, steps + 1):
        xy = np.asarray(start_xy) + (np.asarray(end_xy) - start_xy) * k / steps
        page.mouse.move(*pixel(arena, xy))
        time.sleep(0.05)  # viser sends a drag's moves about 20 times a second
    page.mouse.up()


def bounds_are(page, k: int, ob) -> bool:
    """Whether the browser draws obstacle k where the box ob is."""
    drawn = page.evaluate(NODE_BOUNDS, f"/arena/obstacles/{k}")
    return drawn is not None and np.allclose(drawn, [[ob.x_m[0], ob.y_m[0]], [ob.x_m[1], ob.y_m[1]]], atol=1e-4)


def test_drag_resize_add_and_save_an_arena_that_arena_check_and_eval_accept(page, viewer, arena_file, capsys):
    from dacoop.cli import main
    from dacoop.sim.arena import load_arena

    pause(page, viewer)
    arena = viewer.env.arena
    o1 = arena.obstacles[0]
    page.get_by_text("Edit arena", exact=True).click()
    # Drag o1 0.2 m right and 0.3 m up: it moves in whole centimetres, a pixel is about 7 mm.
    centre = np.array([sum(o1.x_m) / 2, sum(o1.y_m) / 2])
    drag(page, arena, centre, centre + (0.2, 0.3))
    wait_until(lambda: viewer.env.arena.obstacles[0] != o1, timeout_s=20.0, what="the dragged obstacle")
    moved = viewer.env.arena.obstacles[0]
    np.testing.assert_allclose(np.subtract(moved.x_m, o1.x_m), [0.2, 0.2], atol=0.021)
    np.testing.assert_allclose(np.subtract(moved.y_m, o1.y_m), [0.3, 0.3], atol=0.021)
    assert all(round(v, 6) == round(round(v / 0.01) * 0.01, 6) for v in (*moved.x_m, *moved.y_m))
    wait_until(lambda: bounds_are(page, 0, moved), what="the browser to draw it there")
    assert viewer.selected == 0 and field(page, "Width (m)").input_value() == "0.65"

    # Resize it by typing its width.
    box = field(page, "Width (m)")
    box.fill("1")
    box.press("Tab")
    wait_until(lambda: viewer.env.arena.obstacles[0].x_m[1] - viewer.env.arena.obstacles[0].x_m[0] > 0.99,
               what="the wider obstacle")
    wider = viewer.env.arena.obstacles[0]
    assert sum(wider.x_m) / 2 == pytest.approx(sum(moved.x_m) / 2) and wider.y_m == moved.y_m
    wait_until(lambda: bounds_are(page, 0, wider), what="the browser to draw it wider")

    # Click a free spot of the floor, then add a box there.
    n = len(viewer.env.arena.obstacles)
    page.mouse.click(*pixel(arena, (2.8, 3.2)))
    wait_until(lambda: viewer.last_click is not None and np.allclose(viewer.last_click, (2.8, 3.2), atol=0.02),
               what="the click")
    click_button(page, "Add box")
    wait_until(lambda: len(viewer.env.arena.obstacles) == n + 1, what="the added box")
    added = viewer.env.arena.obstacles[n]
    np.testing.assert_allclose([sum(added.x_m) / 2, sum(added.y_m) / 2], (2.8, 3.2), atol=0.02)
    wait_until(lambda: bounds_are(page, n, added), what="the browser to draw the added box")

    # Dragged onto o5: refused, with the reason; the arena and its drawing stay as they were.
    edited = viewer.env.arena
    drag(page, arena, (2.8, 3.2), (2.4, 3.85))
    note = notification(page, "Cannot do that")
    note.wait_for(timeout=20_000)
    assert f"edited arena: obstacles[{n}]: overlaps obstacles[4] (o5)" in note.inner_text()
    assert viewer.env.arena is edited
    wait_until(lambda: bounds_are(page, n, added), what="the refused box back in its place")

    out = arena_file.parent / "edited.json"
    save = field(page, "Save as")
    save.fill(str(out))
    save.press("Tab")
    click_button(page, "Save as arena file")
    notification(page, "Arena saved").wait_for(timeout=20_000)
    notification(page, "Cannot do that").wait_for(state="detached", timeout=10_000)  # replaced
    assert load_arena(out).obstacles == edited.obstacles and viewer.watcher.path == out
    capsys.readouterr()
    assert main(["arena", "check", str(out)]) == 0
    assert f"{n + 1} obstacles" in capsys.readouterr().out
    assert main(["eval", "--arena", str(out), "--controller", "apf", "--episodes", "2", "--quiet"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    page.get_by_text("Edit arena", exact=True).click()  # folded again


def uplot_image(page) -> str | None:
    return page.evaluate("document.querySelector('.uplot canvas')?.toDataURL() ?? null")


def caption_episode(page) -> int | None:
    match = page.evaluate(r"document.body.innerText.match(/episode\s+(\d+)\s+·\s+success of the last/)?.[1] ?? null")
    return None if match is None else int(match)


def test_the_learning_curve_follows_the_run_folder(page, tmp_path):
    from dacoop.viewer.live import LiveView

    def write(first: int, last: int) -> None:
        with open(tmp_path / "metrics.jsonl", "a") as f:
            for k in range(first, last + 1):
                outcome = "success" if k % 3 == 0 else "timeout"
                f.write(json.dumps({"episode": k, "outcome": outcome, "steps": 9}) + "\n")

    view = LiveView(port=0, run=tmp_path)
    other = None
    try:
        other = page.context.browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        other.goto(view.url)
        other.wait_for_function("document.body.innerText.includes('waiting for the first episode')", timeout=30_000)
        write(1, 30)
        wait_until(lambda: caption_episode(other) == 30, timeout_s=20.0, what="the first 30 episodes")
        wait_until(lambda: uplot_image(other) is not None, what="the chart")
        before = uplot_image(other)
        write(31, 90)
        wait_until(lambda: caption_episode(other) == 90, timeout_s=20.0, what="60 episodes more")
        wait_until(lambda: uplot_image(other) != before, what="the chart to change")
        assert "success of the last 90** 33 %" in view.curve._caption.content  # every third a success
    finally:
        if other is not None:
            other.close()
        view.close()


@pytest.mark.slow
def test_train_view_shows_the_learning_curve_live(page, tmp_path):
    """A real `dacoop train --view` (the smoke recipe, 30 episodes): the chart grows while it trains.

    Each episode's line reaches metrics.jsonl as the episode ends (docs/viewer.md)."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "dacoop.cli", "train", "--recipe", "smoke", "--episodes", "30",
               "--checkpoint-every", "10", "--no-compile", "--out", str(tmp_path / "run"), "--view", "--view-port", "0",
               "--quiet"]
    log = tmp_path / "train.log"
    with open(log, "w") as out:
        train = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, text=True)
    other = None
    try:
        url = wait_until(lambda: re.search(r"live view at (http://\S+)", log.read_text()), timeout_s=120.0,
                         what="the address").group(1)
        other = page.context.browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        other.goto(url)
        other.wait_for_function("document.body.innerText.includes('Learning curve')", timeout=60_000)
        first = wait_until(lambda: caption_episode(other), timeout_s=600.0, what="the first episodes")
        assert first < 30
        # The caption and the chart arrive as separate messages and the canvas redraws a frame
        # later, so the chart is compared with itself once more episodes have come, not read at once.
        image = wait_until(lambda: uplot_image(other), what="the chart")
        wait_until(lambda: (caption_episode(other) or 0) > first and uplot_image(other) != image,
                   timeout_s=600.0, what="more episodes on the chart")
        assert train.poll() is None, "the chart grew only after training had ended"
        assert train.wait(timeout=900) == 0, log.read_text()[-2000:]
    finally:
        if other is not None:
            other.close()
        train.kill()
        train.wait()
