"""ControlCore, the pure step of the control process: on any finite input, from every controller, finite wheel speeds
within the limits."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from stack.control import ControlCore, Planned, Tick
from stack.core.reference import from_trajectory
from stack.core.trajectory import Trajectory
from trundle import msgs
from trundle.config import load_config
from trundle.fast_cdr import PlanarOdometry
from trundle.transport import Counter

FINITE = st.floats(allow_nan=False, allow_infinity=False)


@given(st.sampled_from(["posture", "cartesian", "nonlinear", "approx_linearization", "io_linearization"]),
       FINITE, FINITE, FINITE, FINITE, FINITE, FINITE)
def test_a_control_tick_on_any_finite_input_commands_finite_bounded_wheel_speeds(name, x, y, th, gx, gy, gth):
    """The whole finite float range, 1e308 included, as pose, goal and trajectory: never an exception, never NaN."""
    cfg = load_config(None, [f"control.controller={name}"])
    core = ControlCore(cfg, Counter())
    odom = PlanarOdometry.from_msg(msgs.odometry(1000.0, "odom", "base_link", x, y, th, 0.0, 0.0))
    goal = msgs.pose_stamped(1000.0, "odom", gx, gy, gth)
    traj = Trajectory(np.array([0.0, 1.0]), np.array([gx, gx]), np.array([gy, gy]), np.array([gth, gth]),
                      np.array([x, x]), np.array([y, y]))  # v_d, w_d anything finite too
    planned = Planned(999_000_000_000, 999.0, from_trajectory(traj))
    out = core.step(Tick(1000.0, odom, True, planned, goal))
    left, right = out.wheels
    assert math.isfinite(left) and math.isfinite(right)
    assert max(abs(left), abs(right)) <= cfg.robot.max_wheel_speed * (1 + 1e-9)
