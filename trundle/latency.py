"""Latency of one stage of a process, as the process itself sees it: samples, percentiles, overruns.

Samples are kept in a bounded ring with their wall time, summarised in the diagnostics and served to benchmarks; a
sample above the stage's budget is an overrun.
Details: docs/runtime.md#latency
"""

from __future__ import annotations

import base64
import bisect
import math
import threading
import time
from array import array
from typing import Any

import numpy as np

DEFAULT_CAPACITY = 30_000  # samples kept per stage: 5 min at 100 Hz
REORDER_SLACK = 64  # samples before the bisection point still looked at (added out of time order by threads)


def unpack(d: dict[str, Any]) -> list[tuple[float, float]]:
    """(wall time, latency) pairs of one stage of a stats answer (`LatencyStats.packed`), oldest first."""
    at, latency = (np.frombuffer(base64.b64decode(d[k]), dtype="<f8") for k in ("at", "latency"))
    return list(zip(at.tolist(), latency.tolist(), strict=True))


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-quantile (0..1) of sorted values, nearest rank (a value that occurred; NaN when empty)."""
    if not sorted_values:
        return math.nan
    rank = max(1, math.ceil(q * len(sorted_values)))
    return sorted_values[min(rank, len(sorted_values)) - 1]


def summary(values: list[float]) -> dict[str, float]:
    """n, p50, p90, p99 and max of latencies [s]."""
    ordered = sorted(values)
    return {"n": len(ordered), "p50": percentile(ordered, 0.5), "p90": percentile(ordered, 0.9),
            "p99": percentile(ordered, 0.99), "max": ordered[-1] if ordered else math.nan}


class LatencyStats:
    """Latency samples [s] of one stage; thread-safe (stages record from Zenoh's receive threads).

    The ring is two float arrays allocated whole at the start (16 bytes a sample, 480 kB at the default capacity):
    a process's memory does not grow while the ring fills, as it did by 7-11 MB over the first 5 minutes with a
    deque of tuples (found by the soak)."""

    def __init__(self, name: str, budget: float = math.inf, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"a latency ring needs capacity >= 1, got {capacity}")
        self.name = name
        self.budget = budget  # [s] above this a sample counts as an overrun
        self.capacity = capacity
        self._lock = threading.Lock()
        self._at = array("d", bytes(8 * capacity))  # wall time of each sample [s]
        self._latency = array("d", bytes(8 * capacity))  # [s]
        self.count = 0  # samples taken; the newest `capacity` are kept
        self.overruns = 0

    def add(self, latency: float, at: float | None = None) -> None:
        at = time.time() if at is None else at
        with self._lock:
            i = self.count % self.capacity
            self._at[i] = at
            self._latency[i] = latency
            self.count += 1
            if latency > self.budget:
                self.overruns += 1

    @property
    def evicted(self) -> int:
        """Samples taken but no longer kept (the ring wrapped)."""
        return max(0, self.count - self.capacity)

    def samples(self, since: float = -math.inf) -> list[tuple[float, float]]:
        """(wall time, latency) of the samples taken after `since` that are still kept, oldest first."""
        at, latency = self._since(since)
        return [sample for sample in zip(at, latency, strict=True) if sample[0] > since]

    def packed(self, since: float = -math.inf) -> dict[str, str]:
        """The samples of `samples(since)` as {"at": ..., "latency": ...}, each base64 of little-endian float64: what
        a stats query is answered with, on the Zenoh thread that also carries the process's loop. Measured, the JSON
        of each float took 1.3 ms for 4 s of two stages and held the emulator's next frame up to 3.5 ms after each
        ask (p99 3.0 against 0.8 ms away from asks); this takes a fraction of that. `unpack` reads it."""
        at, latency = (np.frombuffer(a, dtype=np.float64) for a in self._since(since))
        keep = at > since
        return {"at": base64.b64encode(at[keep].astype("<f8").tobytes()).decode(),
                "latency": base64.b64encode(latency[keep].astype("<f8").tobytes()).decode()}

    def _since(self, since: float) -> tuple[array[float], array[float]]:
        """Copies of the kept ring from about `since` on, oldest first (a few older ones included: filter them).

        Found by bisection (the ring is in the order the samples were taken, which is their time order up to the few
        that threads add at once), so asking for the last second costs that second, not the whole ring."""
        with self._lock:
            n, cap = min(self.count, self.capacity), self.capacity
            first = (self.count - n) % cap  # the oldest kept
            at, latency = self._at, self._latency
            j = bisect.bisect_right(range(n), since, key=lambda k: at[(first + k) % cap])
            j = max(0, j - REORDER_SLACK)  # samples added by two threads at once may be out of order by a few
            start = (first + j) % cap
            end = start + n - j
            if end <= cap:
                return at[start:end], latency[start:end]
            return at[start:] + at[:end - cap], latency[start:] + latency[:end - cap]

    def recent(self, seconds: float = 1.0) -> dict[str, float]:
        """summary() of the last `seconds` of samples."""
        return summary([lat for _, lat in self.samples(time.time() - seconds)])

    def diagnostics(self) -> dict[str, Any]:
        """Key/values for the process diagnostics: the last second's p50/p99/max in ms, and the overruns so far."""
        s = self.recent()
        values: dict[str, Any] = {f"{self.name}.overruns": self.overruns}
        if s["n"]:
            for q in ("p50", "p99", "max"):
                values[f"{self.name}.{q}_ms"] = f"{1000 * s[q]:.3f}"
        return values
