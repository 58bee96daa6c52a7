"""Health of the CAN link as the bridge sees it (pure: time is passed in, nothing here touches a bus or a clock).

Faulted from a failed send or receive, or a silence while frames used to arrive; healthy again at the first frame
received after the fault began. Each change is reported once.
Details: docs/can-bridge.md#bus_health
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Change:
    """A transition: `fault` True when the link just faulted (with `reason`), False when it just recovered
    (`duration` [s] it was down)."""

    fault: bool
    reason: str
    duration: float = 0.0


class BusHealth:
    def __init__(self, silence_timeout: float) -> None:
        if not silence_timeout > 0:
            raise ValueError(f"silence timeout must be > 0 s, got {silence_timeout}")
        self.silence_timeout = silence_timeout
        self.reason: str | None = None  # why the link is faulted, None while healthy
        self.since = 0.0  # when the current fault began [s]
        self.since_stamp: float | None = None  # the same instant on the frames' clock (wall time) [s]
        self.faults = 0
        self._last_frame: float | None = None
        self._last_check: float | None = None
        self._blind = 0.0  # time since the last frame during which this monitor was not running [s]

    @property
    def faulted(self) -> bool:
        return self.reason is not None

    def _fault(self, now: float, reason: str, stamp: float | None = None) -> Change | None:
        if self.reason is not None:
            return None
        self.reason, self.since, self.since_stamp = reason, now, stamp
        self.faults += 1
        return Change(True, reason)

    def error(self, now: float, what: str, stamp: float | None = None) -> Change | None:
        """A send or receive failed (at `stamp` on the frames' clock); a Change only when this starts a fault."""
        return self._fault(now, what, stamp)

    def frame(self, now: float, stamp: float | None = None) -> Change | None:
        """A frame arrived (sent at `stamp`); a Change only when this ends a fault."""
        self._last_frame, self._blind = now, 0.0
        if self.reason is None:
            return None
        if stamp is not None and self.since_stamp is not None and stamp < self.since_stamp:
            return None  # queued before the fault
        reason, self.reason = self.reason, None
        return Change(False, reason, now - self.since)

    def check(self, now: float, stamp: float | None = None) -> Change | None:
        """Called periodically (more often than the timeout): a Change when the bus has just gone silent."""
        if self._last_check is not None and now - self._last_check > self.silence_timeout:
            self._blind += now - self._last_check
        self._last_check = now
        if self._last_frame is None:
            return None
        silent = now - self._last_frame - self._blind
        if silent > self.silence_timeout:
            return self._fault(now, f"no frame received for {silent:.2f} s "
                                    f"(more than bridge.bus_silence_timeout = {self.silence_timeout:g} s)", stamp)
        return None
