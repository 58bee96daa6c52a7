"""trundle_msgs/msg/CanFrameArray in CDR, fast: the Zenoh virtual bus's wire format and the bridge's can/rx mirror.

The one shape this stack writes (empty frame_id: fixed 32-byte frame records) is packed with `struct`; any other goes
through rosbags' typestore, with the same meaning either way.
Details: docs/can-bridge.md#wire
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import can

from trundle import msgs

ENCAPSULATION = b"\x00\x01\x00\x00"  # plain CDR, little endian
_STAMP_LEN = struct.Struct("<iII")  # sec, nanosec, string length (with its NUL)
_COUNT = struct.Struct("<I")
# one frame with an empty frame_id: stamp, string length 1, the NUL (+3 alignment), id, is_rtr, is_extended, is_error,
# dlc, data[8]
_FRAME = struct.Struct("<iII4xI???B8s")
FRAME_SIZE = _FRAME.size  # 32


class WireFrame(NamedTuple):
    """A CAN frame as the wire carries it."""

    stamp: float  # [s since the epoch]
    arbitration_id: int
    data: bytes  # dlc bytes (none for an RTR)
    dlc: int
    is_rtr: bool = False
    is_extended: bool = False
    is_error: bool = False


def _sec_nsec(t: float) -> tuple[int, int]:
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return int(sec), nsec


def _prefix(stamp: float, channel: str, count: int) -> bytes:
    name = channel.encode() + b"\x00"
    head = ENCAPSULATION + _STAMP_LEN.pack(*_sec_nsec(stamp), len(name)) + name
    head += b"\x00" * (-(len(head) - 4) % 4)  # the count is 4-aligned (offsets count from after the encapsulation)
    return head + _COUNT.pack(count)


def encode(stamp: float, channel: str, frames: Sequence[WireFrame]) -> bytes:
    """CDR of a CanFrameArray stamped `stamp` on `channel`."""
    out = bytearray(_prefix(stamp, channel, len(frames)))
    pack = _FRAME.pack
    for f in frames:
        sec, nsec = _sec_nsec(f.stamp)
        out += pack(sec, nsec, 1, f.arbitration_id, f.is_rtr, f.is_extended, f.is_error, f.dlc,
                    b"" if f.is_rtr else bytes(f.data[:8]))  # struct pads data to 8 with zeros
    return bytes(out)


def decode(payload: bytes) -> tuple[float, str, list[WireFrame]]:
    """(stamp, channel, frames) of a CanFrameArray in CDR; ValueError (or rosbags' error) for a payload that is not."""
    fast = _decode_fast(payload)
    if fast is not None:
        return fast
    msg = msgs.decode(payload, msgs.CAN_FRAME_ARRAY)
    frames = []
    for f in msg.frames:
        dlc = int(f.dlc)
        if dlc > 8:
            raise ValueError(f"dlc {dlc} > 8")
        frames.append(WireFrame(msgs.to_seconds(f.header.stamp), int(f.id), b"" if f.is_rtr else bytes(f.data[:dlc]),
                                dlc, bool(f.is_rtr), bool(f.is_extended), bool(f.is_error)))
    return msgs.to_seconds(msg.header.stamp), msg.header.frame_id, frames


def _decode_fast(payload: bytes) -> tuple[float, str, list[WireFrame]] | None:
    """The fixed shape, or None for anything else."""
    if len(payload) < 16 or payload[:2] != ENCAPSULATION[:2]:
        return None
    sec, nsec, n = _STAMP_LEN.unpack_from(payload, 4)
    end = 16 + n
    if n < 1 or end > len(payload) or payload[end - 1] != 0:
        return None
    pos = end + (-(end - 4) % 4)
    if pos + 4 > len(payload):
        return None
    (count,) = _COUNT.unpack_from(payload, pos)
    body = payload[pos + 4:]
    if len(body) != count * FRAME_SIZE:
        return None
    frames = []
    for fsec, fnsec, strlen, arb, rtr, ext, err, dlc, data in _FRAME.iter_unpack(body):
        if strlen != 1 or dlc > 8:  # a frame_id after all, or garbage: let rosbags judge
            return None
        frames.append(WireFrame(fsec + fnsec * 1e-9, arb, b"" if rtr else data[:dlc], dlc, rtr, ext, err))
    return sec + nsec * 1e-9, payload[16:end - 1].decode(errors="replace"), frames


def from_messages(messages: Iterable[can.Message], default_stamp: float) -> list[WireFrame]:
    """python-can Messages as wire frames; an unstamped one gets `default_stamp`."""
    return [WireFrame(m.timestamp if m.timestamp > 0.0 else default_stamp, m.arbitration_id,
                      b"" if m.is_remote_frame else bytes(m.data), m.dlc, m.is_remote_frame, m.is_extended_id,
                      m.is_error_frame) for m in messages]
