"""The speed limiter: wheel, linear and angular bounds that scale a twist as a whole, so its curvature is kept,
over the whole finite float range."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Twist2D
from stack.core.speed_limiter import SpeedLimits, limit

DRIVE = DiffDrive(0.05, 0.30)
LIMITS = SpeedLimits(0.5, 2.0, 10.0)


@given(st.floats(-5, 5), st.floats(-10, 10))
def test_limiter_keeps_curvature_and_bounds(v, omega):
    tw, wheels, scale = limit(Twist2D(v, omega), DRIVE, LIMITS)
    assert abs(tw.v) <= LIMITS.v_max + 1e-12 and abs(tw.omega) <= LIMITS.omega_max + 1e-12
    assert max(abs(wheels.left), abs(wheels.right)) <= LIMITS.wheel_max + 1e-9
    assert 0 < scale <= 1
    assert tw.v == pytest.approx(v * scale) and tw.omega == pytest.approx(omega * scale)
    back = DRIVE.twist(wheels)
    assert back.v == pytest.approx(tw.v, abs=1e-9) and back.omega == pytest.approx(tw.omega, abs=1e-9)


@given(st.floats(allow_nan=False, allow_infinity=False), st.floats(allow_nan=False, allow_infinity=False))
def test_limiter_bounds_every_finite_twist_and_keeps_its_signs(v, omega):
    """The whole finite range, 1e308 included: finite, within every bound, never reversing a component."""
    tw, wheels, scale = limit(Twist2D(v, omega), DRIVE, LIMITS)
    assert all(math.isfinite(x) for x in (*tw, *wheels, scale))
    assert abs(tw.v) <= LIMITS.v_max * (1 + 1e-12) and abs(tw.omega) <= LIMITS.omega_max * (1 + 1e-12)
    assert max(abs(wheels.left), abs(wheels.right)) <= LIMITS.wheel_max * (1 + 1e-9)
    assert 0 <= scale <= 1
    assert tw.v * v >= 0 and tw.omega * omega >= 0  # scaled, never flipped
    if abs(v) > 1.0 and abs(omega) > 1.0:  # both well above the limits' resolution: the curvature is kept
        assert tw.omega / tw.v == pytest.approx(omega / v, rel=1e-9)


def test_limiter_turns_nan_into_zero():
    tw, wheels, scale = limit(Twist2D(math.nan, 1.0), DRIVE, LIMITS)
    assert tw == Twist2D(0.0, 0.0) and wheels == (0.0, 0.0) and scale == 0.0
