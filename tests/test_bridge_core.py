"""Bridge pure pieces: wheel/motor unit conversions and left/right pairing of encoder frames."""

import math

import pytest

from bridge.wheel_state import LEFT, RIGHT, AxisUnits, WheelPairer


def test_units_round_trip_and_direction():
    u = AxisUnits(gear_ratio=10.0, direction=-1)
    assert u.wheel_rad(10.0) == pytest.approx(-2 * math.pi)  # 10 motor turns = 1 wheel turn, mirrored
    assert u.motor_turns(u.wheel_rad(3.7)) == pytest.approx(3.7)


def test_pairer_joins_one_left_and_one_right():
    p: WheelPairer[int] = WheelPairer(window=0.005)
    assert p.add(LEFT, 1.000, 10) is None
    pair = p.add(RIGHT, 1.001, 20)
    assert pair is not None and (pair.stamp, pair.left, pair.right) == (1.001, 10, 20)
    assert p.add(RIGHT, 1.010, 21) is None  # starts a new pair


def test_pairer_refuses_partners_outside_the_window():
    p: WheelPairer[int] = WheelPairer(window=0.005)
    p.add(LEFT, 1.000, 10)
    assert p.add(RIGHT, 1.020, 20) is None  # the lone left sample is too old: dropped
    assert p.dropped == 1
    pair = p.add(LEFT, 1.021, 11)
    assert pair is not None and (pair.left, pair.right) == (11, 20)
