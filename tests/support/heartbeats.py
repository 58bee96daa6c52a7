"""The ODrive heartbeats on a bus, heard by a listener of the test's own (a second host on the wire): what the
watchdog-proof and no-emulator tests judge the controllers' axis states by."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import NamedTuple

from trundle.canbus import open_bus
from trundle.config import CanConfig, ZenohConfig
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisState, Cmd

IDLE = int(AxisState.IDLE)


class Heard(NamedTuple):
    arrival: float  # [s] wall clock
    node_id: int
    state: int
    error: int


class HeartbeatLog:
    """Every Heartbeat on a bus, heard by a listener of the test's own (a second host on the wire)."""

    def __init__(self, endpoint: str) -> None:
        self.bus = open_bus(CanConfig(), ZenohConfig(endpoint=endpoint), namespace="robot")
        self.heard: list[Heard] = []
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._listen, daemon=True)
        self.thread.start()

    def _listen(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.1)
            if msg is None or msg.is_remote_frame:
                continue
            try:
                decoded = protocol.decode(msg.arbitration_id, bytes(msg.data), False, msg.is_extended_id)
            except protocol.ProtocolError:
                continue
            if decoded.cmd == Cmd.HEARTBEAT:
                with self.cond:
                    self.heard.append(Heard(time.time(), decoded.node_id, int(decoded.signals["Axis_State"]),
                                            int(decoded.signals["Axis_Error"])))
                    self.cond.notify_all()

    def wait_for(self, what: str, predicate: Callable[[list[Heard]], bool], timeout: float = 10.0) -> list[Heard]:
        with self.cond:
            if not self.cond.wait_for(lambda: predicate(self.heard), timeout):
                raise AssertionError(f"no {what} within {timeout:g} s; heard {self.heard[-10:]}")
            return list(self.heard)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.bus.shutdown()


def idle_after(t: float) -> Callable[[list[Heard]], bool]:
    """Both nodes heard IDLE with no error in a heartbeat that arrived after `t`."""
    return lambda heard: {h.node_id for h in heard if h.arrival > t and h.state == IDLE and h.error == 0} >= {0, 1}
