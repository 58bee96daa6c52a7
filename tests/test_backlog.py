"""A bridge behind the bus decodes only the newest frame of each id (bridge.backlog) and says so; in time, all.
One read of the bus takes everything queued, and mirrors it on can/rx as one message."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Iterator
from typing import Any

import can
import pytest

from bridge.backlog import PLAUSIBLE_LAG, lag, newest_per_id
from bridge.core import CAUGHT_UP_AFTER, BridgeCore, Note
from bridge.node import Bridge
from tests.support.procs import free_port
from trundle import msgs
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


def core(max_frame_lag: float = 0.5) -> BridgeCore:
    return BridgeCore(load_config(None, [f"bridge.max_frame_lag={max_frame_lag}"]))


def backlog(start: float, samples: int, period: float = 0.1) -> list[can.Message]:
    """Both axes' counts and heartbeats, `samples` periods of them from `start`; counts rise by 100 a period."""
    out = []
    for k in range(samples):
        t = start + k * period
        out += [counts(0, t, 100 * k), counts(1, t, 100 * k),
                heartbeat(0, t, AxisState.IDLE if k < samples - 1 else AxisState.CLOSED_LOOP_CONTROL),
                heartbeat(1, t, AxisState.CLOSED_LOOP_CONTROL)]
    return out


def messages(notes: list[Note]) -> list[str]:
    return [n.message for n in notes]


def test_a_bridge_behind_decodes_the_newest_frame_of_each_id():
    c = core()
    frames = backlog(time.time() - 30.0, 50)  # 30 s behind: an overloaded computer
    d = c.on_frames(frames, time.time(), 100.0)
    assert c.counters["rx_frames"] == 200 and c.counters["shed_frames"] == 196 and d.shed == 196
    assert len(d.mirrored) == 4
    (ticks,) = d.ticks
    assert ticks.shadow_count == (4900, 4900)  # the newest counts: no distance lost
    assert c.both_closed_loop()  # the newest heartbeats, not the first IDLE ones
    behind = [m for m in messages(d.notes) if "behind the bus" in m]
    assert len(behind) == 1 and "30." in behind[0]


def test_a_bridge_in_time_decodes_every_frame_and_says_when_it_caught_up():
    c = core()
    now = time.time()
    d = c.on_frames(backlog(now - 0.3, 3), now, 100.0)  # all within max_frame_lag
    assert c.counters.get("shed_frames", 0) == 0
    assert len(d.mirrored) == 12 and len(d.ticks) == 3

    notes = c.on_frames(backlog(now - 10.0, 5), now, 101.0).notes
    notes += c.on_frames(backlog(now - 0.1, 1), now, 101.0 + CAUGHT_UP_AFTER / 2).notes  # in time: still an episode
    notes += c.on_frames(backlog(now - 10.0, 5), now, 102.0).notes  # behind again: no new warning
    notes += c.on_frames(backlog(now - 0.1, 1), now, 102.0 + CAUGHT_UP_AFTER + 0.1).notes
    said = messages(notes)
    assert len(said) == 2 and said[0].startswith("bridge is 10.00 s behind the bus")
    assert said[1] == "bridge caught up with the bus: 32 superseded frames shed over 1.0 s"


def test_max_frame_lag_zero_decodes_every_frame_however_late():
    c = core(max_frame_lag=0.0)
    d = c.on_frames(backlog(time.time() - 30.0, 5), time.time(), 100.0)
    assert c.counters.get("shed_frames", 0) == 0
    assert len(d.mirrored) == 20 and len(d.ticks) == 5


@pytest.fixture
def bridge() -> Iterator[Bridge]:
    cfg = load_config(None, [f'zenoh.endpoint="tcp/127.0.0.1:{free_port()}"', "bridge.max_frame_lag=0.5"])
    comp = Component("bridge", cfg)
    b = Bridge(cfg, comp, QueueBus([]))  # type: ignore[arg-type]
    b.published = {"rx": [], "ticks": []}  # type: ignore[attr-defined]
    b.pub_rx.put_bytes = lambda payload: b.published["rx"].append(  # type: ignore[attr-defined, method-assign]
        msgs.decode(payload, msgs.CAN_FRAME_ARRAY))
    b.pub_ticks.put_bytes = lambda payload: b.published["ticks"].append(  # type: ignore[attr-defined, method-assign]
        msgs.decode(payload, msgs.WHEEL_TICKS))
    try:
        yield b
    finally:
        comp.close()


def test_one_read_of_the_bus_takes_everything_queued_and_the_mirror_goes_out_once_a_period(bridge: Bridge):
    first, second = backlog(time.time() - 0.2, 2), backlog(time.time() - 0.05, 1)
    bridge.bus = QueueBus(first)  # type: ignore[assignment]
    assert bridge.pump() == 8
    assert len(bridge.published["ticks"]) == 2  # type: ignore[attr-defined]  # published at once
    bridge.bus = QueueBus(second)  # type: ignore[assignment]
    assert bridge.pump() == 4
    assert bridge.published["rx"] == []  # type: ignore[attr-defined]  # the mirror waits for bridge.mirror_period
    bridge.flush_mirror()
    (rx,) = bridge.published["rx"]  # type: ignore[attr-defined]  # both reads, in one message, in order
    assert [f.id for f in rx.frames] == [f.arbitration_id for f in first + second]
    assert msgs.to_seconds(rx.header.stamp) == pytest.approx(second[-1].timestamp, abs=1e-6)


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
    bridge.flush_mirror()
    assert bridge.core.counters.get("rx_frames") == 8  # the two samples drained before the failure
    (ticks,) = bridge.published["ticks"]  # type: ignore[attr-defined]
    assert list(ticks.shadow_count) == [100, 100]  # the newer of them


def test_an_interface_that_raises_anything_on_receive_is_a_link_fault_and_the_bridge_keeps_serving(bridge: Bridge):
    """Not only can.CanError: an interface's own bug (here a RuntimeError) must not end the bridge's loop."""
    frames = backlog(time.time() - 0.05, 1)

    class Buggy(QueueBus):
        calls = 0

        def recv(self, timeout: float | None = None) -> can.Message | None:
            self.calls += 1
            if self.calls == 1:
                raise RuntimeError("driver bug")
            return super().recv(timeout)

    bridge.bus = Buggy(frames)  # type: ignore[assignment]
    bridge.serve(until=time.monotonic() + 0.5)
    assert bridge.comp.counters.snapshot().get("recv_error") == 1
    assert bridge.core.counters.get("rx_frames") == 4  # the frames after the fault are handled


def test_the_virtual_bus_s_malformed_payloads_are_in_the_bridge_diagnostics(bridge: Bridge):
    bus = QueueBus([])
    bus.malformed = 3  # type: ignore[attr-defined]  # what ZenohBus counts when a payload does not decode
    bridge.bus = bus  # type: ignore[assignment]
    said: dict = {}
    bridge.comp.diagnostics = lambda **kw: said.update(kw)  # type: ignore[method-assign]
    bridge.diagnostics()
    assert said["extra"]["bus_malformed"] == 3


def test_a_fault_goes_out_on_diagnostics_at_once_and_a_bad_frame_waits_for_the_1_hz_report(bridge: Bridge):
    """A stall said on Zenoh's thread is published right there: left to the main loop, a stall re-armed before the
    loop's next look at the clock was never on diagnostics."""
    calls: list[dict] = []
    bridge.comp.diagnostics = lambda **kw: calls.append(kw)  # type: ignore[method-assign]
    bridge.say([Note("error", "bad_frame", "ignoring frame 0x009: too short")] * 50)
    assert calls == []  # counted, reported with the next 1 Hz diagnostics
    bridge.say([Note("error", "stalls", "axis down: left_wheel_joint WATCHDOG_TIMER_EXPIRED")])
    assert len(calls) == 1 and calls[0]["force"] is True
