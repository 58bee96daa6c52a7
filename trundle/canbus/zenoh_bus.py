"""A python-can interface plugin (``interface="zenoh"``) that carries CAN frames over Zenoh on loopback.

It is the default virtual bus: separate processes share it with no root, no kernel CAN support and no traffic off the
machine. Every bus instance publishes on ``vcan/<channel>/<instance id>`` and subscribes to ``vcan/<channel>/*``,
dropping its own frames, so it behaves like a node on a shared CAN segment (no echo unless receive_own_messages).
Frames travel as can_msgs/msg/Frame in CDR, the same schema the bridge logs. Registered through the ``can.interface``
entry point, so ``can.Bus(interface="zenoh", channel="vcan0")`` works anywhere python-can does.

Time on the wire: the frame carries its transmit time in the header stamp, the sender's ``Message.timestamp`` when it
sets one (the emulator stamps each frame with the simulated instant it was produced at) and the send time otherwise.
A receiver gets that stamp as the frame's timestamp, the way a kernel CAN stack timestamps a frame at reception on a
bus with no queueing delay; so an encoder sample's stamp is its measurement instant, not the moment a busy process
got round to reading it.
"""

from __future__ import annotations

import logging
import queue
import time
import uuid
from typing import Any

import can

from trundle import msgs
from trundle.config import ZenohConfig
from trundle.transport import encoding_for, open_session

log = logging.getLogger(__name__)

KEY_PREFIX = "vcan"


class ZenohBus(can.BusABC):
    def __init__(
        self,
        channel: str = "vcan0",
        can_filters: Any = None,
        endpoint: str = ZenohConfig.endpoint,
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        self.channel = str(channel)
        self.channel_info = f"Zenoh virtual CAN '{self.channel}' via {endpoint}"
        self._id = uuid.uuid4().hex[:12]
        self._own = receive_own_messages
        self._rx: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self.malformed = 0
        self._session = open_session(ZenohConfig(endpoint=endpoint))
        self._pub = self._session.declare_publisher(
            f"{KEY_PREFIX}/{self.channel}/{self._id}", encoding=encoding_for(msgs.CAN_FRAME)
        )
        self._sub = self._session.declare_subscriber(f"{KEY_PREFIX}/{self.channel}/*", self._on_sample)
        msgs.prepare(msgs.CAN_FRAME)  # as transport.Publisher does: no code generation at the first frame
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _on_sample(self, sample: Any) -> None:
        if not self._own and str(sample.key_expr).rsplit("/", 1)[-1] == self._id:
            return
        try:
            frame = msgs.decode(sample.payload.to_bytes(), msgs.CAN_FRAME)
            dlc = int(frame.dlc)
            if dlc > 8:
                raise ValueError(f"dlc {dlc} > 8")
            stamp = msgs.to_seconds(frame.header.stamp)
            message = can.Message(
                timestamp=stamp if stamp > 0.0 else time.time(),
                arbitration_id=int(frame.id),
                is_extended_id=bool(frame.is_extended),
                is_remote_frame=bool(frame.is_rtr),
                is_error_frame=bool(frame.is_error),
                dlc=dlc,
                data=b"" if frame.is_rtr else bytes(frame.data[:dlc]),
                channel=self.channel,
                check=True,
            )
        except Exception as exc:
            self.malformed += 1
            log.error("dropping malformed frame on %s: %s", sample.key_expr, exc)
            return
        self._rx.put(message)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frame = msgs.can_frame(
            msg.timestamp if msg.timestamp > 0.0 else time.time(),
            msg.arbitration_id,
            b"" if msg.is_remote_frame else bytes(msg.data),
            is_rtr=msg.is_remote_frame,
            is_extended=msg.is_extended_id,
            is_error=msg.is_error_frame,
            dlc=msg.dlc,
        )
        self._pub.put(msgs.encode(frame, msgs.CAN_FRAME))

    @property
    def has_receivers(self) -> bool:
        """Whether another node on this channel listens (Zenoh's matching status of this bus's publisher)."""
        return bool(self._pub.matching_status.matching)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            if timeout is None:
                return self._rx.get(), False
            if timeout <= 0:
                return self._rx.get_nowait(), False
            return self._rx.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._sub.undeclare()
        finally:
            # no publisher undeclaration: it would overtake frames still queued, which the peer then drops
            self._session.close()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return [{"interface": "zenoh", "channel": "vcan0"}]
