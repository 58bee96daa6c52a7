"""Catching up with the bus: which queued CAN frames are still worth decoding when the bridge has fallen behind.

Every frame the bridge decodes carries absolute state: Get_Encoder_Estimates a position and velocity, Get_Encoder_Count
a count, Heartbeat the axis state and its latched errors. Of several queued frames with one arbitration id the newest
therefore supersedes the older ones; dropping those loses time resolution, not distance (odometry integrates count
differences, spec notes 11.7). A bridge that decodes a backlog frame by frame at less than the arrival rate never
catches up: in an overloaded VM it acted on heartbeats and encoder counts 25 s old. Shedding the superseded frames of
each drained batch bounds how far behind it can be.

"Behind" is judged on the frame's own receive stamp against the wall clock. Only stamps on the wall clock count:
SocketCAN, the Zenoh virtual bus and python-can's virtual bus stamp frames so; interfaces that stamp in seconds since
the adapter started give an implausible lag, and those frames are never shed.

Pure: time is passed in; nothing here touches a bus or a clock.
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
