"""Odometry (section 11.7, spec notes): exact integration on constant (v, omega), the fallback as omega -> 0, ticks."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D
from stack.core.odometry import INT32_MOD, Calibration, TickOdometry, step_euler, step_exact, step_rk2, tick_delta


def arc(pose: Pose2D, v: float, omega: float, t: float) -> Pose2D:
    """Closed-form unicycle motion under constant (v, omega) for time t (omega != 0)."""
    th = pose.theta + omega * t
    return Pose2D(pose.x + v / omega * (math.sin(th) - math.sin(pose.theta)),
                  pose.y - v / omega * (math.cos(th) - math.cos(pose.theta)), th)


@pytest.mark.parametrize("v, omega", [(0.5, 0.3), (-0.4, 1.7), (0.2, -2.5), (1.0, 1e-3)])
def test_exact_matches_closed_form_arc(v, omega):
    pose, ts, n = Pose2D(0.4, -0.2, 0.9), 0.01, 2000
    for _ in range(n):
        pose = step_exact(pose, v * ts, omega * ts)
    expected = arc(Pose2D(0.4, -0.2, 0.9), v, omega, n * ts)
    assert abs(pose.x - expected.x) < 1e-9
    assert abs(pose.y - expected.y) < 1e-9
    assert abs(math.remainder(pose.theta - expected.theta, 2 * math.pi)) < 1e-9


def test_exact_is_smooth_as_omega_goes_to_zero():
    # No blow-up at dtheta = 0 and continuity with the straight line and with RK2 as dtheta -> 0.
    pose = Pose2D(1.0, 2.0, 0.5)
    straight = step_exact(pose, 0.01, 0.0)
    assert math.isclose(straight.x, 1.0 + 0.01 * math.cos(0.5), abs_tol=1e-15)
    for dth in (1e-3, 1e-5, 1e-8, 1e-12):
        exact, rk2 = step_exact(pose, 0.01, dth), step_rk2(pose, 0.01, dth)
        # the two differ by ds * dtheta^2 / 24 at most
        assert abs(exact.x - rk2.x) <= 0.01 * dth**2 / 24 + 1e-17
        assert abs(exact.y - rk2.y) <= 0.01 * dth**2 / 24 + 1e-17


def test_euler_and_rk2_converge_to_exact():
    v, omega, t = 0.5, 1.0, 2.0
    expected = arc(Pose2D(0, 0, 0), v, omega, t)
    errors = {}
    for name, step in (("euler", step_euler), ("rk2", step_rk2)):
        errs = []
        for n in (100, 200):
            pose = Pose2D(0, 0, 0)
            for _ in range(n):
                pose = step(pose, v * t / n, omega * t / n)
            errs.append(math.hypot(pose.x - expected.x, pose.y - expected.y))
        errors[name] = errs
    assert 1.8 < errors["euler"][0] / errors["euler"][1] < 2.2  # first order
    assert 3.6 < errors["rk2"][0] / errors["rk2"][1] < 4.4  # second order


@given(st.integers(-(2**31), 2**31 - 1), st.integers(-50_000, 50_000))
def test_tick_delta_across_int32_wrap(start, delta):
    wrapped = (start + delta + 2**31) % INT32_MOD - 2**31
    assert tick_delta(wrapped, start) == delta


def test_tick_odometry_on_a_constant_arc_is_exact():
    drive, cpt = DiffDrive(0.05, 0.30), 81920.0
    odo = TickOdometry(drive, cpt, "exact")
    # 40 counts left, 60 counts right per 10 ms: constant wheel speeds, so the motion is an exact arc.
    for k in range(1001):
        assert odo.update(40 * k, 60 * k, 0.01 * k)
    dphi = 2 * math.pi / cpt
    ds, dth = drive.increments(40 * dphi, 60 * dphi)
    expected = arc(Pose2D(0, 0, 0), ds / 0.01, dth / 0.01, 10.0)
    assert abs(odo.pose.x - expected.x) < 1e-9
    assert abs(odo.pose.y - expected.y) < 1e-9
    assert math.isclose(odo.twist.v, ds / 0.01, rel_tol=1e-9)


def test_tick_odometry_rejects_stale_stamps():
    odo = TickOdometry(DiffDrive(0.05, 0.3), 81920.0)
    assert odo.update(0, 0, 1.0)
    assert odo.update(100, 100, 1.01)
    before = odo.pose
    assert not odo.update(5000, 5000, 1.01)
    assert not odo.update(5000, 5000, 0.5)
    assert odo.pose == before


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="euler"):
        TickOdometry(DiffDrive(0.05, 0.3), 81920.0, "magic")


def test_calibration_multipliers_enter_11_14():
    drive, cpt = DiffDrive(0.05, 0.30), 81920.0
    nominal = TickOdometry(drive, cpt)
    scaled = TickOdometry(drive, cpt, calibration=Calibration(left_radius=1.02, right_radius=0.98, separation=1.05))
    for odo in (nominal, scaled):
        odo.update(0, 0, 0.0)
        odo.update(1000, 3000, 0.01)
    dphi = 2 * math.pi / cpt
    ds = (0.05 * 0.98 * 3000 * dphi + 0.05 * 1.02 * 1000 * dphi) / 2
    dth = (0.05 * 0.98 * 3000 * dphi - 0.05 * 1.02 * 1000 * dphi) / (0.30 * 1.05)
    assert scaled.pose == pytest.approx(tuple(step_exact(Pose2D(0, 0, 0), ds, dth)), abs=1e-15)
    assert scaled.pose != pytest.approx(tuple(nominal.pose), abs=1e-6)
    with pytest.raises(ValueError, match="calibration"):
        TickOdometry(drive, cpt, calibration=Calibration(separation=0.0))


def test_error_order_slopes_of_euler_and_rk2():
    # log-log slope of the final position error against T_s on a constant (v, omega) arc: 1 for Euler, 2 for RK2
    import numpy as np

    v, omega, t = 0.5, 1.0, 2.0
    expected = arc(Pose2D(0, 0, 0), v, omega, t)
    steps = np.array([50, 100, 200, 400, 800])
    for step, order in ((step_euler, 1.0), (step_rk2, 2.0)):
        errs = []
        for n in steps:
            pose = Pose2D(0, 0, 0)
            for _ in range(n):
                pose = step(pose, v * t / n, omega * t / n)
            errs.append(math.hypot(pose.x - expected.x, pose.y - expected.y))
        slope = np.polyfit(np.log(t / steps), np.log(errs), 1)[0]
        assert abs(slope - order) < 0.05, (step.__name__, slope)
