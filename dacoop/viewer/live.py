"""Showing frames in browsers without slowing whoever makes them: the render thread and LiveView.

`Renderer` draws the latest frame handed to `submit` (a latest-wins slot: a producer never
waits, and frames that arrive faster than `max_fps` are skipped) on its own thread, together
with the "Show" checkboxes, the episode panel and each client's top-down camera. Nothing is
drawn while no browser is connected; a browser that connects gets the current scene.

`LiveView` puts a Renderer behind the two calls a training or evaluation loop needs (and,
given a training run's folder, the run's learning curve in the panel, dacoop.viewer.curve)::

    view = LiveView("127.0.0.1", 8080)
    print(view.url)
    ...
    if view.wants_frame():          # False with no browser, else True at most 30 times a second
        view.publish(env.snapshot(), f"training episode {k}")

`make_server` starts viser on loopback with this project's look; every viewer uses it.
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import math
import queue
import socket
import sys
import threading
import time
import traceback
from pathlib import Path

import viser

from dacoop.sim.env import Snapshot
from dacoop.viewer.assets import style_tag
from dacoop.viewer.curve import TrainingCurve
from dacoop.viewer.panel import q_grid_html, status_markdown
from dacoop.viewer.scene import CAMERA_FOV_RAD, LAYERS, Frame, SceneView, legend_html, top_down_camera
from dacoop.viewer.teleop import HOTKEYS, TURN_STEP_RAD

MAX_FPS = 30.0
TELEOP_REPEAT_S = 0.2
PANEL_HZ = 5.0
"""Panel text changes every step; more than a few updates a second is unreadable anyway."""
LAYER_LABELS = {"sensing": "Sensing range (2 m)", "trails": "Trails", "labels": "Labels",
                "F_a": "F_a attraction (green)", "F_r": "F_r obstacle repulsion (orange)",
                "F_in": "F_in teammates (purple)", "F": "F resultant (black)"}


@contextlib.contextmanager
def quiet_stdout():
    """viser prints its own banner on start and a line on stop; our commands print the address."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def make_server(host: str = "127.0.0.1", port: int = 8080, title: str = "dacoop") -> viser.ViserServer:
    """A viser server; a busy port moves to the next free one (port 0: any), so read get_port()."""
    check_address(host, port)
    with quiet_stdout():
        server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
    server.gui.configure_theme(show_share_button=False, control_width="medium")
    # Flat ambient light only: a top-down map shows each colour as it is, and software
    # WebGL (no GPU) renders it fastest.
    server.scene.configure_environment_map(None)
    server.scene.configure_default_lights(enabled=False, cast_shadow=False)
    server.scene.add_light_ambient("/light", intensity=math.pi)
    return server


def check_address(host: str, port: int) -> None:
    """Raise ValueError unless a server can listen on host, at some port from `port` on.

    viser binds on its own thread and, where it cannot (an address of no interface here, a
    name that does not resolve, a port past 65535), its caller waits forever with nothing
    said; so the address is tried here first.
    """
    if not (isinstance(port, int) and 0 <= port <= 65535):
        raise ValueError(f"port must be an integer from 0 to 65535, got {port!r}")
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)[0]
        with socket.socket(family, kind, proto) as probe:
            probe.bind(address)
    except OSError as error:
        raise ValueError(f"cannot serve on host {host!r}: {error.strerror or error}") from None


def stop_server(server: viser.ViserServer) -> None:
    with quiet_stdout():
        server.stop()


def is_loopback(host: str) -> bool:
    """Whether host is an address of this machine only (127.0.0.0/8, ::1, or a name for one)."""
    try:
        return all(ipaddress.ip_address(info[4][0]).is_loopback for info in socket.getaddrinfo(host, 0))
    except (OSError, ValueError):
        return False


def server_url(server: viser.ViserServer) -> str:
    """The address to open. Served on every interface (0.0.0.0), it is this machine's network
    address, the one another machine would use; on loopback, the loopback address."""
    host = server.get_host()
    if host in ("0.0.0.0", "::", ""):
        try:
            host = socket.gethostbyname(socket.gethostname())
        except OSError:
            host = "127.0.0.1"
    return f"http://{host}:{server.get_port()}"


def exposure_warning(host: str) -> str | None:
    """What a server beyond loopback exposes, for the console; None on loopback."""
    if is_loopback(host):
        return None
    return (f"warning: serving on {host}, beyond this machine: anyone who can reach it can watch, change the "
            f"controller, take over agents, save recordings, load the arenas this viewer allows and write arena "
            f"files into their folders")


def set_top_down(camera: viser.CameraHandle | viser.InitialCameraConfig, arena) -> None:
    """Point a client's camera (or server.initial_camera) straight down at the arena, +y up."""
    position, look_at = top_down_camera(arena)
    camera.fov = CAMERA_FOV_RAD
    camera.near = 0.5
    camera.far = 200.0
    if isinstance(camera, viser.CameraHandle):
        camera.up_direction = (0.0, 1.0, 0.0)
    else:
        camera.up = (0.0, 1.0, 0.0)
    camera.position = position  # position before look_at, or the view turns about the old target
    camera.look_at = look_at


class Renderer:
    """Draws submitted frames on its own thread, at most max_fps a second, in every browser."""

    def __init__(self, server: viser.ViserServer, max_fps: float = MAX_FPS, shown: dict[str, bool] | None = None,
                 edit=None):
        """edit: what the obstacles' clicks and drags are handed to (SceneView); None: they are not editable."""
        self.server, self.edit = server, edit
        self.min_interval_s = 1.0 / max_fps
        self.shown = {layer: True for layer in LAYERS} | (shown or {})
        self._slot: tuple[Frame, str] | None = None
        self._drawn: tuple[Frame, str] | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._changes: queue.SimpleQueue = queue.SimpleQueue()
        self._view: SceneView | None = None
        self._arena = None
        self._clients = 0
        self._clients_lock = threading.Lock()
        self.frames_drawn = 0
        self._build_gui()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._run, name="dacoop-viewer-render", daemon=True)
        self._thread.start()

    # -- producer side (any thread) --------------------------------------------------------

    @property
    def client_count(self) -> int:
        return self._clients

    def submit(self, frame: Frame, text: str = "") -> None:
        """Hand over the newest frame; returns at once (an older frame not yet drawn is dropped)."""
        self._slot = (frame, text)
        self._wake.set()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)

    # -- GUI --------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Episode", order=2):
            self._status = gui.add_markdown("waiting for the first frame")
            self._q_grid = gui.add_html(q_grid_html(None))
        with gui.add_folder("Show", order=6, expand_by_default=False):
            for layer in LAYERS:
                box = gui.add_checkbox(LAYER_LABELS[layer], initial_value=self.shown[layer])
                box.on_update(lambda event, layer=layer: self._request(layer, event.target.value))
        with gui.add_folder("Legend", order=7, expand_by_default=False):
            gui.add_html(style_tag() + legend_html())

    def _request(self, layer: str, visible: bool) -> None:
        self._changes.put((layer, bool(visible)))
        self._wake.set()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            self._clients += 1
        if self._arena is not None:
            set_top_down(client.camera, self._arena)
        self._wake.set()  # frames that came while nobody watched were not drawn

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            self._clients -= 1

    # -- render thread ----------------------------------------------------------------------

    def _run(self) -> None:
        next_draw = next_panel = 0.0
        panel_stale = False
        while not self._stop.is_set():
            timeout = max(0.0, next_panel - time.monotonic()) if panel_stale else 0.5
            self._wake.wait(timeout=timeout)
            self._wake.clear()
            while not self._changes.empty():
                layer, visible = self._changes.get()
                self.shown[layer] = visible
                if self._view is not None:
                    self._view.set_visible(layer, visible)
            if self._clients == 0:
                continue
            if self._slot is not None and self._slot is not self._drawn:
                delay = next_draw - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
                self._drawn = self._slot
                next_draw = time.monotonic() + self.min_interval_s
                try:
                    self._draw_scene(self._drawn[0])
                except Exception:  # a bad frame must not stop the view for the frames after it
                    traceback.print_exc(file=sys.stderr)
                    continue
                panel_stale = True
            now = time.monotonic()
            # A paused producer sends nothing more, so the last frame's text is put up when due.
            if panel_stale and (now >= next_panel or self._drawn[0].snapshot.outcome is not None):
                self._draw_panel(*self._drawn)
                next_panel = now + 1.0 / PANEL_HZ
                panel_stale = False

    def _draw_scene(self, frame: Frame) -> None:
        s = frame.snapshot
        view = self._view
        if view is None or (view.arena is not s.arena and view.arena != s.arena) or view.n != len(s.pursuer_positions):
            if view is not None:
                view.remove()
            self._view = SceneView(self.server, s.arena, len(s.pursuer_positions), self.shown, self.edit)
            if self._arena != s.arena:
                self._arena = s.arena
                set_top_down(self.server.initial_camera, s.arena)
                for client in self.server.get_clients().values():
                    set_top_down(client.camera, s.arena)
        self._view.draw(frame)
        self.frames_drawn += 1

    def _draw_panel(self, frame: Frame, text: str) -> None:
        s = frame.snapshot
        self._status.content = (text + "\n\n" if text else "") + status_markdown(s)
        self._q_grid.content = q_grid_html(frame.q_values, s.captured)


class LiveView:
    """A browser view of someone else's loop: cheap to ask, never blocks, skips frames freely."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, max_fps: float = MAX_FPS,
                 title: str = "dacoop live", run: str | Path | None = None):
        """run: a training run's folder, whose learning curve the panel then follows (TrainingCurve)."""
        self.server = make_server(host, port, title)
        self.renderer = Renderer(self.server, max_fps)
        self.curve = None if run is None else TrainingCurve(self.server, run)
        self._min_interval_s = 1.0 / max_fps
        self._next_s = 0.0
        self._closed = threading.Event()

    @property
    def url(self) -> str:
        return server_url(self.server)

    def wants_frame(self) -> bool:
        """True when a browser is connected and the last frame is at least 1 / max_fps old."""
        return self.renderer.client_count > 0 and time.monotonic() >= self._next_s

    @property
    def client_count(self) -> int:
        """Browsers connected now."""
        return self.renderer.client_count

    def publish(self, snapshot: Snapshot, text: str = "", q_values=None) -> None:
        """Show this snapshot (and Markdown text above the panel); returns at once."""
        self._next_s = time.monotonic() + self._min_interval_s
        self._last = snapshot
        self.renderer.submit(Frame(snapshot, q_values), text)

    def add_operator_controls(self, n_pursuers: int, estop, teleop, release) -> None:
        """An e-stop button and teleop of any agent, for a loop that drives real robots.

        estop(), teleop(agent, heading_xy) and release(agent) are the loop's thread-safe
        commands (dacoop.robots.loop.Session); see OperatorControls.
        """
        gui = self.server.gui
        controls = OperatorControls(n_pursuers, teleop, release, lambda: getattr(self, "_last", None))
        with gui.add_folder("Robots"):
            stop = gui.add_button("E-STOP all robots", color="red")
            pick = gui.add_dropdown("Take over", ("nobody", *controls.agents))
        stop.on_click(lambda _: estop())
        pick.on_update(lambda _: controls.take_over(pick.value))
        gui.add_command("Robot: turn left", hotkey=HOTKEYS["left"]).on_trigger(lambda _: controls.turn(+1))
        gui.add_command("Robot: turn right", hotkey=HOTKEYS["right"]).on_trigger(lambda _: controls.turn(-1))
        gui.add_command("Robot: stop / go", hotkey=HOTKEYS["stop_go"]).on_trigger(lambda _: controls.toggle())

        def repeat() -> None:
            while not self._closed.is_set():
                controls.send()
                self._closed.wait(TELEOP_REPEAT_S)

        threading.Thread(target=repeat, name="dacoop-operator", daemon=True).start()

    def close(self) -> None:
        self._closed.set()
        if self.curve is not None:
            self.curve.close()
        self.renderer.close()
        stop_server(self.server)


class OperatorControls:
    """Teleop of one agent of a real-robot loop, from GUI events (thread-safe).

    take_over(name) picks "pursuer i", "evader" or "nobody" (releasing the previous agent);
    turn(+1 / -1) turns the held heading by TURN_STEP_RAD; toggle() stops or restarts it;
    send() re-sends the held heading (the loop lets teleop lapse unless it is repeated).
    A taken-over agent starts along its last published heading.
    """

    def __init__(self, n_pursuers: int, teleop, release, last_snapshot):
        self.agents = {f"pursuer {i}": i for i in range(n_pursuers)} | {"evader": "evader"}
        self._teleop, self._release, self._last = teleop, release, last_snapshot
        self._lock = threading.Lock()
        self.agent, self.angle_rad, self.moving = None, math.pi / 2, True

    def take_over(self, name: str) -> None:
        agent = self.agents.get(name)
        with self._lock:
            previous, self.agent, self.moving = self.agent, agent, True
            snap = self._last()
            if agent is not None and snap is not None:
                h = snap.evader_heading if agent == "evader" else snap.pursuer_headings[agent]
                self.angle_rad = math.atan2(h[1], h[0])
        if previous is not None and previous != agent:
            self._release(previous)

    def turn(self, sense: int) -> None:
        with self._lock:
            self.angle_rad += sense * TURN_STEP_RAD

    def toggle(self) -> None:
        with self._lock:
            self.moving = not self.moving

    def send(self) -> None:
        with self._lock:
            agent, angle, moving = self.agent, self.angle_rad, self.moving
        if agent is not None:
            self._teleop(agent, (math.cos(angle), math.sin(angle)) if moving else (0.0, 0.0))
