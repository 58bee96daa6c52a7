"""The newest odometry state (`stack.core.odometry.OdometryState`) in a small memory-mapped file.

A restarted localization reads it and goes on in the same odom frame; two sequence-numbered slots, so a process
killed mid-write leaves the other slot whole.
Details: docs/runtime.md#odometry_store
"""

from __future__ import annotations

import mmap
import os
import struct
from pathlib import Path

from stack.core.odometry import OdometryState

MAGIC = b"TRUNDLE-ODOM-1\0\0"
_SLOT = struct.Struct("<Q4d2qQ")  # seq, stamp, x, y, theta, left count, right count, seq again
SIZE = len(MAGIC) + 2 * _SLOT.size


class OdometryStore:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size != SIZE:
                os.ftruncate(fd, 0)  # not ours, or from another version: start empty
                os.ftruncate(fd, SIZE)
            self._map = mmap.mmap(fd, SIZE)
        finally:
            os.close(fd)
        if self._map[:len(MAGIC)] != MAGIC:
            self._map[:] = bytes(SIZE)
            self._map[:len(MAGIC)] = MAGIC
        self._seq = max((seq for seq, _ in self._slots()), default=0)

    def _slots(self) -> list[tuple[int, OdometryState]]:
        out = []
        for i in range(2):
            seq, stamp, x, y, theta, left, right, seq_end = _SLOT.unpack_from(self._map, len(MAGIC) + i * _SLOT.size)
            if seq and seq == seq_end:
                out.append((seq, OdometryState(stamp, x, y, theta, left, right)))
        return out

    def load(self) -> OdometryState | None:
        """The newest state written whole, or None."""
        slots = self._slots()
        return max(slots)[1] if slots else None

    def write(self, state: OdometryState) -> None:
        self._seq += 1
        _SLOT.pack_into(self._map, len(MAGIC) + (self._seq % 2) * _SLOT.size, self._seq, state.stamp, state.x,
                        state.y, state.theta, state.left_count, state.right_count, self._seq)

    def close(self) -> None:
        self._map.close()
