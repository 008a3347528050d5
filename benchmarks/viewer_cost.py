"""Viewer CPU cost at 30 frames/s (6 pursuers, every layer and all force arrows on), and what
a live view costs an episode loop, with and without a browser connected.

Part 1 publishes recorded snapshots to a LiveView 30 times a second and measures this process's
CPU time per wall second (render thread, viser's server thread, the publishing loop); the
browser's own CPU (chromium, software WebGL, a separate process tree) is reported apart.
Part 2 runs environment steps with the APF controller as fast as they go, as a stand-in for a
training loop: bare, with `if view.wants_frame(): view.publish(env.snapshot())` and no browser,
and with a browser connected. The browser needs /usr/bin/chromium and playwright.

Usage: python benchmarks/viewer_cost.py [--seconds 8] [--pursuers 6]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from dacoop.control.controllers import FixedApf
from dacoop.sim.env import PursuitEnv
from dacoop.viewer.live import LiveView

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def descendants_cpu_s(pid: int) -> float:
    """User + system CPU seconds of every live descendant process of pid (from /proc)."""
    children: dict[int, list[int]] = {}
    times: dict[int, float] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry))
        times[int(entry)] = (int(fields[11]) + int(fields[12])) * _TICK_S
    total, stack = 0.0, list(children.get(pid, []))
    while stack:
        p = stack.pop()
        total += times.get(p, 0.0)
        stack.extend(children.get(p, []))
    return total


def episode_snapshots(n: int, count: int) -> list:
    env, controller = PursuitEnv("training", n), FixedApf(0.15, 0.5)
    obs, _ = env.reset(seed=1)
    snapshots = []
    while len(snapshots) < count:
        obs, _, terminated, truncated, _ = controller.step(env, obs)
        snapshots.append(env.snapshot())
        if terminated or truncated:
            obs, _ = env.reset()
    return snapshots


def publish_at_30_hz(view: LiveView, snapshots: list, seconds: float) -> tuple[float, float, int]:
    """(own CPU s per wall s, browser CPU s per wall s, frames drawn) over `seconds` of publishing."""
    drawn0 = view.renderer.frames_drawn
    cpu0, browser0, wall0 = time.process_time(), descendants_cpu_s(os.getpid()), time.monotonic()
    k = 0
    while time.monotonic() - wall0 < seconds:
        view.publish(snapshots[k % len(snapshots)], f"frame {k}")
        k += 1
        time.sleep(max(0.0, wall0 + k / 30.0 - time.monotonic()))
    wall = time.monotonic() - wall0
    return ((time.process_time() - cpu0) / wall, (descendants_cpu_s(os.getpid()) - browser0) / wall,
            view.renderer.frames_drawn - drawn0)


class EpisodeLoop:
    """APF episodes stepped as fast as they go, optionally publishing to a view."""

    def __init__(self, n: int, view: LiveView | None):
        self.env, self.controller, self.view = PursuitEnv("training", n), FixedApf(0.15, 0.5), view
        self.obs, _ = self.env.reset(seed=0)
        self.steps, self.elapsed_s = 0, 0.0

    def run(self, seconds: float) -> None:
        env, view = self.env, self.view
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            self.obs, _, terminated, truncated, _ = self.controller.step(env, self.obs)
            if view is not None and view.wants_frame():
                view.publish(env.snapshot(), "episode loop")
            if terminated or truncated:
                self.obs, _ = env.reset()
            self.steps += 1
        self.elapsed_s += time.perf_counter() - start


def compare_loops(loops: list[EpisodeLoop], seconds: float, chunk_s: float = 0.5) -> list[float]:
    """Steps/s of each loop, run in alternating chunks so that load from elsewhere hits all alike."""
    for _ in range(max(1, round(seconds / chunk_s))):
        for loop in loops:
            loop.run(chunk_s)
    return [loop.steps / loop.elapsed_s for loop in loops]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="length of each measurement")
    parser.add_argument("--pursuers", type=int, default=6)
    args = parser.parse_args()
    n, seconds = args.pursuers, args.seconds

    snapshots = episode_snapshots(n, 300)
    view = LiveView(port=0)
    results: dict[str, float] = {}
    own, _, drawn = publish_at_30_hz(view, snapshots, seconds)
    print(f"{n} pursuers, all layers on, publishing 30 frames/s for {seconds:g} s each")
    print(f"  no browser:  viewer process {100 * own:5.1f} % of a core ({drawn} frames drawn)")
    calls = 200_000
    start = time.perf_counter()
    for _ in range(calls):
        view.wants_frame()
    print(f"  wants_frame() with no browser: {(time.perf_counter() - start) / calls * 1e9:.0f} ns a call")
    results["bare"], results["unwatched"] = compare_loops([EpisodeLoop(n, None), EpisodeLoop(n, view)], 2 * seconds)

    if not CHROMIUM.exists():
        print("  with a browser: skipped (no /usr/bin/chromium)")
    else:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(view.url)
            page.wait_for_function("!document.body.innerText.includes('Connecting...')", timeout=30_000)
            publish_at_30_hz(view, snapshots, 2.0)  # the scene is built and the page settles
            own, browser_cpu, drawn = publish_at_30_hz(view, snapshots, seconds)
            print(f"  one browser: viewer process {100 * own:5.1f} % of a core ({drawn} frames drawn, "
                  f"{drawn / seconds:.1f}/s); the browser itself {100 * browser_cpu:.0f} % (software WebGL)")
            results["bare_browser_open"], results["watched"] = compare_loops(
                [EpisodeLoop(n, None), EpisodeLoop(n, view)], 2 * seconds)
            browser.close()
    view.close()

    print(f"episode loop with APF, {n} pursuers (a stand-in for training), steps/s, alternating 0.5 s runs:")
    rows = [("no view", "bare", None), ("view, no browser", "unwatched", "bare"),
            ("no view, browser open", "bare_browser_open", "bare"),
            ("view, browser watching", "watched", "bare_browser_open")]
    for label, key, reference in rows:
        if key in results:
            versus = ("" if reference is None
                      else f"  ({100 * (1 - results[key] / results[reference]):+.1f} % vs the line above)")
            print(f"  {label:<23} {results[key]:7.0f}{versus}")
    if "watched" in results:
        print(f"  view with browser vs no view without: {100 * (1 - results['watched'] / results['bare']):+.1f} % "
              f"(on {os.cpu_count()} cores, the software-rendering browser included)")


if __name__ == "__main__":
    main()
