"""Encoder count continuity of one axis (pure): a count the wheel cannot have reached is re-based, not forwarded.

A controller reboot restarts Shadow_Count at 0 and a corrupted frame can carry any value; the guard keeps the
published count continuous, so localization never integrates such a jump as motion.
Details: docs/can-bridge.md#count_guard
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
