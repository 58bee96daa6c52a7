"""The raw frames the bridge receives and sends, in a CAN tools' log file (besides can/rx and can/tx in the MCAP).

python-can's writers do the format, chosen by the file's suffix (candump .log, .asc, .blf, .csv, .trc); writing never
stops the bridge.
Details: docs/can-bridge.md#frame_log
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import can

log = logging.getLogger("bridge")


class FrameLog:
    def __init__(self, path: Path, channel: str) -> None:
        self.path = path
        self.channel = channel
        self.frames = 0
        self.failed = False
        self._lock = threading.Lock()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._writer: can.Listener | None = can.Logger(str(path))  # raises ValueError for an unknown suffix

    def write(self, frame: can.Message, rx: bool) -> None:
        """Log one frame (a copy: the caller's message is not changed)."""
        with self._lock:
            if self._writer is None:
                return
            msg = can.Message(timestamp=frame.timestamp, arbitration_id=frame.arbitration_id,
                              is_extended_id=frame.is_extended_id, is_remote_frame=frame.is_remote_frame,
                              is_error_frame=frame.is_error_frame, dlc=frame.dlc, data=frame.data, is_rx=rx,
                              channel=self.channel)
            try:
                self._writer.on_message_received(msg)
                self.frames += 1
            except Exception as exc:  # a full disk must not take the bridge down
                self.failed = True
                log.error("writing the CAN log %s failed, closing it after %d frames: %s", self.path, self.frames, exc)
                self._close()

    def _close(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.stop()
            except Exception as exc:
                log.error("closing the CAN log %s failed: %s", self.path, exc)

    def close(self) -> None:
        with self._lock:
            self._close()
