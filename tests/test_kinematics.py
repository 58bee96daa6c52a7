"""(11.14) differential drive, (11.23)/(11.24) chained form, and the angle wrap helper."""

import math

from hypothesis import given
from hypothesis import strategies as st

from stack.core.chained_form import (
    ChainedInputs,
    from_chained,
    inputs_from_unicycle,
    inputs_to_unicycle,
    to_chained,
)
from stack.core.diff_drive import DiffDrive, WheelSpeeds
from stack.core.geometry import Pose2D, Twist2D, wrap_angle

finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
DRIVE = DiffDrive(wheel_radius=0.05, wheel_separation=0.30)


def test_diff_drive_matches_11_14_by_hand():
    # omega_R = 12, omega_L = 8: v = r (12 + 8) / 2 = 0.5 m/s, omega = r (12 - 8) / d = 0.05 * 4 / 0.3 rad/s
    twist = DRIVE.twist(WheelSpeeds(left=8.0, right=12.0))
    assert math.isclose(twist.v, 0.5, rel_tol=1e-15)
    assert math.isclose(twist.omega, 0.05 * 4 / 0.3, rel_tol=1e-15)


@given(finite, finite)
def test_diff_drive_round_trip_11_14(v, omega):
    back = DRIVE.twist(DRIVE.wheel_speeds(Twist2D(v, omega)))
    assert math.isclose(back.v, v, abs_tol=1e-9)
    assert math.isclose(back.omega, omega, abs_tol=1e-9)


@given(finite, finite)
def test_wheels_round_trip_11_14(left, right):
    back = DRIVE.wheel_speeds(DRIVE.twist(WheelSpeeds(left, right)))
    assert math.isclose(back.left, left, abs_tol=1e-9)
    assert math.isclose(back.right, right, abs_tol=1e-9)


@given(finite, finite, angle)
def test_chained_coordinates_round_trip_11_23(x, y, theta):
    pose = Pose2D(x, y, theta)
    back = from_chained(to_chained(pose))
    assert math.isclose(back.x, x, abs_tol=1e-9)
    assert math.isclose(back.y, y, abs_tol=1e-9)
    assert back.theta == theta


@given(finite, finite, angle, finite, finite)
def test_chained_inputs_round_trip_11_24(x, y, theta, v, omega):
    z = to_chained(Pose2D(x, y, theta))
    back = inputs_to_unicycle(z, inputs_from_unicycle(z, Twist2D(v, omega)))
    assert math.isclose(back.v, v, abs_tol=1e-9)
    assert math.isclose(back.omega, omega, abs_tol=1e-12)


def test_chained_form_dynamics_11_24():
    # z1' = v1, z2' = v2, z3' = z2 v1: check by finite differences along the unicycle motion
    pose, u, h = Pose2D(0.3, -1.2, 0.7), ChainedInputs(0.4, -0.25), 1e-6
    z = to_chained(pose)
    tw = inputs_to_unicycle(z, u)
    moved = Pose2D(pose.x + h * tw.v * math.cos(pose.theta), pose.y + h * tw.v * math.sin(pose.theta),
                   pose.theta + h * tw.omega)
    z_next = to_chained(moved)
    assert math.isclose((z_next.z1 - z.z1) / h, u.v1, abs_tol=1e-5)
    assert math.isclose((z_next.z2 - z.z2) / h, u.v2, abs_tol=1e-5)
    assert math.isclose((z_next.z3 - z.z3) / h, z.z2 * u.v1, abs_tol=1e-5)


@given(st.floats(min_value=-1e3, max_value=1e3, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_minus_pi_maps_to_pi():
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi


@given(st.lists(st.floats(min_value=-1e3, max_value=1e3, allow_nan=False), min_size=1, max_size=20))
def test_wrap_angles_is_wrap_angle_elementwise(angles):
    from stack.core.geometry import wrap_angles

    out = wrap_angles(angles)
    assert all(-math.pi < w <= math.pi for w in out)
    for a, w in zip(angles, out, strict=True):
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a),
                                                                                      abs_tol=1e-9)


def test_backward_orientation_never_leaves_the_range():
    # (11.45) with k = 1: Atan2(-y', -x') for a tiny y' > 0 and x' > 0 rounds to -pi; it must come out as pi
    from stack.core.flat_outputs import orientation

    theta = orientation([1.0], [1e-300], k=1)
    assert theta[0] == math.pi
