"""Cartesian regulation (11.78)(11.79), posture regulation (11.80)-(11.82): the parking manoeuvres of Figs. 11.19/11.20.

Both regulators with the chapter's gains, in pure simulation, from two starts chosen here: the goal ahead, and the
goal behind a robot facing away, which must back up, invert its motion once and drive in forward.
Details: docs/testing.md#test_regulation
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stack.core.cartesian_regulation import CartesianGains, CartesianRegulator, pointing_error
from stack.core.geometry import Pose2D, Twist2D
from stack.core.posture_regulation import PostureGains, PostureRegulator, polar_error
from stack.core.simulate import SimResult, simulate

CARTESIAN_GAINS = CartesianGains(1.0, 3.0)  # Fig. 11.19
POSTURE_GAINS = PostureGains(1.0, 2.5, 3.0)  # Fig. 11.20
GOAL = Pose2D(0.0, 0.0, 0.0)
START_AHEAD = Pose2D(-2.0, 1.5, 0.0)
START_AWAY = Pose2D(-2.0, -1.5, math.pi)
STARTS = {"ahead": START_AHEAD, "away": START_AWAY}
DURATION = 30.0  # [s]
TINY_V = 1e-3  # [m/s]: below this the commanded v is not counted as motion
INVERSIONS = {"ahead": 0, "away": 1}  # the chapter: at most one, 'like in the second manoeuvre'


@functools.cache
def run(regulator: str, start: str) -> SimResult:
    if regulator == "cartesian":
        cartesian = CartesianRegulator(CARTESIAN_GAINS)
        return simulate(lambda _t, pose: cartesian.control(pose, GOAL), STARTS[start], DURATION)
    # tolerances far inside the 1 cm / 1 degree of the check, so the control law, not the arrival stop, is tested
    posture = PostureRegulator(POSTURE_GAINS, position_tolerance=1e-4, heading_tolerance=math.radians(0.01))
    return simulate(lambda _t, pose: posture.update(pose, GOAL).twist, STARTS[start], DURATION)


def motion_inversions(v: np.ndarray) -> tuple[int, float]:
    """Sign changes of the commanded v while |v| > TINY_V, and the last such v (> 0: the final approach is forward)."""
    moving = v[np.abs(v) > TINY_V]
    return int(np.count_nonzero(np.diff(np.sign(moving)) != 0)), float(moving[-1])


CASES = [(r, s) for r in ("cartesian", "posture") for s in STARTS]


# --- (11.78), (11.79): the control law ------------------------------------------------------------------------------

def test_cartesian_law_11_78_11_79_on_worked_poses():
    reg = CartesianRegulator(CartesianGains(1.0, 3.0))
    # at (-1, 0) facing +x the goal is dead ahead: v = -k1 x = 1, no pointing error
    assert reg.control(Pose2D(-1.0, 0.0, 0.0), GOAL) == pytest.approx((1.0, 0.0), abs=1e-12)
    # at (0, -1) facing +x the goal is abeam to the left: no sagittal projection, pointing error +pi/2
    assert reg.control(Pose2D(0.0, -1.0, 0.0), GOAL) == pytest.approx((0.0, 3.0 * math.pi / 2), abs=1e-12)
    # at (1, 0) facing +x the goal is straight behind: back up (v = -1) and turn by the wrapped error pi
    assert reg.control(Pose2D(1.0, 0.0, 0.0), GOAL) == pytest.approx((-1.0, 3.0 * math.pi), abs=1e-12)
    # a heading 2 pi away gives the same command: the pointing error is wrapped to (-pi, pi]
    assert reg.control(Pose2D(0.0, -1.0, 4 * math.pi), GOAL) == pytest.approx((0.0, 3.0 * math.pi / 2), abs=1e-12)


def test_cartesian_law_commands_zero_at_the_goal_where_atan2_in_11_79_is_undefined():
    assert pointing_error(Pose2D(0.5, -0.2, 1.0), 0.5, -0.2) is None
    assert CartesianRegulator(CARTESIAN_GAINS).control(Pose2D(0.5, -0.2, 1.0), (0.5, -0.2)) == Twist2D(0.0, 0.0)


@pytest.mark.parametrize("gains", [CartesianGains(0.0, 3.0), CartesianGains(1.0, -3.0)])
def test_cartesian_regulator_refuses_non_positive_gains_11_78_11_79(gains):
    with pytest.raises(ValueError):
        CartesianRegulator(gains)


coord = st.floats(-20.0, 20.0, allow_nan=False)
angle = st.floats(-10.0, 10.0, allow_nan=False)


@given(x=coord, y=coord, theta=angle, gx=coord, gy=coord, g_theta=angle)
def test_cartesian_law_for_any_goal_is_the_origin_law_on_the_relative_position(x, y, theta, gx, gy, g_theta):
    reg = CartesianRegulator(CARTESIAN_GAINS)
    shifted = reg.control(Pose2D(x - gx, y - gy, theta), GOAL)
    assert reg.control(Pose2D(x, y, theta), Pose2D(gx, gy, g_theta)) == pytest.approx(shifted, abs=1e-9)
    assert reg.control(Pose2D(x, y, theta), (gx, gy)) == pytest.approx(shifted, abs=1e-9)  # goal heading ignored


@given(x=coord, y=coord, theta=angle)
def test_cartesian_law_makes_v_dot_negative_semidefinite_11_78(x, y, theta):
    # V = (x^2 + y^2) / 2 along (11.13): V' = v (x cos(theta) + y sin(theta)) = -k1 (x cos(theta) + y sin(theta))^2
    tw = CartesianRegulator(CARTESIAN_GAINS).control(Pose2D(x, y, theta), GOAL)
    projection = x * math.cos(theta) + y * math.sin(theta)
    v_dot = tw.v * projection
    assert v_dot <= 0.0
    assert v_dot == pytest.approx(-CARTESIAN_GAINS.k1 * projection**2, rel=1e-9, abs=1e-12)
    assert abs(tw.omega) <= CARTESIAN_GAINS.k2 * math.pi + 1e-12


# --- Fig. 11.19: Cartesian regulation, k1 = 1, k2 = 3 ----------------------------------------------------------------

@pytest.mark.parametrize("start", list(STARTS))
def test_cartesian_regulation_fig_11_19_ends_within_1_cm(start):
    final = run("cartesian", start).final
    assert math.hypot(final.x - GOAL.x, final.y - GOAL.y) < 0.01


@pytest.mark.parametrize("start", list(STARTS))
def test_cartesian_regulation_fig_11_19_never_moves_away_from_the_goal_11_78(start):
    r = run("cartesian", start)
    distance = np.hypot(r.x - GOAL.x, r.y - GOAL.y)
    # V' <= 0 in continuous time; the 50 Hz hold lets the distance grow by ~14 um in the one control period where the
    # sagittal projection changes sign (the motion inversion of START_AWAY), nowhere else
    assert np.all(np.diff(distance) <= 1e-4)
    assert np.count_nonzero(np.diff(distance) > 1e-9) <= INVERSIONS[start]


def test_cartesian_regulation_fig_11_19_final_heading_depends_on_the_approach_direction():
    headings = [run("cartesian", s).final.theta for s in STARTS]
    assert abs(math.remainder(headings[0] - headings[1], 2 * math.pi)) > math.radians(30.0)


# --- Fig. 11.20: posture regulation, k1 = 1, k2 = 2.5, k3 = 3, same starts -------------------------------------------

@pytest.mark.parametrize("start", list(STARTS))
def test_posture_regulation_fig_11_20_ends_within_1_cm_and_1_degree_11_81_11_82(start):
    final = run("posture", start).final
    assert math.hypot(final.x - GOAL.x, final.y - GOAL.y) < 0.01
    assert abs(math.remainder(final.theta - GOAL.theta, 2 * math.pi)) < math.radians(1.0)


@pytest.mark.parametrize("start", list(STARTS))
def test_posture_regulation_fig_11_20_lyapunov_function_never_increases_11_80_11_82(start):
    # V = (rho^2 + gamma^2 + k3 delta^2) / 2, V' = -k1 cos^2(gamma) rho^2 - k2 gamma^2 <= 0
    r = run("posture", start)
    errors = [polar_error(Pose2D(float(x), float(y), float(th)), GOAL) for x, y, th in zip(r.x, r.y, r.theta,
                                                                                            strict=True)]
    V = np.array([(e.rho**2 + e.gamma**2 + POSTURE_GAINS.k3 * e.delta**2) / 2 for e in errors])
    assert np.all(np.diff(V) <= 1e-6)
    assert V[-1] < 1e-6 * V[0]


# --- both: 'the final approach is always in forward motion, with at most one motion inversion' ----------------------

@pytest.mark.parametrize(("regulator", "start"), CASES)
def test_final_approach_is_forward_with_at_most_one_motion_inversion_figs_11_19_11_20(regulator, start):
    inversions, last_v = motion_inversions(run(regulator, start).v)
    assert last_v > 0.0
    assert inversions <= 1
    assert inversions == INVERSIONS[start]  # none when the goal starts ahead, one from behind facing away
