"""A python-can interface plugin (``interface="zenoh"``) that carries CAN frames over Zenoh on loopback.

The default virtual bus: processes share it with no root, no kernel CAN and no traffic off the machine, each bus a
node on a shared segment; a frame carries the stamp of the instant its content refers to.
Details: docs/can-bridge.md#zenoh_bus
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import can
import zenoh

from trundle import msgs
from trundle.canbus import wire
from trundle.config import ZenohConfig
from trundle.log_budget import LogBudget
from trundle.transport import direct, encoding_for, open_session

log = logging.getLogger(__name__)

KEY_PREFIX = "vcan"


class Mailbox:
    """Items handed from Zenoh's receive thread to the bus's reader, oldest first.

    An item waiting is taken with no lock at all (deque operations are atomic); only a reader that finds none waits,
    on an Event. Not queue.SimpleQueue: CPython 3.11's SimpleQueue.get(timeout) can wait forever after a get_nowait (it
    recomputes a remaining timeout that has gone negative, and then waits with none); nor queue.Queue, whose three
    conditions cost more than the frames they carry on a saturated bus.
    """

    def __init__(self) -> None:
        self._items: deque[list[can.Message]] = deque()
        self._arrived = threading.Event()

    def put(self, item: list[can.Message]) -> None:
        self._items.append(item)
        self._arrived.set()

    def get(self, timeout: float | None) -> list[can.Message] | None:
        """The oldest item; waiting up to `timeout` [s] for one (None: forever, <= 0: not at all); None if none."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._items:
                return self._items.popleft()
            if deadline is not None and deadline - time.monotonic() <= 0:
                return None
            self._arrived.clear()
            if self._items:  # arrived between the check and the clear
                continue
            self._arrived.wait(None if deadline is None else max(0.0, deadline - time.monotonic()))


class ZenohBus(can.BusABC):
    def __init__(
        self,
        channel: str = "vcan0",
        can_filters: Any = None,
        endpoint: str = ZenohConfig.endpoint,
        receive_own_messages: bool = False,
        session: Any = None,
        namespace: str = "",
        **kwargs: Any,
    ) -> None:
        self.channel = str(channel)
        wire = f"{KEY_PREFIX}/{namespace}/{self.channel}" if namespace else f"{KEY_PREFIX}/{self.channel}"
        self.channel_info = f"Zenoh virtual CAN '{self.channel}' via {endpoint}"
        self._id = uuid.uuid4().hex[:12]
        self._rx = Mailbox()  # one item per received message
        self._handler: Callable[[list[can.Message]], None] | None = None
        self._handler_lock = threading.Lock()
        self._pending: deque[can.Message] = deque()  # the rest of the batch recv is handing out
        self.malformed = 0
        self._owns_session = session is None
        self._session = open_session(ZenohConfig(endpoint=endpoint)) if session is None else session
        self._pub = self._session.declare_publisher(
            f"{wire}/{self._id}", encoding=encoding_for(msgs.CAN_FRAME_ARRAY)
        )
        # Not our own frames: a subscriber hears its own session's puts too, and each one would cost a callback and
        # the GIL on the sending thread just to be dropped (100 a second from the emulator's encoder stream).
        self._logs = LogBudget(log)  # one line per malformed payload, up to a budget
        origin = zenoh.Locality.ANY if receive_own_messages else zenoh.Locality.REMOTE
        self._sub = self._session.declare_subscriber(f"{wire}/*", direct(self._on_sample),
                                                     allowed_origin=origin)
        msgs.prepare(msgs.CAN_FRAME_ARRAY)  # as transport.Publisher does: no code generation at the first frame
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _on_sample(self, sample: Any) -> None:
        try:
            _stamp, _channel, frames = wire.decode(sample.payload.to_bytes())
            now = time.time()
            received = [can.Message(timestamp=f.stamp if f.stamp > 0.0 else now, arbitration_id=f.arbitration_id,
                                    is_extended_id=f.is_extended, is_remote_frame=f.is_rtr, is_error_frame=f.is_error,
                                    dlc=f.dlc, data=f.data, channel=self.channel) for f in frames]
        except Exception as exc:
            self.malformed += 1
            self._logs.log(logging.ERROR, "dropping malformed frames on %s: %s", sample.key_expr, exc)
            return
        if received:
            with self._handler_lock:
                if self._handler is not None:
                    self._handler(received)
                else:
                    self._rx.put(received)

    def set_frames_handler(self, handler: Callable[[list[can.Message]], None] | None) -> None:
        """Hand every received batch of frames to `handler`, on Zenoh's receive thread, instead of queueing it for
        `recv`: for a process that acts on frames the moment they arrive (the bridge), one thread hand-off fewer per
        message. What `recv` has not taken yet goes to the handler first, so frames stay in order. The handler must
        return quickly and never raise. None: back to `recv`."""
        with self._handler_lock:
            self._handler = handler
            if handler is None:
                return
            waiting = list(self._pending)
            self._pending.clear()
            while (batch := self._rx.get(0.0)) is not None:
                waiting.extend(batch)
            if waiting:
                handler(waiting)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_batch((msg,), timeout)

    def send_batch(self, messages: Iterable[can.Message], timeout: float | None = None) -> None:
        """Put `messages` on the bus in one Zenoh message (receivers see them together, in order)."""
        now = time.time()
        frames = wire.from_messages(messages, now)
        for f in frames:
            if f.dlc > 8 or len(f.data) > 8:
                raise can.CanOperationError(f"frame 0x{f.arbitration_id:X}: dlc {f.dlc} > 8 (CAN FD is not carried)")
        if frames:
            self._pub.put(wire.encode(now, self.channel, frames))

    @property
    def has_receivers(self) -> bool:
        """Whether another node on this channel listens (Zenoh's matching status of this bus's publisher)."""
        return bool(self._pub.matching_status.matching)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        batch = self._rx.get(timeout)
        if batch is None:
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
