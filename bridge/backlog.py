"""Catching up with the bus: which queued CAN frames are still worth decoding when the bridge has fallen behind.

Every decoded frame carries absolute state, so of several queued frames with one id the newest supersedes the rest;
shedding those bounds how far behind the bridge can be. Pure: time is passed in.
Details: docs/can-bridge.md#backlog
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

PLAUSIBLE_LAG = 3600.0  # [s] a larger (or negative) lag means the stamp is not on the wall clock


class Frame(Protocol):
    """What the shedding looks at of a can.Message."""

    arbitration_id: int
    is_extended_id: bool
    is_remote_frame: bool
    is_error_frame: bool
    timestamp: float


def lag(stamp: float, now: float) -> float | None:
    """How long ago [s] a frame stamped `stamp` arrived, by the wall clock `now`; None for a stamp not on that clock."""
    if not stamp:
        return None
    age = now - stamp
    return age if 0.0 <= age < PLAUSIBLE_LAG else None


def newest_per_id(frames: Sequence[Frame]) -> tuple[list[Frame], int]:
    """The frames to decode of a batch received in order: the newest of each (id, extended, remote) kind, and every
    error frame (events, not state), in arrival order; and how many were superseded."""
    last: dict[tuple[int, bool, bool], int] = {}
    for i, f in enumerate(frames):
        if not f.is_error_frame:
            last[(f.arbitration_id, f.is_extended_id, f.is_remote_frame)] = i
    keep = set(last.values())
    kept = [f for i, f in enumerate(frames) if f.is_error_frame or i in keep]
    return kept, len(frames) - len(kept)
