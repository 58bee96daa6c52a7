"""`trundle run --no-emulator`: the stack against motor controllers it did not start, after the CAN preflight.

On this machine the "real" controllers are an emulator started on its own (as a robot's ODrives are powered on their
own), on a private virtual bus; the launcher must find them through the preflight, arm them, reach the goal, and
write the raw frames as a candump log. With nothing on the bus it must refuse to arm and start nothing that would.
"""

from __future__ import annotations

import json
import subprocess
import sys

import can
import pytest

from tests.test_e2e import free_port, processes_mentioning
from trundle.odrive import protocol
from trundle.odrive.protocol import Cmd

pytestmark = pytest.mark.e2e
TRUNDLE = [sys.executable, "-m", "trundle"]


def test_no_controllers_on_the_bus_refuses_to_arm_and_starts_no_bridge(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run([*TRUNDLE, "run", "--no-emulator", "--viewer", "off", "--zenoh", endpoint, "--out-dir",
                           str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "CAN preflight failed" in proc.stderr and "nothing is armed" in proc.stderr
    assert "left wheel (node 0, robot.left.node_id): no heartbeat" in proc.stderr
    logs = sorted(p.name for p in next(tmp_path.iterdir()).joinpath("logs").iterdir())
    assert logs == ["can-check.log", "record.log"]  # no bridge, no emulator, nothing else was started
    assert processes_mentioning(endpoint) == []


def test_external_controllers_are_checked_armed_and_driven_to_the_goal(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    emu = subprocess.Popen([*TRUNDLE, "emu", "--zenoh", endpoint], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        proc = subprocess.run([*TRUNDLE, "run", "--no-emulator", "--can-log", "candump", "--viewer", "off",
                               "--zenoh", endpoint, "--out-dir", str(tmp_path), "--goal", "1.0,0.5,0.5"],
                              capture_output=True, text=True, timeout=180)
        emu_alive = emu.poll() is None  # the launcher does not own the controllers: they outlive the run
    finally:
        emu.terminate()
        emu.wait(timeout=10)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert emu_alive
    assert "preflight: ready to arm" in proc.stderr
    run_dir = next(tmp_path.iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05  # the emulator's ground truth, recorded
    frames = list(can.LogReader(str(run_dir / "can.log")))
    sent = [protocol.split_id(m.arbitration_id) for m in frames]
    assert (0, int(Cmd.SET_AXIS_STATE)) in sent and (1, int(Cmd.SET_INPUT_VEL)) in sent  # armed and driven
    assert (0, int(Cmd.HEARTBEAT)) in sent and (1, int(Cmd.GET_ENCODER_ESTIMATES)) in sent  # and heard
    assert summary["message_counts"]["/robot/can/rx"] + summary["message_counts"]["/robot/can/tx"] == len(frames)
