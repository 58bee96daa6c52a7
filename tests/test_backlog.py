"""A bridge behind the bus decodes only the newest frame of each id (bridge.backlog) and says so; in time, all."""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterator
from typing import Any

import can
import pytest

from bridge.backlog import PLAUSIBLE_LAG, lag, newest_per_id
from bridge.node import CAUGHT_UP_AFTER, Bridge
from tests.test_e2e import free_port
from trundle.component import Component
from trundle.config import load_config
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisState, Cmd


def frame(node: int, cmd: Cmd, stamp: float, **signals: Any) -> can.Message:
    arb_id, data = protocol.encode(node, cmd, **signals)
    return can.Message(timestamp=stamp, arbitration_id=arb_id, data=data, is_extended_id=False)


def counts(node: int, stamp: float, count: int) -> can.Message:
    return frame(node, Cmd.GET_ENCODER_COUNT, stamp, Shadow_Count=count, Count_In_CPR=count % 8192)


def heartbeat(node: int, stamp: float, state: AxisState) -> can.Message:
    return frame(node, Cmd.HEARTBEAT, stamp, Axis_Error=0, Axis_State=int(state), Motor_Error_Flag=0,
                 Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=0)


def test_lag_only_for_stamps_on_the_wall_clock():
    assert lag(99.5, 100.0) == pytest.approx(0.5)
    assert lag(0.0, 100.0) is None  # unstamped
    assert lag(101.0, 100.0) is None  # from the future: another clock
    assert lag(12.0, 12.0 + PLAUSIBLE_LAG + 1) is None  # seconds since an adapter started, not the epoch


def test_newest_of_each_id_is_kept_in_order_and_error_frames_all():
    err1 = can.Message(timestamp=1.0, arbitration_id=0x20000080, is_error_frame=True, is_extended_id=True)
    err2 = can.Message(timestamp=1.5, arbitration_id=0x20000080, is_error_frame=True, is_extended_id=True)
    batch = [counts(0, 1.0, 10), counts(1, 1.0, 20), err1, heartbeat(0, 1.1, AxisState.IDLE),
             counts(0, 1.2, 11), counts(1, 1.2, 21), heartbeat(0, 1.3, AxisState.CLOSED_LOOP_CONTROL), err2]
    kept, shed = newest_per_id(batch)
    assert shed == 3
    assert kept == [err1, batch[4], batch[5], batch[6], err2]
    same_id_other_format = can.Message(timestamp=1.4, arbitration_id=batch[0].arbitration_id, is_extended_id=True)
    assert newest_per_id([batch[0], same_id_other_format]) == ([batch[0], same_id_other_format], 0)


class QueueBus:
    """Frames waiting in a socket, in arrival order."""

    def __init__(self, frames: list[can.Message]) -> None:
        self.queue = deque(frames)
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.queue.popleft() if self.queue else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)


@pytest.fixture
def bridge() -> Iterator[Bridge]:
    cfg = load_config(None, [f'zenoh.endpoint="tcp/127.0.0.1:{free_port()}"', "bridge.max_frame_lag=0.5"])
    comp = Component("bridge", cfg)
    b = Bridge(cfg, comp, QueueBus([]))  # type: ignore[arg-type]
    b.published = {"rx": [], "ticks": []}  # type: ignore[attr-defined]
    b.pub_rx.put = b.published["rx"].append  # type: ignore[attr-defined, method-assign]
    b.pub_ticks.put = b.published["ticks"].append  # type: ignore[attr-defined, method-assign]
    try:
        yield b
    finally:
        comp.close()


def backlog(start: float, samples: int, period: float = 0.1) -> list[can.Message]:
    """Both axes' counts and heartbeats, `samples` periods of them from `start`; counts rise by 100 a period."""
    out = []
    for k in range(samples):
        t = start + k * period
        out += [counts(0, t, 100 * k), counts(1, t, 100 * k),
                heartbeat(0, t, AxisState.IDLE if k < samples - 1 else AxisState.CLOSED_LOOP_CONTROL),
                heartbeat(1, t, AxisState.CLOSED_LOOP_CONTROL)]
    return out


def test_a_bridge_behind_decodes_the_newest_frame_of_each_id(bridge: Bridge, caplog: pytest.LogCaptureFixture):
    frames = backlog(time.time() - 30.0, 50)  # 30 s behind: an overloaded computer
    bridge.bus.queue.extend(frames)  # type: ignore[attr-defined]
    with caplog.at_level(logging.INFO, logger="bridge"):
        assert bridge.pump() == len(frames)  # one drain takes the whole backlog
    counters = bridge.comp.counters
    assert counters.get("rx_frames") == 200 and counters.get("shed_frames") == 196
    assert len(bridge.published["rx"]) == 4  # type: ignore[attr-defined]
    (ticks,) = bridge.published["ticks"]  # type: ignore[attr-defined]
    assert list(ticks.shadow_count) == [4900, 4900]  # the newest counts: no distance lost
    assert bridge.both_closed_loop()  # the newest heartbeats, not the first IDLE ones
    behind = [r for r in caplog.records if "behind the bus" in r.getMessage()]
    assert len(behind) == 1 and "30." in behind[0].getMessage()


def test_a_bridge_in_time_decodes_every_frame_and_says_when_it_caught_up(bridge: Bridge,
                                                                          caplog: pytest.LogCaptureFixture):
    now = time.time()
    bridge.bus.queue.extend(backlog(now - 0.3, 3))  # type: ignore[attr-defined]  # all within max_frame_lag
    while bridge.pump():
        pass
    assert bridge.comp.counters.get("shed_frames") == 0
    assert len(bridge.published["rx"]) == 12 and len(bridge.published["ticks"]) == 3  # type: ignore[attr-defined]

    with caplog.at_level(logging.INFO, logger="bridge"):
        bridge.bus.queue.extend(backlog(now - 10.0, 5))  # type: ignore[attr-defined]
        bridge.pump()
        bridge.caught_up(time.monotonic() + CAUGHT_UP_AFTER / 2)  # still in the episode
        bridge.bus.queue.extend(backlog(now - 10.0, 5))  # type: ignore[attr-defined]  # behind again: no new warning
        bridge.pump()
        bridge.caught_up(time.monotonic() + CAUGHT_UP_AFTER + 0.1)
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2 and messages[0].startswith("bridge is 10.00 s behind the bus")
    assert messages[1] == "bridge caught up with the bus: 32 superseded frames shed over 0.0 s"


def test_max_frame_lag_zero_decodes_every_frame_however_late(bridge: Bridge):
    bridge.cfg.bridge.max_frame_lag = 0.0
    bridge.bus.queue.extend(backlog(time.time() - 30.0, 5))  # type: ignore[attr-defined]
    while bridge.pump():
        pass
    assert bridge.comp.counters.get("shed_frames") == 0
    assert len(bridge.published["rx"]) == 20  # type: ignore[attr-defined]


def test_a_receive_failing_mid_drain_still_handles_what_was_drained(bridge: Bridge):
    frames = backlog(time.time() - 30.0, 3)

    class FailsAfter(QueueBus):
        def recv(self, timeout: float | None = None) -> can.Message | None:
            if len(self.queue) == 4:
                raise can.CanOperationError("Network is down")
            return super().recv(timeout)

    bridge.bus = FailsAfter(frames)  # type: ignore[assignment]
    with pytest.raises(can.CanOperationError):
        bridge.pump()
    assert bridge.comp.counters.get("rx_frames") == 8  # the two samples drained before the failure
    (ticks,) = bridge.published["ticks"]  # type: ignore[attr-defined]
    assert list(ticks.shadow_count) == [100, 100]  # the newer of them
