"""The axis watchdog timer (pure): armed by a feed, expired once more than `timeout` of sim time passes without one.

Owns only the time of the last feed and whether the watchdog is enabled at all.
expired(now) <=> enabled, fed at least once and now - last_feed > timeout. A disabled watchdog (as an ODrive with
axis.config.enable_watchdog = False; emulator.enable_watchdog) never expires, however long it goes unfed.
Time is always passed in (sim time); nothing here reads a clock.
"""

from __future__ import annotations

from trundle.config import OdriveConfig


class Watchdog:
    __slots__ = ("_last_feed", "enabled", "timeout")

    def __init__(self, timeout: float = OdriveConfig.watchdog_timeout, enabled: bool = True) -> None:
        if not timeout > 0:
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout}")
        self.timeout = timeout  # [s]
        self.enabled = enabled
        self._last_feed: float | None = None

    @property
    def armed(self) -> bool:
        return self._last_feed is not None

    def feed(self, now: float) -> None:
        self._last_feed = now

    def disarm(self) -> None:
        self._last_feed = None

    def expired(self, now: float) -> bool:
        return self.enabled and self._last_feed is not None and now - self._last_feed > self.timeout
