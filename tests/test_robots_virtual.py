"""The robot loop on a virtual clock (dacoop.robots.virtual, dacoop.robots.clock): the loop's own
code with fake robots, modelled cameras and an in-process link, as fast as the machine goes.
Nothing here waits in real time, so the machine's load changes no result."""

from __future__ import annotations

import json
import math
import os
import signal

import numpy as np
import pytest

from dacoop.control.controllers import ControllerSpec, FixedApf
from dacoop.control.evaluate import EnvSpec, EvaluationInterrupted, episode_seed, evaluate
from dacoop.control.shield import ShieldParams
from dacoop.robots.cli import main
from dacoop.robots.clock import VirtualClock
from dacoop.robots.fake_robot import Pose
from dacoop.robots.lab import load_lab
from dacoop.robots.loop import layers_for
from dacoop.robots.protocol import HeadingCommand, RobotState, Stop, encode
from dacoop.robots.simulate import SyntheticView, staged_lab
from dacoop.robots.tags import TagDetector
from dacoop.robots.tracking import RobotTag, robot_poses, solve_camera_pose
from dacoop.robots.virtual import (
    Effects,
    KinematicRobot,
    ModelledCamera,
    VirtualEpisode,
    VirtualRobots,
    VirtualTiming,
    play_episodes,
    standing,
    virtual_episode,
    virtual_layers,
)
from dacoop.sim.env import PursuitEnv
from dacoop.sim.params import WorldParams

APF_ENV = {"action_space": "dacoop", "observation": "paper"}
"""The environment settings an APF controller plays in (ControllerSpec.env_settings)."""

LAB = load_lab("simulated-lab")
SHORT = LAB.model_copy(update={"time_limit_s": 8.0})
NO_EFFECT = Effects(turn_dynamics=False, tracking=False, loop_hz=10.0)


def test_the_virtual_clock_runs_events_in_time_order_at_their_times():
    clock, seen = VirtualClock(1.0), []
    clock.schedule(1.3, lambda: seen.append(("b", clock.now())))
    clock.schedule(1.1, lambda: seen.append(("a", clock.now())))
    clock.schedule(1.3, lambda: seen.append(("c", clock.now())))  # a tie keeps the order it was scheduled in
    clock.schedule(1.1, lambda: clock.schedule(1.2, lambda: seen.append(("d", clock.now()))))
    clock.sleep(0.25)
    assert seen == [("a", 1.1), ("d", 1.2)] and clock.now() == 1.25
    clock.schedule(0.5, lambda: seen.append(("late", clock.now())))  # past: at once, at the current time
    clock.sleep(0.1)
    assert seen[2:] == [("late", 1.25), ("b", 1.3), ("c", 1.3)] and clock.now() == pytest.approx(1.35)


def test_a_kinematic_robot_faces_each_command_at_once_and_obeys_the_protocol():
    robot = KinematicRobot(1, Pose(1.0, 1.0, math.pi / 2))
    robot.receive(encode(HeadingCommand(0.0, 0.3), 1, seq=1))
    robot.step(0.1)
    assert (robot.pose.x_m, robot.pose.y_m, robot.pose.theta_rad) == pytest.approx((1.03, 1.0, 0.0))
    robot.receive(encode(Stop(), 1, seq=2))
    robot.step(0.1)
    assert robot.state == RobotState.STOPPED and robot.pose.x_m == pytest.approx(1.03)
    robot.receive(encode(HeadingCommand(math.pi, 0.3), 1, seq=3))
    robot.step(0.4)  # no command for 0.3 s: its watchdog stops it, as any fake robot's
    assert robot.state == RobotState.WATCHDOG and robot.pose.x_m == pytest.approx(1.03 - 0.09)


def test_a_modelled_camera_delivers_its_frames_at_its_rate_after_its_latency():
    clock = VirtualClock()
    robots = VirtualRobots({1: KinematicRobot(1, Pose(1.0, 2.0, 0.3)), 2: KinematicRobot(2, Pose(5.0, 2.0, 0.0))})
    tags = [RobotTag(1, 10, 0.16, 0.12), RobotTag(2, 11, 0.16, 0.12, math.pi / 2)]
    timing = VirtualTiming(frame_latency_s=0.012, position_error_m=0.0, heading_error_rad=0.0)
    camera = ModelledCamera(LAB.cameras[0], tags, robots, clock, 1 / 15, 0.01, timing, np.random.default_rng(0))
    clock.sleep(0.02)
    assert camera.take() == []  # captured at 0.01 s, ready at 0.022 s
    clock.sleep(0.1)
    estimates = camera.take()
    # Two frames so far (0.01 s, 0.0767 s); robot 2, beyond the arena's edge, is out of view.
    assert [(e.robot_id, round(e.capture_time_s, 4)) for e in estimates] == [(1, 0.01), (1, 0.0767)]
    assert (estimates[0].x_m, estimates[0].y_m, estimates[0].heading_rad) == pytest.approx((1.0, 2.0, 0.3))
    assert 22 ** 2 < estimates[0].weight < 30 ** 2  # the tag's side in pixels, squared, as the detector weighs it


def test_the_modelled_detection_error_is_that_of_rendered_frames():
    # The frames `dacoop robots --simulate` renders, detected as a CameraFeed does: the error
    # the virtual cameras draw must be theirs (per axis and in heading, RMS).
    robots = [r.robot_tag() for r in LAB.agents()]
    references = [t.reference_tag() for t in LAB.reference_tags]
    rng, detector, errors = np.random.default_rng(1), TagDetector(), []
    for spec in LAB.cameras:
        view, pose = SyntheticView.of(LAB, spec, rng), None
        for k in range(8):
            truth = {r.robot_id: (rng.uniform(0.4, 3.2), rng.uniform(0.4, 4.6), rng.uniform(-np.pi, np.pi))
                     for r in robots}
            detections = detector.detect(view.render(truth, k))
            pose = pose or solve_camera_pose(detections, references, view.camera.model)
            for e in robot_poses(detections, pose, view.camera.model, robots).values():
                x, y, heading = truth[e.robot_id]
                errors.append((e.x_m - x, e.y_m - y, math.remainder(e.heading_rad - heading, 2 * math.pi)))
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    timing = VirtualTiming()
    assert len(errors) >= 2 * 8 * 3 - 2  # random poses may put a tag on another
    assert 0.5 < rms[:2].mean() / timing.position_error_m < 2.0
    assert 0.5 < rms[2] / timing.heading_error_rad < 2.0


def test_a_seed_plays_the_same_episodes_again():
    spec = ControllerSpec("policy", policy="default", shield=True)
    first, again = (play_episodes(SHORT, spec, 2, seed=5) for _ in range(2))
    assert first.episodes == again.episodes and first.simulated_s == again.simulated_s
    poses = []
    for seed in (5, 5, 6):
        played = virtual_episode(SHORT, FixedApf(0.15, 0.5), APF_ENV, seed, 0)
        played.play()
        poses.append([(r.pose.x_m, r.pose.y_m, r.pose.theta_rad) for r in played.robots.robots.values()])
    assert poses[0] == poses[1] != poses[2]  # bit for bit, and another seed is another episode


@pytest.mark.parametrize("effects", [Effects(), NO_EFFECT], ids=["robot loop", "no effect"])
def test_episode_k_starts_where_the_simulators_episode_k_starts(effects):
    sim = PursuitEnv("training", 3, mode="eval")
    for k in range(3):
        sim_obs, _ = sim.reset(seed=episode_seed(7, k))
        played = virtual_episode(LAB, FixedApf(0.15, 0.5), APF_ENV, 7, k, effects)
        starts = [(r.pose.x_m, r.pose.y_m, r.pose.theta_rad) for r in played.robots.robots.values()]
        np.testing.assert_array_equal(np.array(starts)[:, :2], sim.physics.positions[:3])
        assert {theta for *_, theta in starts} == {math.pi / 2}  # facing +y, as the simulator's robots
        # The session starts its environment as the loop does, from the tracked robots, with that seed.
        session = played.session
        assert session.seed == episode_seed(7, k)
        obs, _ = session.env.reset(seed=session.seed, options=session.backend.start_options(timeout_s=1.0))
        np.testing.assert_allclose(session.env.physics.positions, sim.physics.positions, atol=1e-3)
        assert session.env.physics.positions[3].tolist() == sim.physics.positions[3].tolist()  # the evader
        np.testing.assert_allclose(obs, sim_obs, atol=2e-3)


def test_without_its_effects_the_loop_steps_as_the_simulator():
    sim = PursuitEnv("training", 3, mode="eval", world=WorldParams())
    obs, _ = sim.reset(seed=episode_seed(3, 1))
    expected = []
    for _ in range(20):
        obs, *_ = FixedApf(0.15, 0.5).step(sim, obs)
        expected.append(sim.physics.positions.copy())
    played = virtual_episode(LAB, FixedApf(0.15, 0.5), APF_ENV, 3, 1, NO_EFFECT)
    seen = []
    played.session.on_tick = lambda s: seen.append(s.backend.positions.copy()) or (
        len(seen) == 20 and s.request_stop())
    played.play()
    # The same positions but for the protocol's rounding of headings (pi / 32768 rad).
    np.testing.assert_allclose(np.array(seen), np.array(expected), atol=1e-4)


def test_without_its_effects_the_loop_ends_each_episode_as_the_simulator():
    # The shield keeps the simulator's margin: the lab's wider one is an effect too.
    lab = LAB.model_copy(update={"safety": LAB.safety.model_copy(update={"shield_margin_m": ShieldParams().margin_m})})
    spec = ControllerSpec("policy", policy="default", shield=True)
    simulator = evaluate(EnvSpec(action_space=spec.action_space()), spec, 3, seed=4)
    loop = play_episodes(lab, spec, 3, seed=4, effects=NO_EFFECT)
    assert [(e.outcome, e.steps) for e in loop.episodes] == [(e.outcome, e.steps) for e in simulator.episodes]


def test_the_json_holds_the_rates_with_their_intervals(tmp_path, capsys):
    lab = json.loads(LAB.path.read_text()) | {"time_limit_s": 5.0}
    (tmp_path / "lab.json").write_text(json.dumps(lab))
    out = tmp_path / "runs" / "virtual.json"
    code = main(["robots", "--simulate", "--lab", str(tmp_path / "lab.json"), "--episodes", "3", "--seed", "2",
                 "--controller", "apf", "--json", str(out), "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "robot loop on the virtual clock, 3 episodes (seed 2)" in printed and "x real time" in printed
    report = json.loads(out.read_text())
    assert report["episodes"] == 3 and report["seed"] == 2 and len(report["per_episode"]) == 3
    for outcome in ("success", "collision", "timeout"):
        rate = report[outcome]
        assert rate["rate"] == rate["count"] / 3 and 0.0 <= rate["ci95"][0] <= rate["rate"] <= rate["ci95"][1] <= 1.0
    assert sum(report[o]["count"] for o in ("success", "collision", "timeout")) == 3
    assert report["effects"] == {"turn_dynamics": True, "tracking": True, "loop_hz": None}
    assert report["turn_aware"] is False
    assert report["simulated_s"] > 3 * 1.0 and report["speed_factor"] > 1.0


def test_a_real_time_run_is_placed_in_the_reports_statistics(tmp_path):
    rate = {"count": 2, "rate": 2 / 3, "ci95": [0.21, 0.94]}
    row = {"row": "robot loop", "controller": "policy", "lab": "simulated-lab", "episodes": 3, "seed": 0,
           "dt_s": 1 / 15, "success": rate, "collision": rate | {"count": 0}, "timeout": rate | {"count": 1},
           "per_episode": ["success", "timeout", "success"], "per_episode_steps": [150, 1500, 300]}
    path = tmp_path / "report.json"
    path.write_text(json.dumps({"rows": [row | {"row": "no effect", "per_episode_steps": [1, 1, 1]}, row]}))
    run = {"controller": "policy", "lab": "simulated-lab", "seed": 0, "outcome": "success", "duration_s": 15.0}
    lines = standing(run, path).splitlines()
    assert lines[0].startswith("in the sim-to-real report (3 episodes of seed 0")
    # Its captures took 10 and 20 s: this one of 15 s beats half of them; episode 0 took 10 s.
    assert lines[-2:] == ["  this capture took 15.0 s; the report's took 10-20 s, median 15 s, and 50 % of them longer",
                          "  this start is the report's episode 0, which ended in success after 10.0 s there"]
    assert standing(run | {"controller": "apf"}, path) is None
    assert standing(run, tmp_path / "missing.json") is None


def test_an_error_in_the_loop_is_raised_and_every_robot_stopped():
    played = virtual_episode(LAB, FixedApf(0.15, 0.5), APF_ENV, 0, 0)
    played.session.on_tick = lambda s: s.backend.ticks == 10 and 1 / 0
    with pytest.raises(ZeroDivisionError):
        played.play()
    robots = played.robots.robots.values()
    assert {r.state for r in robots} == {RobotState.STOPPED} and all(r.speed_mps == 0.0 for r in robots)


def test_ctrl_c_stops_the_episodes_and_keeps_those_played(monkeypatch):
    play = VirtualEpisode.play

    def interrupted_in_episode_1(self):
        if self.episode == 1:
            self.session.on_tick = lambda s: s.backend.ticks == 5 and os.kill(os.getpid(), signal.SIGINT)
        return play(self)

    monkeypatch.setattr(VirtualEpisode, "play", interrupted_in_episode_1)
    with pytest.raises(EvaluationInterrupted) as stop:
        play_episodes(SHORT, ControllerSpec("apf"), 3, seed=1)
    assert [e.episode for e in stop.value.result.episodes] == [0] and stop.value.result.interrupted


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "2"], "--episodes needs --simulate"),
    (["--simulate", "--episodes", "2", "--fault", "noise"], "without --fault, --view and --duration"),
    (["--simulate", "--episodes", "2", "--duration", "3"], "without --fault, --view and --duration"),
    (["--simulate", "--episodes", "2", "--lab", "example-lab"], "cameras ['left', 'right'] of lab 'example-lab' are real"),
    (["--simulate", "--episodes", "0"], "--episodes"),
])
def test_bad_arguments_and_real_cameras_are_refused(argv, message, capsys):
    try:
        code = main(["robots", *argv, "--controller", "apf", "--quiet"])
    except SystemExit as exit_:  # argparse refuses a bad value itself
        code = exit_.code
    assert code != 0 and message in capsys.readouterr().err


def test_the_policy_alone_captures_in_most_runs_of_the_staged_scene():
    # Since the evader senses walls as the release does (issue 27), the policy alone captures
    # from the staged start in 33 ticks (2.2 s) in 14 of these 20 episodes; in the others a first
    # pass misses and a pursuer touches a captured teammate. In real time (a slow test until
    # December) the same claim failed in CI, 4 of 10, where an idle machine had 8 of 10: the
    # loop's timing moved with the host's load. On the virtual clock it does not.
    result = play_episodes(staged_lab(), ControllerSpec("policy", policy="default"), episodes=20)
    outcomes = [e.outcome for e in result.episodes]
    assert outcomes.count("success") >= 10 and set(outcomes) <= {"success", "collision"}, outcomes
    assert {e.steps for e in result.episodes if e.outcome == "success"} <= set(range(30, 40))


def test_the_endgame_planner_works_without_its_time_budget_on_the_virtual_clock():
    # The budget counts real time: what the planner did in a tick would depend on the machine.
    shield, endgame = virtual_layers(LAB)
    assert endgame.step_budget_s is None and (shield, endgame.margin_m) == (layers_for(LAB)[0], layers_for(LAB)[1].margin_m)


def test_effects_and_timing_are_checked():
    with pytest.raises(ValueError, match="loop_hz must be in"):
        Effects(loop_hz=0.5)
    with pytest.raises(ValueError, match="command_delay_s must be in"):
        VirtualTiming(command_delay_s=-0.001)


def test_the_loop_plays_a_scan_layout_policy_as_the_paper_policy_it_was_widened_from(tmp_path):
    from dacoop.control.policy import load_policy, save_checkpoint, widen

    wide = widen(load_policy("default"), "scan", "dacoop-side")
    save_checkpoint(tmp_path / "wide.pt", wide.network, wide.metadata)
    lab = load_lab("simulated-lab")
    paper, scan = (play_episodes(lab, ControllerSpec("policy", policy=policy), episodes=2, seed=3)
                   for policy in ("default", str(tmp_path / "wide.pt")))
    # It reads the scan layout (a paper-layout environment would be refused) and chooses as
    # the paper policy does, so the same starts end the same way.
    assert [(e.outcome, e.steps) for e in scan.episodes] == [(e.outcome, e.steps) for e in paper.episodes]
