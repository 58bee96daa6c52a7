"""The emulator and the bridge as separate processes on SocketCAN vcan0: encoder frames flow (at their rate where
the kernel keeps real time), wheel-speed commands produce motion, and the controllers' watchdog stops the wheels
when commands stop."""

from __future__ import annotations

import time

import can
import pytest

from tests.vcan.conftest import ENCODER_PERIOD, START_TIMEOUT, WATCHDOG_TIMEOUT, Latest, Procs, command, mean_velocity
from trundle import topics
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd

pytestmark = pytest.mark.timeout(300)


@pytest.mark.realtime
def test_wheel_states_come_at_the_encoder_rate_one_per_pair_of_axis_frames(session, procs: Procs):
    wheels = Latest(session, topics.WHEEL_STATE)
    procs.start("emu")
    procs.start("bridge").wait_for("both axes in CLOSED_LOOP_CONTROL", START_TIMEOUT)
    # Wheel states at about the encoder rate, one per pair of axis frames. The emulator catches up with real time
    # after a stall by running several steps, and their frames, at once, so a window can see more than the nominal
    # rate (up to 1.5x measured); never fewer than most of it, never twice it (twice: the axes' frames unpaired).
    # The window opens at the first wheel state this session receives, not at the bridge's log line: until Zenoh has
    # matched this subscriber to the bridge's publisher the states pass it by, and a window opened earlier measured
    # 0 Hz.
    wheels.wait(lambda s: True, START_TIMEOUT, "a first wheel state")
    t0 = time.monotonic()
    time.sleep(5.0)  # the measuring window
    rate = len(wheels.since(t0)) / (time.monotonic() - t0)
    assert 0.7 / ENCODER_PERIOD <= rate < 2.0 / ENCODER_PERIOD, f"wheel states at {rate:.1f} Hz"


def test_frames_flow_commands_move_the_wheels_and_the_watchdog_stops_them(session, procs: Procs):
    wheels = Latest(session, topics.WHEEL_STATE)
    procs.start("emu")
    bridge = procs.start("bridge")
    bridge.wait_for("both axes in CLOSED_LOOP_CONTROL", START_TIMEOUT)
    wheels.wait(lambda s: True, START_TIMEOUT, "a first wheel state")  # encoder frames flow, as wheel states

    # commands produce motion at the commanded speed
    command(session, 3.0, -2.0, seconds=4.0)
    left, right = mean_velocity(wheels.since(time.monotonic() - 1.0))
    assert left == pytest.approx(3.0, rel=0.05) and right == pytest.approx(-2.0, rel=0.05)

    # commands stop: the bridge sends zeros once they are stale, and the wheels stop
    wheels.wait(lambda s: abs(s.velocity[0]) < 0.05 and abs(s.velocity[1]) < 0.05, 10.0, "stopped wheels")

    # the bridge dies: nothing feeds the controllers' watchdogs any more, and they idle the axes with the error
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        procs.kill("bridge")
        killed = time.monotonic()
        seen: dict[int, tuple[int, float]] = {}  # node: (axis state, seconds after the kill) at the first expiry
        while len(seen) < 2 and time.monotonic() - killed < 30:
            frame = bus.recv(timeout=0.5)
            if frame is None or protocol.split_id(frame.arbitration_id)[1] != Cmd.HEARTBEAT:
                continue
            decoded = protocol.decode(frame.arbitration_id, bytes(frame.data))
            if int(decoded.signals["Axis_Error"]) & AxisError.WATCHDOG_TIMER_EXPIRED:
                seen.setdefault(decoded.node_id, (int(decoded.signals["Axis_State"]), time.monotonic() - killed))
    assert sorted(seen) == [0, 1], f"watchdog expiry reported by {sorted(seen)} only"
    for node, (state, after) in seen.items():
        assert state == AxisState.IDLE, node
        assert after >= WATCHDOG_TIMEOUT * 0.5, f"node {node} reported expiry {after:.2f} s after the kill"
