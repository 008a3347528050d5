"""The real-robot operator controls of the live view: e-stop and teleop commands."""

import math

import numpy as np
import pytest

from dacoop import PursuitEnv
from dacoop.viewer.live import LiveView, OperatorControls


def test_take_over_turn_stop_release():
    env = PursuitEnv("training", 3)
    env.reset(seed=0)
    snap = env.snapshot()  # everyone faces +y
    sent, released = [], []
    c = OperatorControls(3, lambda a, h: sent.append((a, h)), released.append, lambda: snap)
    c.send()
    assert sent == []  # nobody taken over: nothing sent
    c.take_over("pursuer 1")
    c.send()
    assert sent[-1][0] == 1 and sent[-1][1] == pytest.approx((0.0, 1.0))
    c.turn(-1)  # 15 degrees to the right of +y
    c.send()
    a = math.radians(75)
    assert sent[-1][1] == pytest.approx((math.cos(a), math.sin(a)))
    c.toggle()
    c.send()
    assert sent[-1][1] == (0.0, 0.0)
    c.take_over("evader")
    assert released == [1]
    c.send()
    assert sent[-1][0] == "evader" and np.allclose(sent[-1][1], (0.0, 1.0))
    c.take_over("nobody")
    assert released == [1, "evader"]


def test_live_view_builds_the_controls():
    view = LiveView("127.0.0.1", 0)
    try:
        view.add_operator_controls(2, lambda: None, lambda a, h: None, lambda a: None)
        assert view.client_count == 0
    finally:
        view.close()
