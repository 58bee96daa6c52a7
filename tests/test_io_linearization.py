"""Input/output linearization (11.74)-(11.77) and the square of Figs. 11.16/11.17, in pure simulation.

The chapter's square (side 4 m, k1 = k2 = 2, b = 0.75 m and b = 0.2 m) traced by point B, at a speed and from a start
chosen here.
Details: docs/testing.md#test_io_linearization
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stack.core.geometry import Pose2D
from stack.core.io_linearization import (
    IOLinearizationController,
    IOLinearizationGains,
    PointReference,
    linearizing_input,
    output_velocity,
    point_b,
)
from stack.core.simulate import SimResult, simulate

SIDE = 4.0  # [m]
SPEED = 1.0  # [m/s], see docs/testing.md#test_io_linearization
CORNERS = ((0.0, 0.0), (SIDE, 0.0), (SIDE, SIDE), (0.0, SIDE))
DIRECTIONS = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))
GAINS = IOLinearizationGains(2.0, 2.0)
START = Pose2D(-0.5, -1.0, 0.0)
LAPS = 2
TRANSIENT = 3.0  # [s]: the B error is exp(-2 t) times its initial ~1.1 m, under 3 mm by then


def square_reference(t: float) -> PointReference:
    """B's reference: the square of side SIDE at constant SPEED, counter-clockwise from (0, 0) along +x, periodic.

    Piecewise linear in t; the velocity jumps by 90 degrees at each corner (at a corner the next side's velocity).
    """
    perimeter = 4.0 * SIDE
    travelled = (SPEED * t) % perimeter
    side = min(int(travelled // SIDE), 3)
    along = travelled - side * SIDE
    (cx, cy), (dx, dy) = CORNERS[side], DIRECTIONS[side]
    return PointReference(cx + along * dx, cy + along * dy, SPEED * dx, SPEED * dy)


def distance_to_square(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance of each point to the square's boundary (the polyline through CORNERS)."""
    out = np.full(x.shape, np.inf)
    for (ax, ay), (bx, by) in zip(CORNERS, CORNERS[1:] + CORNERS[:1], strict=True):
        vx, vy = bx - ax, by - ay
        s = np.clip(((x - ax) * vx + (y - ay) * vy) / (vx * vx + vy * vy), 0.0, 1.0)
        out = np.minimum(out, np.hypot(x - ax - s * vx, y - ay - s * vy))
    return out


@functools.cache
def square_run(b: float) -> SimResult:
    controller = IOLinearizationController(b, GAINS)
    return simulate(lambda t, pose: controller.control(pose, square_reference(t)), START, LAPS * 4 * SIDE / SPEED)


def b_error(run: SimResult, b: float) -> np.ndarray:
    ref = np.array([square_reference(float(t))[:2] for t in run.t])
    return np.hypot(run.x + b * np.cos(run.theta) - ref[:, 0], run.y + b * np.sin(run.theta) - ref[:, 1])


def after_transient(run: SimResult) -> np.ndarray:
    return run.t >= TRANSIENT


# --- the square reference used by the tests ---------------------------------------------------------------------------

def test_square_reference_visits_the_corners_every_side_over_speed_and_closes_the_lap():
    for k, corner in enumerate((*CORNERS, CORNERS[0])):
        ref = square_reference(k * SIDE / SPEED)
        assert (ref.x, ref.y) == pytest.approx(corner, abs=1e-12)
    for t in np.linspace(0.0, 2 * 4 * SIDE / SPEED, 997):
        ref = square_reference(float(t))
        assert math.hypot(ref.xdot, ref.ydot) == pytest.approx(SPEED)  # constant speed, also at the corners
        assert distance_to_square(np.array([ref.x]), np.array([ref.y]))[0] == pytest.approx(0.0, abs=1e-12)


def test_square_reference_velocity_is_the_derivative_of_its_position_between_corners():
    h = 1e-6
    for t in (0.3, 2.0, 5.5, 9.9, 13.1, 19.7):
        a, b = square_reference(t - h), square_reference(t + h)
        ref = square_reference(t)
        assert ((b.x - a.x) / (2 * h), (b.y - a.y) / (2 * h)) == pytest.approx((ref.xdot, ref.ydot), abs=1e-6)


# --- (11.74), (11.75): the outputs and the input transformation -----------------------------------------------------

def test_point_b_lies_on_the_sagittal_axis_ahead_for_positive_b_and_behind_for_negative_b():
    pose = Pose2D(1.0, 2.0, math.pi / 2)
    assert point_b(pose, 0.75) == pytest.approx((1.0, 2.75))
    assert point_b(pose, -0.2) == pytest.approx((1.0, 1.8))


def test_input_transformation_is_the_chapters_inverse_of_t_11_74_worked_example():
    # theta = pi/2, b = 0.5: T^-1 = [[0, 1], [-2, 0]], so u = (1, 0) gives v = 0, omega = -2 and u = (0, 1) gives v = 1
    assert linearizing_input(math.pi / 2, 1.0, 0.0, 0.5) == pytest.approx((0.0, -2.0), abs=1e-12)
    assert linearizing_input(math.pi / 2, 0.0, 1.0, 0.5) == pytest.approx((1.0, 0.0), abs=1e-12)


finite = st.floats(-10.0, 10.0, allow_nan=False)


@given(theta=st.floats(-10.0, 10.0), u1=finite, u2=finite,
       b=st.one_of(st.floats(0.05, 2.0), st.floats(-2.0, -0.05)))
def test_input_transformation_gives_integrator_outputs_and_the_theta_equation_of_11_75(theta, u1, u2, b):
    twist = linearizing_input(theta, u1, u2, b)
    assert output_velocity(theta, twist, b) == pytest.approx((u1, u2), abs=1e-9)  # y1' = u1, y2' = u2
    assert twist.omega == pytest.approx((u2 * math.cos(theta) - u1 * math.sin(theta)) / b, abs=1e-9)


@pytest.mark.parametrize(("b", "gains"), [(0.0, GAINS), (math.nan, GAINS), (0.5, IOLinearizationGains(0.0, 2.0)),
                                          (0.5, IOLinearizationGains(2.0, -1.0))])
def test_controller_refuses_b_zero_where_t_11_74_is_singular_and_non_positive_gains_11_76_11_77(b, gains):
    with pytest.raises(ValueError):
        IOLinearizationController(b, gains)


# --- (11.76), (11.77): decoupled exponential convergence ------------------------------------------------------------

def test_b_error_components_decay_exponentially_and_decoupled_11_76_11_77():
    # A fixed reference point (non-persistent, allowed here), k1 = 1, k2 = 3, controller at 1 kHz to approach
    # continuous time: e_x(t) = e_x(0) exp(-t), e_y(t) = e_y(0) exp(-3 t), each independent of the other.
    b, goal = 0.5, PointReference(1.0, 0.5, 0.0, 0.0)
    controller = IOLinearizationController(b, IOLinearizationGains(1.0, 3.0))
    for start in (Pose2D(0.0, 0.0, 0.3), Pose2D(1.0 - b, 0.0, 0.0)):  # the second starts with e_x = 0
        run = simulate(lambda _t, pose: controller.control(pose, goal), start, 1.0, control_dt=0.001)
        ex = goal.x - (run.x + b * np.cos(run.theta))
        ey = goal.y - (run.y + b * np.sin(run.theta))
        assert ey[-1] == pytest.approx(ey[0] * math.exp(-3.0), rel=0.01)
        if ex[0] == 0.0:  # only the zero-order hold couples the components, by < 0.1 % of e_y(0) here
            assert np.max(np.abs(ex)) < 1e-3 * abs(ey[0])
        else:
            assert ex[-1] == pytest.approx(ex[0] * math.exp(-1.0), rel=0.01)


# --- Figs. 11.16 / 11.17: the square -------------------------------------------------------------------------------

@pytest.mark.parametrize("b", [0.75, 0.2])
def test_square_fig_11_16_11_17_point_b_tracks_within_5_cm_after_the_transient(b):
    run = square_run(b)
    error = b_error(run, b)
    assert error[0] > 0.5  # there is a transient to speak of
    assert np.max(error[after_transient(run)]) < 0.05


def test_square_fig_11_17_b_0_2_needs_clearly_higher_peak_omega_at_the_corners_than_fig_11_16_b_0_75():
    peaks = {b: float(np.max(np.abs(square_run(b).w[after_transient(square_run(b))]))) for b in (0.75, 0.2)}
    assert peaks[0.2] > 2.0 * peaks[0.75]
    for b, peak in peaks.items():
        # at a 90 degree corner B's velocity turns perpendicular to the heading: omega = |u| / b = v_d / b
        assert peak == pytest.approx(SPEED / b, rel=0.05)


def test_square_smaller_b_keeps_the_contact_point_closer_to_the_square():
    worst = {}
    for b in (0.75, 0.2):
        run = square_run(b)
        m = after_transient(run)
        worst[b] = float(np.max(distance_to_square(run.x[m], run.y[m])))
        assert worst[b] < b + 0.05  # the contact point is b behind B, and B is within 5 cm of the square
    assert worst[0.2] < 0.5 * worst[0.75]  # cuts the corners less: the 'smoothed' trajectory of Fig. 11.16


@pytest.mark.parametrize("b", [0.75, 0.2])
def test_square_corners_are_taken_on_the_move_without_stopping(b):
    run = square_run(b)
    m = after_transient(run)
    dt = float(run.t[1] - run.t[0])
    # B keeps its constant speed through every corner ...
    b_x, b_y = run.x + b * np.cos(run.theta), run.y + b * np.sin(run.theta)
    b_speed = np.hypot(np.diff(b_x), np.diff(b_y)) / dt
    assert np.all(np.abs(b_speed[m[:-1]] - SPEED) < 0.05 * SPEED)
    # ... and the robot turns while driving: |v| dips at a corner (B's velocity is then across the sagittal axis)
    # but never stays near zero, as a stop-and-turn would
    slow = np.abs(run.v[m]) < 0.05 * SPEED
    longest, current = 0, 0
    for s in slow:
        current = current + 1 if s else 0
        longest = max(longest, current)
    assert longest * dt <= 0.1
    assert np.all(run.v[m] > -0.05 * SPEED)  # and never backs up
    corners_turned = np.abs(run.w[m]) > 0.5 * SPEED / b
    assert np.count_nonzero(np.diff(corners_turned.astype(int)) == 1) == 4 * LAPS  # every corner, t = 4, 8, ..., 32 s
