"""A python-can interface plugin (``interface="zenoh"``) that carries CAN frames over Zenoh on loopback.

It is the default virtual bus: separate processes share it with no root, no kernel CAN support and no traffic off the
machine. Every bus instance publishes on ``vcan/<channel>/<instance id>`` and subscribes to ``vcan/<channel>/*``,
dropping its own frames, so it behaves like a node on a shared CAN segment (no echo unless receive_own_messages).
Registered through the ``can.interface`` entry point, so ``can.Bus(interface="zenoh", channel="vcan0")`` works
anywhere python-can does.

On the wire each Zenoh message is a trundle_msgs/msg/CanFrameArray (CDR): `send` puts one frame, `send_batch` the
frames of one instant in one message. A message costs a wake-up of every receiver; the frames inside it almost
nothing. Received frames come out of `recv` one by one, as python-can's API has them.

Time on the wire: each frame carries in its header stamp the sender's ``Message.timestamp`` when it sets one, the
instant the frame's content refers to (the emulator stamps a frame with the simulated instant it sampled the encoder
at, the bridge a wheel command with the stamp of the encoder sample it was computed from), and the send time
otherwise. A receiver gets that stamp as the frame's timestamp, the way a kernel CAN stack timestamps a frame at
reception on a bus with no queueing delay; so an encoder sample's stamp is its measurement instant, not the moment a
busy process got round to reading it.

`session=` shares the process's Zenoh session (one session per process: a second one doubles its threads and links).
"""

from __future__ import annotations

import logging
import queue
import time
import uuid
from collections import deque
from collections.abc import Iterable
from typing import Any

import can

from trundle import msgs
from trundle.config import ZenohConfig
from trundle.transport import direct, encoding_for, open_session

log = logging.getLogger(__name__)

KEY_PREFIX = "vcan"


class ZenohBus(can.BusABC):
    def __init__(
        self,
        channel: str = "vcan0",
        can_filters: Any = None,
        endpoint: str = ZenohConfig.endpoint,
        receive_own_messages: bool = False,
        session: Any = None,
        **kwargs: Any,
    ) -> None:
        self.channel = str(channel)
        self.channel_info = f"Zenoh virtual CAN '{self.channel}' via {endpoint}"
        self._id = uuid.uuid4().hex[:12]
        self._own = receive_own_messages
        # One item per received message. Not a SimpleQueue: CPython 3.11's SimpleQueue.get(timeout) can wait forever
        # after a get_nowait (it recomputes a remaining timeout that has gone negative, and waits without one).
        self._rx: queue.Queue[list[can.Message]] = queue.Queue()
        self._pending: deque[can.Message] = deque()  # the rest of the batch recv is handing out
        self.malformed = 0
        self._owns_session = session is None
        self._session = open_session(ZenohConfig(endpoint=endpoint)) if session is None else session
        self._pub = self._session.declare_publisher(
            f"{KEY_PREFIX}/{self.channel}/{self._id}", encoding=encoding_for(msgs.CAN_FRAME_ARRAY)
        )
        self._sub = self._session.declare_subscriber(f"{KEY_PREFIX}/{self.channel}/*", direct(self._on_sample))
        msgs.prepare(msgs.CAN_FRAME_ARRAY)  # as transport.Publisher does: no code generation at the first frame
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _on_sample(self, sample: Any) -> None:
        if not self._own and str(sample.key_expr).rsplit("/", 1)[-1] == self._id:
            return
        try:
            batch = msgs.decode(sample.payload.to_bytes(), msgs.CAN_FRAME_ARRAY)
            received = [self._message(frame) for frame in batch.frames]
        except Exception as exc:
            self.malformed += 1
            log.error("dropping malformed frames on %s: %s", sample.key_expr, exc)
            return
        if received:
            self._rx.put(received)

    def _message(self, frame: Any) -> can.Message:
        dlc = int(frame.dlc)
        if dlc > 8:
            raise ValueError(f"dlc {dlc} > 8")
        stamp = msgs.to_seconds(frame.header.stamp)
        return can.Message(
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

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_batch((msg,), timeout)

    def send_batch(self, messages: Iterable[can.Message], timeout: float | None = None) -> None:
        """Put `messages` on the bus in one Zenoh message (receivers see them together, in order)."""
        now = time.time()
        frames = [msgs.can_frame(
            m.timestamp if m.timestamp > 0.0 else now,
            m.arbitration_id,
            b"" if m.is_remote_frame else bytes(m.data),
            is_rtr=m.is_remote_frame,
            is_extended=m.is_extended_id,
            is_error=m.is_error_frame,
            dlc=m.dlc,
        ) for m in messages]
        if frames:
            self._pub.put(msgs.encode(msgs.can_frame_array(now, self.channel, frames), msgs.CAN_FRAME_ARRAY))

    @property
    def has_receivers(self) -> bool:
        """Whether another node on this channel listens (Zenoh's matching status of this bus's publisher)."""
        return bool(self._pub.matching_status.matching)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        try:
            if timeout is None:
                batch = self._rx.get()
            elif timeout <= 0:
                batch = self._rx.get_nowait()
            else:
                batch = self._rx.get(timeout=timeout)
        except queue.Empty:
            return None, False
        self._pending.extend(batch[1:])
        return batch[0], False

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._sub.undeclare()
        finally:
            # no publisher undeclaration: it would overtake frames still queued, which the peer then drops
            if self._owns_session:
                self._session.close()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return [{"interface": "zenoh", "channel": "vcan0"}]

