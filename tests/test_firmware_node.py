"""The `trundle emu` process: help text, and a real run on a private Zenoh virtual CAN bus, stopped by SIGINT."""

from __future__ import annotations

import queue
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from firmware_emu import node
from tests.support.procs import Lines, free_port
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.odrive import protocol
from trundle.odrive.protocol import Cmd
from trundle.transport import open_session

ROOT = Path(__file__).resolve().parents[1]


def test_help_describes_the_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        node.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for needle in ("trundle emu", "ODrive", "Heartbeat", "--duration", "--zenoh", "--set", "SIGINT", "socketcan"):
        assert needle in text


def test_bad_config_exits_2() -> None:
    assert node.main(["--set", "emulator.rate_hz=-5"]) == 2


def heartbeat_of(bus: can.BusABC, node_id: int, timeout: float,
                 want: Callable[[int, int], bool] | None = None) -> tuple[int, int]:
    """(axis_error, axis_state) of the next heartbeat from node_id that satisfies `want`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.2)
        if msg is None or msg.arbitration_id != (node_id << 5) | 0x01:
            continue
        error, state = struct.unpack_from("<IB", bytes(msg.data))
        if want is None or want(error, state):
            return error, state
    raise AssertionError(f"no matching heartbeat from node {node_id} within {timeout} s")


def send(bus: can.BusABC, node_id: int, cmd: Cmd, **signals: float) -> None:
    arb, data = protocol.encode(node_id, cmd, **signals)
    bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))


def test_emulator_process_on_the_virtual_bus_and_clean_sigint() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "emu", "--zenoh", endpoint], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines = Lines(proc)
    bus = None
    session = None
    try:
        lines.wait_for("emu ready", timeout=20)
        ground_truth: queue.Queue[object] = queue.Queue()
        session = open_session(ZenohConfig(endpoint=endpoint))
        sub = session.declare_subscriber(topics.sim_key(topics.GROUND_TRUTH, "robot"),
                                         lambda s: ground_truth.put(msgs.decode(s.payload.to_bytes(), msgs.ODOMETRY)))
        bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=endpoint)
        assert heartbeat_of(bus, 0, timeout=5) == (0, 1)
        assert heartbeat_of(bus, 1, timeout=5) == (0, 1)
        send(bus, 0, Cmd.SET_AXIS_STATE, Axis_Requested_State=8)
        assert heartbeat_of(bus, 0, timeout=2, want=lambda e, s: s == 8) == (0, 8)
        # No Set_Input_Vel follows: the watchdog must drop the axis to IDLE and the heartbeat must say why.
        assert heartbeat_of(bus, 0, timeout=3, want=lambda e, s: e != 0) == (protocol.AxisError.WATCHDOG_TIMER_EXPIRED,
                                                                             1)
        odom = ground_truth.get(timeout=5)
        assert odom.header.frame_id == "world" and odom.child_frame_id == "base_link"
        assert abs(msgs.to_seconds(odom.header.stamp) - time.time()) < 1.0
        sub.undeclare()
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if bus is not None:
            bus.shutdown()
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = lines.rest()
    assert "nodes left=0 right=1" in log and "1000 Hz" in log
    assert "watchdog expired" in log
    assert "stopped at sim time" in log
    assert "Traceback" not in log
