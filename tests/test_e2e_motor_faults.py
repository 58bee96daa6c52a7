"""The motor controllers misbehave mid-run, on the default bus: an Estop, then a Reboot, as frames on the CAN bus.

The bridge must stop both wheels, re-arm only once the estop is cleared, and re-base the rebooted counts so that the
restart is not integrated as motion; the goal is still reached.
Details: docs/testing.md#test_e2e_motor_faults
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import can
import pytest

from firmware_emu.motor import effective_inertia
from tests.support.stack_run import CFG, FAR, Commands, Run, running, speeds, wait_for
from trundle import topics
from trundle.canbus import wire
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd

pytestmark = pytest.mark.e2e


class Bus:
    """A CAN node of the test's own on the stack's virtual bus: it sends frames and hears every heartbeat, and it
    reads what the bridge sent from the robot/can/tx mirror."""

    def __init__(self, run: Run) -> None:
        self.bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=run.endpoint,
                           receive_own_messages=False)
        self.lock = threading.Lock()
        self.heartbeats: list[tuple[float, int, int, int]] = []  # (monotonic, node, axis_state, axis_error)
        self.bridge_sent: list[tuple[float, int, Cmd]] = []  # (monotonic arrival, node, cmd) from robot/can/tx
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

        def on_tx(sample: Any) -> None:
            _stamp, _channel, frames = wire.decode(sample.payload.to_bytes())
            at = time.monotonic()
            with self.lock:
                for f in frames:
                    node, cmd = protocol.split_id(f.arbitration_id)
                    if cmd in (Cmd.SET_AXIS_STATE, Cmd.CLEAR_ERRORS):
                        self.bridge_sent.append((at, node, Cmd(cmd)))

        self.sub = run.session.declare_subscriber(topics.robot_key("robot", topics.CAN_TX), on_tx)

    def _listen(self) -> None:
        while not self._stop.is_set():
            m = self.bus.recv(timeout=0.1)
            if m is None or m.is_remote_frame:
                continue
            node, cmd = protocol.split_id(m.arbitration_id)
            if cmd == Cmd.HEARTBEAT:
                s = protocol.decode(m.arbitration_id, bytes(m.data)).signals
                with self.lock:
                    self.heartbeats.append((time.monotonic(), node, int(s["Axis_State"]), int(s["Axis_Error"])))

    def send(self, node: int, cmd: Cmd, until: Callable[[float], bool], what: str) -> float:
        """Send a frame until `until(sent)` holds of what the heartbeats show (a frame sent before the emulator's
        subscription reached this session is lost: the bridge's may match first), a heartbeat period and more
        between tries; when the frame that took effect went."""
        arb, data = protocol.encode(node, cmd)
        deadline = time.monotonic() + 10
        while True:
            wait_for(lambda: self.bus.has_receivers, 5, "nobody listens on the virtual bus")
            sent = time.monotonic()
            self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            retry = sent + 3 * CFG.odrive.heartbeat_period
            while time.monotonic() < retry:
                if until(sent):
                    return sent
                time.sleep(0.01)  # polling what the listener fills
            assert time.monotonic() < deadline, what

    def seen(self, after: float, node: int, state: int, error_mask: int | None = None) -> float | None:
        """When a heartbeat of `node` after `after` first showed `state` (and, if given, `error_mask` set or, for 0,
        no error at all)."""
        with self.lock:
            for at, n, st, err in self.heartbeats:
                if at > after and n == node and st == state and (
                        error_mask is None or (err & error_mask if error_mask else err == 0)):
                    return at
        return None

    def sent_by_bridge(self, after: float, node: int) -> list[Cmd]:
        with self.lock:
            return [cmd for at, n, cmd in self.bridge_sent if at > after and n == node]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sub.undeclare()
        self.bus.shutdown()


def test_an_estop_stops_both_wheels_and_nothing_re_arms_until_someone_clears_it(tmp_path):
    with running(tmp_path, goal=FAR) as run:
        bus, commands = Bus(run), Commands(run)
        try:
            stopped_at = bus.send(0, Cmd.ESTOP, lambda t: bus.seen(t, 0, AxisState.IDLE, AxisError.ESTOP_REQUESTED)
                                  is not None, "the left heartbeat never showed the estop")
            seen = bus.seen(stopped_at, 0, AxisState.IDLE, AxisError.ESTOP_REQUESTED)
            wait_for(lambda: commands.zeroed_after(time.time() - (time.monotonic() - stopped_at)) is not None, 5,
                     "the bridge did not command zero on both axes")
            at_rest = run.wait_truth(lambda s: abs(s[2]) < 1e-3 and abs(s[3]) < 1e-2, 10)
            # nobody asks for 2 s: the bridge must neither clear the estop nor arm the axis
            wait_for(lambda: time.monotonic() > at_rest + 2.0, 5, "")
            meddled = bus.sent_by_bridge(stopped_at, 0)
            still = speeds(run, at_rest, at_rest + 2.0)
            # the operator looked, and clears it
            cleared_at = bus.send(0, Cmd.CLEAR_ERRORS, lambda t: bus.seen(t, 0, AxisState.IDLE, 0) is not None or
                                  bus.seen(t, 0, AxisState.CLOSED_LOOP_CONTROL, 0) is not None,
                                  "the left axis never showed the estop cleared")
            wait_for(lambda: bus.seen(cleared_at, 0, AxisState.CLOSED_LOOP_CONTROL, 0) is not None, 10,
                     "the bridge did not re-arm the left axis once the estop was cleared")
            rearmed = bus.seen(cleared_at, 0, AxisState.CLOSED_LOOP_CONTROL, 0)
        finally:
            bus.close()
        code, output, summary = run.finish()
    assert code == 0, output[-4000:]
    assert meddled == [], f"the bridge sent {meddled} to the estopped axis before anyone cleared it"
    assert still and max(abs(v) for v in still) < 1e-3, "the robot moved while estopped"
    assert seen is not None and seen - stopped_at <= 0.2 + 0.05  # within a heartbeat period and delivery
    # the estopped axis is IDLE and coasts, as a real one does, against its Coulomb friction alone: from the top
    # wheel speed that takes at most J_eff omega_max / tau_c (the other wheel brakes at once)
    emu, robot = CFG.emulator, CFG.robot
    omega_max = robot.max_wheel_speed * robot.gear_ratio  # [rad/s at the motor]
    coast = effective_inertia(emu.rotor_inertia, emu.robot_mass, robot.wheel_radius, robot.gear_ratio) * \
        omega_max / emu.coulomb_friction
    assert at_rest - stopped_at <= coast + 0.5, f"at rest {at_rest - stopped_at:.2f} s after the estop"
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    assert "ESTOP_REQUESTED" in summary["stalls"]["bridge"]["last"]
    assert "not re-arming left_wheel_joint (node 0): ESTOP_REQUESTED" in \
        (next(tmp_path.iterdir()) / "logs" / "bridge.log").read_text()
    print(f"FIGURES estop: seen in the heartbeat {1000 * (seen - stopped_at):.0f} ms after it, at rest "
          f"{1000 * (at_rest - stopped_at):.0f} ms after it, re-armed {1000 * (rearmed - cleared_at):.0f} ms after "
          "Clear_Errors")


def test_a_controller_reboot_mid_run_is_reported_re_armed_and_not_integrated_as_motion(tmp_path):
    with running(tmp_path, goal=FAR) as run:
        bus = Bus(run)
        try:
            time.sleep(1.5)  # drive on for a while: counts far from 0, so a restart at 0 is a jump of metres
            rebooted_at = bus.send(0, Cmd.REBOOT, lambda t: all(bus.seen(t, n, AxisState.IDLE, 0) is not None
                                                                for n in (0, 1)),
                                   "the heartbeats never showed both axes back at power-on (IDLE, no error)")
            wait_for(lambda: all(bus.seen(rebooted_at, n, AxisState.CLOSED_LOOP_CONTROL, 0) is not None
                                 for n in (0, 1)), 20, "the bridge did not re-arm both axes after the reboot")
            rearmed = max(bus.seen(rebooted_at, n, AxisState.CLOSED_LOOP_CONTROL, 0) or 0.0 for n in (0, 1))
        finally:
            bus.close()
        code, output, summary = run.finish()
    assert code == 0, output[-4000:]
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    assert summary["odom_vs_truth_position_m"] < 0.02, "the counts' restart reached odometry as motion"
    bridge_log = (next(tmp_path.iterdir()) / "logs" / "bridge.log").read_text()
    assert bridge_log.count("encoder count jumped by") == 2, bridge_log[-3000:]  # one per axis, then continuous
    assert "left_wheel_joint IDLE" in summary["stalls"]["bridge"]["last"]
    print(f"FIGURES reboot: re-armed {1000 * (rearmed - rebooted_at):.0f} ms after it; odometry vs ground truth at "
          f"the end {1000 * summary['odom_vs_truth_position_m']:.1f} mm")
