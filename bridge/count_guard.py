"""Encoder count continuity of one axis (pure): a count the wheel cannot have reached is re-based, not forwarded.

An ODrive's Shadow_Count restarts at 0 when the controller reboots (a Reboot command, a brown-out), and a corrupted
frame can carry any value. Forwarded as is, localization would integrate the jump as motion: metres in one tick.
The guard keeps the published count continuous. Between two counts stamped dt apart the shaft can turn at most
`max_counts_per_s` dt + `slack` counts (the int32 difference, across wrap-around: stack.core.odometry.tick_delta). A
larger step is a discontinuity: the published count then moves by the previous interval's step scaled to dt (the
wheel's speed held over the interval it happened in; the motion during it is not on the encoder any more), and every
later count follows the new raw counts from there.
"""

from __future__ import annotations

from stack.core.odometry import tick_delta


def as_int32(value: int) -> int:
    """The int32 register value of an unbounded count (its int32 difference from 0)."""
    return tick_delta(value, 0)


class CountGuard:
    __slots__ = ("_last", "_offset", "_step", "max_counts_per_s", "slack")

    def __init__(self, max_counts_per_s: float, slack: int) -> None:
        if not max_counts_per_s > 0 or slack < 0:
            raise ValueError(f"count guard needs max_counts_per_s > 0 and slack >= 0, got {max_counts_per_s}, {slack}")
        self.max_counts_per_s = max_counts_per_s
        self.slack = slack
        self._offset = 0  # published - raw [counts]
        self._last: tuple[float, int] | None = None  # (stamp, raw count) of the previous frame
        self._step: tuple[float, int] = (0.0, 0)  # (dt, published step) of the previous interval

    def update(self, stamp: float, raw: int) -> tuple[int, int | None]:
        """(the count to publish, as an int32; the raw jump if this count was re-based, else None)."""
        last, self._last = self._last, (stamp, raw)
        if last is None:
            return as_int32(raw + self._offset), None
        dt = stamp - last[0]
        step = tick_delta(raw, last[1])
        if abs(step) <= self.max_counts_per_s * max(dt, 0.0) + self.slack:
            self._step = (dt, step)
            return as_int32(raw + self._offset), None
        prev_dt, prev_step = self._step
        held = round(prev_step * dt / prev_dt) if prev_dt > 0 and dt > 0 else 0
        self._offset += held - step
        self._step = (dt, held)
        return as_int32(raw + self._offset), step
