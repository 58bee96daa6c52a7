"""Scheduling: in message time (`PhaseLock`) and, where no message drives a loop, on the clock (`FixedRate`).

`PhaseLock` picks the first message stamped at or after each boundary k T, reading no clock; `FixedRate` keeps a loop
on a grid t0 + k T of the monotonic clock, skipping and counting overruns: the only clock read for scheduling.
Details: docs/runtime.md#rate
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class PhaseLock:
    """True for the first stamp at or after each boundary k * period [ns] of message time, False for the rest.

    Stamps are integer nanoseconds, so the choice is exact and the same on every replay of the same messages. A stamp
    in an interval already used (a repeat, or an older message arriving late) is not chosen; one more than
    `restart_after` [s] older than the last chosen starts a new time base (a log replayed again from its start).
    """

    __slots__ = ("_last", "period_ns", "restart_after_ns")

    def __init__(self, rate_hz: float, restart_after: float = 1.0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
        self.period_ns = max(1, round(1e9 / rate_hz))
        self.restart_after_ns = round(restart_after * 1e9)
        self._last: int | None = None  # index k of the last interval used

    def due(self, stamp_ns: int) -> bool:
        k = stamp_ns // self.period_ns
        last = self._last
        if last is not None and k <= last and (last - k) * self.period_ns <= self.restart_after_ns:
            return False
        self._last = k
        return True


class FixedRate:
    def __init__(
        self,
        rate_hz: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._sleep = sleep
        self._start = clock()
        self._k = 0  # index of the last deadline handed out
        self.ticks = 0
        self.overruns = 0  # iterations that finished after their next deadline
        self.missed = 0  # deadlines skipped in total

    @property
    def next_deadline(self) -> float:
        return self._start + (self._k + 1) * self.period

    def sleep(self) -> int:
        """Wait for the next deadline. Returns how many deadlines had to be skipped (0 when on time)."""
        self.ticks += 1
        now = self._clock()
        deadline = self.next_deadline
        skipped = 0
        if now >= deadline:
            skipped = math.floor((now - deadline) / self.period) + 1
            self.overruns += 1
            self.missed += skipped
            self._k += skipped
            deadline = self.next_deadline
        self._k += 1
        remaining = deadline - self._clock()
        if remaining > 0:
            self._sleep(remaining)
        return skipped
