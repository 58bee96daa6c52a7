"""Fixed-rate loop timing with absolute deadlines: no drift, overruns counted.

Deadlines sit on a grid t0 + k T. Sleeping to the next grid point (not "T after the work finished") keeps the long-run
rate exact. When the work overruns one or more deadlines, the missed ones are skipped, the loop realigns to the grid,
and the overrun is counted. This is the only place that reads the clock for scheduling.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable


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
