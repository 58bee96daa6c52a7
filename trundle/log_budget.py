"""A log-line budget: at most so many lines a second through a logger, the rest counted and summarised.

Every place that logs once per bad input (a malformed frame, payload or command) logs through one, so a flood of bad
input cannot fill the disk or starve the loop; the inputs themselves are still counted where they are refused.
"""

from __future__ import annotations

import logging
import time
from typing import Any


class LogBudget:
    """At most `budget` lines per wall-clock second through `logger`; the rest are counted and summarised once a
    second, so a flood of bad input cannot fill the disk."""

    def __init__(self, logger: logging.Logger, budget: int = 20) -> None:
        self.logger = logger
        self.budget = budget
        self._window = time.monotonic()
        self._used = 0
        self.suppressed = 0

    def log(self, level: int, message: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._window >= 1.0:
            if self.suppressed:
                self.logger.warning("%d further log messages suppressed in the last second", self.suppressed)
            self._window, self._used, self.suppressed = now, 0, 0
        if self._used < self.budget:
            self._used += 1
            self.logger.log(level, message, *args)
        else:
            self.suppressed += 1
