"""The pure closed-loop simulator: RK4 of (11.13) against the exact arc, and zero-order hold of the controller."""

import math

import pytest

from stack.core.geometry import Pose2D, Twist2D
from stack.core.odometry import step_exact
from stack.core.simulate import simulate


def test_constant_twist_matches_the_exact_arc():
    res = simulate(lambda _t, _p: Twist2D(0.7, 0.4), Pose2D(1.0, -1.0, 0.2), duration=10.0)
    exact = step_exact(Pose2D(1.0, -1.0, 0.2), 0.7 * 10.0, 0.4 * 10.0)
    assert res.x[-1] == pytest.approx(exact.x, abs=1e-9)
    assert res.y[-1] == pytest.approx(exact.y, abs=1e-9)
    assert math.remainder(res.theta[-1] - exact.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert len(res.t) == 501 and res.t[-1] == pytest.approx(10.0)


def test_controller_is_sampled_at_its_own_rate():
    calls = []

    def ctrl(t, pose):
        calls.append(t)
        return Twist2D(1.0, 0.0)

    simulate(ctrl, Pose2D(0, 0, 0), duration=1.0, control_dt=0.1)
    assert calls == pytest.approx([0.1 * k for k in range(11)])
