"""The cubic Cartesian planner of section 11.5.3: boundary poses, v~ at the ends, the nonholonomic constraint (11.40)
along the path, and the inputs it refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.core.cartesian_polynomial import PlanningError, plan_cubic
from stack.core.geometry import Pose2D


@pytest.mark.parametrize("k", [5.0, 3.0, -5.0])
def test_cubic_path_hits_boundary_poses_and_is_admissible(k):
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, math.pi / 2)
    path = plan_cubic(start, goal, k)
    x, y = path.position(np.array([0.0, 1.0]))
    assert (x[0], y[0], x[1], y[1]) == pytest.approx((0.0, 0.0, 2.0, 1.0), abs=1e-12)
    th = path.orientation(np.array([0.0, 1.0]))
    assert math.remainder(th[0] - start.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert math.remainder(th[1] - goal.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    v, _ = path.geometric_inputs(np.array([0.0, 1.0]))
    assert v == pytest.approx([k, k])  # v~(0) = k_i, v~(1) = k_f (section 11.5.3)
    # nonholonomic constraint x' sin(theta) - y' cos(theta) = 0 along the path (11.40)
    s = np.linspace(0, 1, 501)
    dx, dy, _, _ = path.derivatives(s)
    theta = path.orientation(s)
    assert np.max(np.abs(dx * np.sin(theta) - dy * np.cos(theta))) < 1e-9


def test_cubic_path_refuses_mixed_signs():
    with pytest.raises(PlanningError, match="same sign"):
        plan_cubic(Pose2D(0, 0, 0), Pose2D(1, 1, 0), 2.0, -2.0)
    with pytest.raises(PlanningError, match="non-finite"):
        plan_cubic(Pose2D(0, 0, 0), Pose2D(math.nan, 1, 0), 2.0)
