"""Pure pieces of the bridge: unit conversions between the ODrive axes and the wheels, and left/right pairing.

ODrive reports and takes motor-side turns; the stack works in wheel radians. With gear ratio G (motor turns per wheel
turn) and mount direction s = +-1: wheel angle [rad] = s 2 pi turns / G, motor setpoint [turns/s] = s G w / (2 pi).
The two axes send their encoder frames separately; `WheelPairer` joins one left and one right sample into one stamped
message, and refuses to join samples further apart than the pairing window (a lost frame must not pair old with new).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, NamedTuple, TypeVar

T = TypeVar("T")

LEFT, RIGHT = 0, 1


class AxisUnits(NamedTuple):
    gear_ratio: float
    direction: int

    def wheel_rad(self, motor_turns: float) -> float:
        return self.direction * 2.0 * math.pi * motor_turns / self.gear_ratio

    def motor_turns(self, wheel_rad: float) -> float:
        return self.direction * self.gear_ratio * wheel_rad / (2.0 * math.pi)


@dataclass(frozen=True)
class Paired(Generic[T]):
    stamp: float
    left: T
    right: T


class WheelPairer(Generic[T]):
    def __init__(self, window: float) -> None:
        self.window = window
        self._pending: list[tuple[float, T] | None] = [None, None]
        self.dropped = 0  # samples discarded because their partner never came within the window

    def add(self, side: int, stamp: float, value: T) -> Paired[T] | None:
        other = self._pending[1 - side]
        if other is not None and abs(stamp - other[0]) > self.window:
            self._pending[1 - side] = None
            self.dropped += 1
            other = None
        if self._pending[side] is not None:
            self.dropped += 1  # a second sample of the same side before its partner: keep the newer one
        self._pending[side] = (stamp, value)
        if other is None:
            return None
        left, right = self._pending
        self._pending = [None, None]
        assert left is not None and right is not None
        return Paired(max(left[0], right[0]), left[1], right[1])
