"""The whole loop in real time over real pseudo-terminals (dacoop.robots.simulate): fake robots
with heading PIDs and watchdogs, synthetic 800x640 frames from two distorted cameras, the
serial protocol, the tracker, the controller and the safety rules, with injected faults.

Each run takes its duration in wall-clock time (the loop is real time at 15 Hz)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dacoop.control.controllers import ControllerSpec
from dacoop.robots.lab import load_lab
from dacoop.robots.protocol import RobotState
from dacoop.robots.simulate import Fault, Simulation, format_report, staged_lab

REPO = Path(__file__).resolve().parent.parent
TICK_S = 1 / 15
APF = ControllerSpec("apf", eta=0.15, lam=0.5)


def quiet():
    return open(os.devnull, "w")


def test_default_simulation_runs_at_15_hz_with_accurate_tracking():
    lab = load_lab("simulated-lab")
    sim = Simulation(lab, seed=0)
    starts = {rid: robot.pose for rid, robot in sim.fake_robots.items()}
    report = sim.run(APF, max_duration_s=6.0, out=quiet())
    assert report["outcome"] == "stopped" and report["error"] is None
    assert report["loop_rate_hz"] == pytest.approx(15.0, abs=0.5)
    assert report["duration_s"] == pytest.approx(6.0, abs=0.2)
    # Against the truth the frames were rendered from; the issue asks at most 5 mm and 1 degree RMS
    # (measured about 0.2 mm and 0.15 degree).
    errors = report["pose_error"]
    for key in ("tracker", "estimates"):
        assert errors[key]["position_rms_m"] < 0.002 and errors[key]["heading_rms_deg"] < 0.5
    assert errors["estimates"]["samples"] > 2 * 3 * 70 and errors["tracker"]["samples"] > 3 * 60
    assert errors["at_decision_time"]["samples"] > 3 * 60  # includes turns during the latency: reported only
    assert all(75 <= n <= 95 for n in report["frames"].values())
    # Every tick sends each of the three robots one frame, then the end stops them thrice.
    assert report["commands"] == 3 * report["ticks"] + 9
    assert report["telemetry_received"] > 3 * 20 * 5
    assert report["bad_frames"] == {"host": 0, "robots": 0} and report["reconnects"] == 0
    assert report["latency_ms"]["median"] < 120 and report["detection_ms_per_frame"]["median"] < 40
    assert report["all_stopped_at_end"] and set(report["robots_at_end"].values()) == {"stopped"}
    moved = [math.hypot(robot.pose.x_m - starts[rid].x_m, robot.pose.y_m - starts[rid].y_m)
             for rid, robot in sim.fake_robots.items()]
    assert min(moved) > 0.1 and 0.5 < max(moved) < 6.0 * 0.3 + 0.05
    assert "loop rate: " in format_report(report)


def test_staged_lab_starts_the_pursuers_facing_the_evader():
    lab = staged_lab("simulated-lab", (1.0, 2.0), [(1.5, 2.0), (1.0, 2.6), (0.5, 1.5)], shield_margin_m=0.05)
    assert lab.simulation.robot_starts == {"p0": (1.5, 2.0, 180.0), "p1": (1.0, 2.6, -90.0), "p2": (0.5, 1.5, 45.0)}
    assert lab.simulated_evader.start_m == (1.0, 2.0)
    assert lab.safety.shield_margin_m == 0.05 and lab.safety.tag_lost_s == 0.5  # the rest as in the file
    assert staged_lab().safety.shield_margin_m == 0.04
    with pytest.raises(ValueError, match="3 pursuers, but 2 start positions"):
        staged_lab("simulated-lab", (1.0, 2.0), [(1.5, 2.0), (1.0, 2.6)])
    with pytest.raises(ValueError, match=r"shield_margin_m"):
        staged_lab(shield_margin_m=0.5)


@pytest.mark.parametrize("shield, endgame", [(True, False), (True, True)])
def test_pursuers_capture_the_simulated_evader_over_the_ptys(shield, endgame):
    # The shipped DACOOP policy drives the fake robots (it captured in 2-6 s here), also through
    # the safety shield, which reads the tracked robots' positions and the lab's obstacles, and
    # with the endgame planner, which plans on the lab's obstacles once the evader stands still.
    # With the simulator's 0.01 m shield margin in place of the lab's 0.04, 7 of 20 endgame runs
    # collided, and with 0.03 the shield alone did in 4 of 40 beside a busy core
    # (`python scripts/robot_capture.py`: none of 40 with 0.04); with 40 sweeps a tick in place
    # of a time budget, the loop fell to 13 Hz on a slowed host.
    spec = ControllerSpec("policy", policy="default", shield=shield, endgame=endgame)
    report = Simulation(staged_lab(), seed=1).run(spec, max_duration_s=20.0, out=quiet())
    assert report["outcome"] == "success", format_report(report)
    assert report["duration_s"] < 10.0
    assert report["loop_rate_hz"] == pytest.approx(15.0, abs=0.5)
    assert report["all_stopped_at_end"]


FAULTS = ["lost-tag:1.5:1:p1", "drop-port:3.5:1.5:p0", "camera-stop:6.5:1.5", "noise:9.5:1.5"]


def test_every_injected_fault_is_handled():
    report = Simulation(load_lab("simulated-lab"), [Fault.parse(f) for f in FAULTS], seed=0).run(
        APF, max_duration_s=12.0, out=quiet())
    assert report["outcome"] == "stopped" and report["error"] is None, format_report(report)
    assert report["loop_rate_hz"] == pytest.approx(15.0, abs=0.5)
    lost, dropped, camera, _noise = report["faults"]
    assert all(f["injected"] and f["handled"] for f in report["faults"]), format_report(report)
    # The covered tag: stopped within 0.5 s + a tick (+ a tick to observe it), moving again once seen.
    assert 0.4 <= lost["robots_stopped_after_s"] <= 0.5 + 2 * TICK_S + 0.02
    assert lost["robots_moving_again_after_s"] < 0.5
    # The vanished port: the robot's watchdog stops it; the link reopens the port once it is back.
    assert dropped["robots_stopped_after_s"] <= 0.3 + 2 * TICK_S
    assert dropped["link_back_after_s"] <= 1.5 and dropped["robots_moving_again_after_s"] <= 2.0
    # Every camera stops: nothing is seen, so every robot stops; both cameras are read again after.
    assert 0.4 <= camera["robots_stopped_after_s"] <= 0.5 + 2 * TICK_S + 0.02
    assert camera["robots_moving_again_after_s"] < 3.0 and camera["camera_back_after_s"] < 3.0
    assert report["bad_frames"]["host"] > 0 and report["bad_frames"]["robots"] > 0
    assert report["reconnects"] >= 1
    assert report["all_stopped_at_end"]


def test_sigint_to_a_simulate_subprocess_stops_every_robot(tmp_path):
    out = tmp_path / "run.json"
    process = subprocess.Popen(
        [sys.executable, "-m", "dacoop.robots.cli", "robots", "--simulate", "--controller", "apf", "--json", str(out)],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    try:
        deadline = time.monotonic() + 30
        for line in process.stdout:
            if line.startswith("running") or time.monotonic() > deadline:
                break
        time.sleep(1.5)
        process.send_signal(signal.SIGINT)
        rest, _ = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, rest
    report = json.loads(out.read_text())
    assert report["outcome"] == "interrupted"
    assert 1.0 < report["duration_s"] < 3.0  # stopped at the next tick, not at the episode's end
    assert report["all_stopped_at_end"]
    assert set(report["robots_at_end"].values()) == {RobotState.STOPPED.name.lower()}


def test_simulate_needs_synthetic_cameras_and_valid_faults():
    with pytest.raises(ValueError, match=r"cameras \['left', 'right'\] of lab 'example-lab' are real"):
        Simulation(load_lab("example-lab"))
    with pytest.raises(ValueError, match="kind one of noise, drop-port, camera-stop, lost-tag"):
        Fault.parse("flood:1:2")
    with pytest.raises(ValueError, match="start and duration are seconds"):
        Fault.parse("noise:soon")
    assert Fault.parse("lost-tag:4:1:p1") == Fault("lost-tag", 4.0, 1.0, "p1")
    assert Fault.parse("noise") == Fault("noise", 3.0, 1.5, None)
    with pytest.raises(ValueError, match="no target 'p9'"):
        Simulation(load_lab("simulated-lab"), [Fault.parse("lost-tag:1:1:p9")]).close()


@pytest.mark.slow
def test_long_run_with_repeated_faults_and_the_default_controller():
    faults = [Fault.parse(f) for f in FAULTS] + [
        Fault("lost-tag", 14.0, 1.0, "p2"), Fault("drop-port", 17.0, 1.0, "p1"),
        Fault("camera-stop", 20.0, 1.0, "cam1"), Fault("noise", 23.0, 3.0)]
    # Seed 4: the shipped policy's episode lasts 19 to 25 s here (the loop runs in real time, so
    # not always the same), long enough for at least the first four faults.
    report = Simulation(load_lab("simulated-lab"), faults, seed=4).run(None, max_duration_s=30.0, out=quiet())
    assert sum(f["injected"] for f in report["faults"]) >= 4, format_report(report)
    assert report["outcome"] in ("stopped", "success", "collision"), format_report(report)
    assert report["error"] is None and report["loop_rate_hz"] == pytest.approx(15.0, abs=0.5)
    assert all(f["handled"] for f in report["faults"] if f["injected"]), format_report(report)
    assert report["pose_error"]["tracker"]["position_rms_m"] < 0.005
    assert report["pose_error"]["tracker"]["heading_rms_deg"] < 1.0
    assert report["all_stopped_at_end"]


def test_real_lab_mode_on_a_recording_and_fake_robot_ports(tmp_path):
    """`dacoop robots --lab` itself: a camera that is a lossless recording (played back in real
    time) and robots that are fake ones behind real pty paths, as a lab on hardware would name
    its /dev/tty* ports."""
    from dacoop.robots.camera import Frame, write_recording
    from dacoop.robots.cli import main
    from dacoop.robots.fake_robot import FakeRobot, FakeRobotServer, Pose
    from dacoop.robots.synthetic import Scene, SyntheticCamera, render_frame
    from dacoop.robots.tracking import CameraPose

    lab = load_lab("simulated-lab")
    spec = lab.cameras[0]
    view = spec.synthetic
    camera = SyntheticCamera(spec.camera_model(), CameraPose.looking_at(view.eye_m, view.target_m, view.image_up))
    scene = Scene(tuple(t.reference_tag() for t in lab.reference_tags), tuple(r.robot_tag() for r in lab.agents()))
    starts = {1: (1.0, 2.0, math.pi / 2), 2: (1.8, 2.0, math.pi / 2), 3: (2.6, 2.0, math.pi / 2)}
    image = render_frame(camera, scene, starts, blur_sigma_px=0.6, noise_sigma=2.0)
    write_recording(tmp_path / "take.npy", [Frame(image, k / 15, k) for k in range(60)])
    data = json.loads((REPO / "labs" / "simulated-lab.json").read_text())
    data["cameras"] = [{"name": "cam0", "source": str(tmp_path / "take.npy"),
                        "intrinsics": data["cameras"][0]["intrinsics"]}]
    servers = [FakeRobotServer([FakeRobot(rid, Pose(*pose))]).start() for rid, pose in starts.items()]
    try:
        for robot, server in zip(data["robots"], servers):
            robot["port"] = server.path
        (tmp_path / "lab.json").write_text(json.dumps(data))
        code = main(["robots", "--lab", str(tmp_path / "lab.json"), "--controller", "apf", "--duration", "2",
                     "--json", str(tmp_path / "run.json")])
        time.sleep(0.1)
        states = [state for server in servers for state in server.states().values()]
        moved = [math.hypot(p.x_m - starts[rid][0], p.y_m - starts[rid][1])
                 for server in servers for rid, p in server.poses().items()]
    finally:
        for server in servers:
            server.close()
    report = json.loads((tmp_path / "run.json").read_text())
    assert code == 0 and report["outcome"] == "stopped"
    assert report["loop_rate_hz"] == pytest.approx(15.0, abs=0.5)
    assert 25 <= report["frames"]["cam0"] <= 35 and report["frames_sent"] == 3 * report["ticks"] + 9
    assert all(0.3 < m < 0.65 for m in moved)  # they drove for about 2 s at up to 0.3 m/s
    assert set(states) == {RobotState.STOPPED}
