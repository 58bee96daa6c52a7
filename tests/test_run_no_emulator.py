"""`trundle run --no-emulator`: the stack against motor controllers it did not start, after the CAN preflight and the
watchdog proof.

It must find them, prove their watchdogs, arm them and reach the goal, and refuse to arm with none or watchdogs off.
Details: docs/testing.md#test_run_no_emulator
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import can
import pytest

from tests.support.heartbeats import HeartbeatLog, idle_after
from tests.support.procs import Lines, free_port, processes_mentioning
from tests.support.stack_run import assert_at, ground_truth_on
from tools.logs.mcap_log import read_decoded
from trundle.config import ZenohConfig
from trundle.odrive import protocol
from trundle.odrive.protocol import Cmd
from trundle.transport import open_session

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
    endpoint, emu_endpoint, wire = (f"tcp/127.0.0.1:{free_port()}" for _ in range(3))
    on_the_wire = ["--set", f'can.options.endpoint="{wire}"']
    goal = (1.0, 0.5, 0.5)
    with open_session(ZenohConfig(endpoint=wire)) as _wire, ground_truth_on(emu_endpoint) as truth:
        emu = subprocess.Popen([*TRUNDLE, "emu", "--zenoh", emu_endpoint, *on_the_wire],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            # max_frame_lag=0: every received frame on can/rx, even on a loaded machine (checked against the log)
            proc = subprocess.run([*TRUNDLE, "run", "--no-emulator", "--can-log", "candump", "--viewer", "off",
                                   "--zenoh", endpoint, *on_the_wire, "--set", "bridge.max_frame_lag=0",
                                   "--out-dir", str(tmp_path),
                                   "--goal", ",".join(map(str, goal))],
                                  capture_output=True, text=True, timeout=180)
            emu_alive = emu.poll() is None  # the launcher does not own the controllers: they outlive the run
            final = truth()
        finally:
            emu.terminate()
            emu.wait(timeout=10)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert emu_alive
    assert "preflight: ready to arm" in proc.stderr
    assert "watchdog proof: watchdog proven in" in proc.stderr and "watchdog proof passed" in proc.stderr
    run_dir = next(tmp_path.iterdir())
    assert "WATCHDOG_TIMER_EXPIRED" in (run_dir / "logs" / "watchdog-proof.log").read_text()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["reached"] and "goal_position_error_m" not in summary  # no ground truth on the stack's side
    assert_at(final, goal)
    frames = list(can.LogReader(str(run_dir / "can.log")))
    sent = [protocol.split_id(m.arbitration_id) for m in frames]
    assert (0, int(Cmd.SET_AXIS_STATE)) in sent and (1, int(Cmd.SET_INPUT_VEL)) in sent  # armed and driven
    assert (0, int(Cmd.HEARTBEAT)) in sent and (1, int(Cmd.GET_ENCODER_ESTIMATES)) in sent  # and heard
    mirrored = read_decoded(run_dir / "run.mcap", ["robot/can/rx", "robot/can/tx"])
    assert sum(len(m.frames) for batch in mirrored.values() for m in batch) == len(frames)


def test_controllers_without_a_watchdog_pass_the_preflight_but_fail_the_proof_and_no_bridge_starts(tmp_path):
    endpoint, wire = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    on_the_wire = ["--set", f'can.options.endpoint="{wire}"']
    with open_session(ZenohConfig(endpoint=wire)) as _wire:
        emu = subprocess.Popen([*TRUNDLE, "emu", "--zenoh", f"tcp/127.0.0.1:{free_port()}", *on_the_wire, "--set",
                                "emulator.enable_watchdog=false"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
        heard: HeartbeatLog | None = None
        try:
            Lines(emu).wait_for("emu ready", 60)
            heard = HeartbeatLog(wire)
            heard.wait_for("heartbeat of both nodes", lambda h: {x.node_id for x in h} >= {0, 1}, 30)
            proc = subprocess.run([*TRUNDLE, "run", "--no-emulator", "--viewer", "off", "--zenoh", endpoint,
                                   *on_the_wire, "--out-dir", str(tmp_path)], capture_output=True, text=True,
                                  timeout=180)
            after = heard.wait_for("both axes IDLE, no error, after the run", idle_after(time.time()))
        finally:
            if heard is not None:
                heard.close()
            emu.terminate()
            emu.wait(timeout=10)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "preflight: ready to arm" in proc.stderr  # listening cannot tell that the watchdog is off
    assert "watchdog proof failed (exit 1): not starting the bridge" in proc.stderr
    for who in ("left wheel (node 0, robot.left.node_id)", "right wheel (node 1, robot.right.node_id)"):
        assert f"{who}: still in CLOSED_LOOP_CONTROL" in proc.stderr, proc.stderr[-3000:]
    assert "axis.config.enable_watchdog = True" in proc.stderr
    logs = sorted(p.name for p in next(tmp_path.iterdir()).joinpath("logs").iterdir())
    assert logs == ["can-check.log", "record.log", "watchdog-proof.log"]  # no bridge, nothing else was started
    assert processes_mentioning(endpoint) == []
    assert any(h.state == protocol.AxisState.CLOSED_LOOP_CONTROL for h in after)  # the proof armed them ...
    assert all(h.error == 0 for h in after)  # ... no watchdog ever idled them, and the proof put them IDLE
