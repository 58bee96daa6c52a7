"""`trundle can check`: the preflight judges what the stack needs before it arms the motors (judge() is pure), and
the command reads a real emulator on a private virtual bus."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support.procs import free_port
from tools.preflight.can_check import Node, judge
from trundle.config import Config
from trundle.odrive.protocol import AxisError, AxisState

DURATION = 2.0


def healthy(node_id: int, state: AxisState = AxisState.IDLE) -> Node:
    """What a controller at the default rates (10 Hz heartbeat, 100 Hz encoder) sends in DURATION."""
    return Node(node_id, heartbeats=20, encoder_estimates=200, encoder_counts=200, axis_state=int(state),
                flags={"Motor_Error_Flag": 0, "Encoder_Error_Flag": 0, "Controller_Error_Flag": 0})


def test_two_healthy_controllers_idle_or_armed_are_ready():
    assert judge({0: healthy(0), 1: healthy(1, AxisState.CLOSED_LOOP_CONTROL)}, Config(), DURATION) == []
    assert judge({0: healthy(0), 1: healthy(1), 7: Node(7)}, Config(), DURATION) == []  # other nodes: not judged


def test_a_missing_wheel_is_named_with_its_config_key():
    problems = judge({0: healthy(0)}, Config(), DURATION)
    assert len(problems) == 1 and "right wheel (node 1, robot.right.node_id): no heartbeat" in problems[0]


def test_rates_off_by_more_than_the_tolerance_are_refused_and_within_it_pass():
    slow = healthy(0)
    slow.encoder_estimates = 100  # 50 Hz where 100 Hz is configured
    problems = judge({0: slow, 1: healthy(1)}, Config(), DURATION)
    assert len(problems) == 1 and "encoder estimates at 50.0 Hz, configured 100 Hz" in problems[0]
    assert "odrive.encoder_period" in problems[0]
    near = healthy(1)
    near.heartbeats, near.encoder_estimates = 17, 230  # 8.5 Hz and 115 Hz: within 20 %
    assert judge({0: healthy(0), 1: near}, Config(), DURATION) == []
    cfg = Config()
    cfg.odrive.heartbeat_period = 0.05  # the controllers are expected at 20 Hz now
    assert any("heartbeats at 10.0 Hz, configured 20 Hz" in p for p in judge({0: healthy(0), 1: healthy(1)}, cfg,
                                                                             DURATION))


def test_rates_are_measured_in_the_frames_own_time_so_a_delivery_burst_does_not_inflate_them():
    # measured on a host losing 30 % of its CPU to the hypervisor: the emulator's frames of a 0.5 s pause came in one
    # burst inside the 2 s window (1054 frames: 125 Hz counted by arrival where 100 Hz was sent)
    from trundle.odrive import protocol

    def frames(node: Node, cmd: protocol.Cmd, n: int, period: float, **signals: float) -> None:
        arb, data = protocol.encode(node.node_id, cmd, **signals)
        for k in range(n):
            node.add(protocol.decode(arb, data), 1000.0 + k * period)

    burst = Node(0)
    frames(burst, protocol.Cmd.HEARTBEAT, 25, 0.1, Axis_Error=0, Axis_State=1, Motor_Error_Flag=0,
           Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)  # 2.5 s of frames in a 2 s window
    frames(burst, protocol.Cmd.GET_ENCODER_ESTIMATES, 251, 0.01, Pos_Estimate=0.0, Vel_Estimate=0.0)
    assert burst.heartbeats == 25 and burst.rate("heartbeats", DURATION) == pytest.approx(10.0)
    assert burst.rate("encoder_estimates", DURATION) == pytest.approx(100.0)
    assert judge({0: burst, 1: healthy(1)}, Config(), DURATION) == []
    slow = Node(0)
    frames(slow, protocol.Cmd.HEARTBEAT, 13, 0.2, Axis_Error=0, Axis_State=1, Motor_Error_Flag=0,
           Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)  # 5 Hz, in its own time
    frames(slow, protocol.Cmd.GET_ENCODER_ESTIMATES, 201, 0.01, Pos_Estimate=0.0, Vel_Estimate=0.0)
    assert any("heartbeats at 5.0 Hz, configured 10 Hz" in p for p in judge({0: slow, 1: healthy(1)}, Config(),
                                                                            DURATION))


def test_errors_flags_and_unarmable_states_are_refused():
    faulted, flagged, calibrating = healthy(0), healthy(1), healthy(1)
    calibrating.axis_state = 4  # MOTOR_CALIBRATION on an ODrive, outside our subset
    faulted.axis_error = int(AxisError.WATCHDOG_TIMER_EXPIRED)
    flagged.flags["Encoder_Error_Flag"] = 1
    problems = judge({0: faulted, 1: flagged}, Config(), DURATION)
    assert len(problems) == 2
    assert "WATCHDOG_TIMER_EXPIRED" in problems[0] and "Clear_Errors" in problems[0]
    assert "encoder error flag set" in problems[1]
    problems = judge({0: healthy(0), 1: calibrating}, Config(), DURATION)
    assert any("in state 4; the bridge arms from IDLE only" in p for p in problems)


@pytest.mark.e2e
def test_check_against_the_emulator_passes_and_a_wrong_node_id_refuses():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    trundle = [sys.executable, "-m", "trundle"]
    emu = subprocess.Popen([*trundle, "emu", "--zenoh", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)
    try:
        assert emu.stderr is not None
        for line in emu.stderr:  # the emulator says when its loop runs
            if "loop" in line and "Hz" in line:
                break
        ok = subprocess.run([*trundle, "can", "check", "--zenoh", endpoint], capture_output=True, text=True,
                            timeout=60)
        bad = subprocess.run([*trundle, "can", "check", "--zenoh", endpoint, "--set", "robot.right.node_id=5"],
                             capture_output=True, text=True, timeout=60)
    finally:
        emu.terminate()
        emu.wait(timeout=10)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "ready to arm" in ok.stdout
    rows = [line.split() for line in ok.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert [(r[0], r[1], r[2]) for r in rows] == [("0", "left", "IDLE"), ("1", "right", "IDLE")]
    assert bad.returncode == 1 and "refusing to arm" in bad.stdout
    assert "right wheel (node 5, robot.right.node_id): no heartbeat" in bad.stdout
