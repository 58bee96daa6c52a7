"""A watchdog trip never silently ends a run: the whole stack driving to a goal, with an axis knocked out mid-run.

The bridge frozen past the watchdog, one axis idled by another node, the measurement path frozen on a busy machine:
each time the wheels are held or braked at zero, the run says why, and where the stack may re-arm the goal is reached.
Details: docs/testing.md#test_e2e_stall
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import can
import pytest
from mcap.reader import make_reader

from bench.stack import hogs
from tests.support.stack_run import running, speeds
from trundle import msgs, topics
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisState, Cmd
from trundle.transport import Counter, subscribe

pytestmark = pytest.mark.e2e


def freeze(pid: int, seconds: float) -> None:
    """The process does not run for `seconds`: a stall longer than the controllers' watchdog (0.2 s)."""
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)  # the length of the injected fault, not a synchronisation
    finally:
        os.kill(pid, signal.SIGCONT)


def test_a_frozen_bridge_trips_both_watchdogs_and_the_run_recovers_and_says_so(tmp_path):
    with running(tmp_path) as run:
        frozen = time.monotonic()
        freeze(run.pid("bridge"), 0.6)
        thawed = time.monotonic()
        run.wait_truth(lambda s: s[2] > 0.49, 15.0)  # re-armed: driving at full speed again
        coasting = speeds(run, frozen + 0.3, thawed)
        code, output, summary = run.finish()
    assert coasting and max(coasting) - min(coasting) > 0.02  # the idle axes let the wheels coast down
    assert code == 0, output[-4000:]
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    stall = summary["stalls"]["bridge"]
    assert stall["stalls"] >= 1 and "WATCHDOG_TIMER_EXPIRED" in stall["last"]
    assert "STALL: bridge held both wheels at zero" in output
    assert any(level == msgs.ERROR and message.startswith("stalled") for level, message in run.bridge_status)
    bridge_log = (next(tmp_path.iterdir()) / "logs" / "bridge.log").read_text()
    assert "axis down" in bridge_log and "re-arming left_wheel_joint" in bridge_log
    assert "re-arming right_wheel_joint" in bridge_log


def test_with_rearm_never_a_tripped_robot_comes_to_rest_and_stays(tmp_path):
    with running(tmp_path, "bridge.rearm=never", "scenario.timeout=15") as run:
        freeze(run.pid("bridge"), 0.6)
        rest = run.wait_truth(lambda s: abs(s[2]) < 1e-3, 10.0)  # coasted to rest, nothing drives it again
        time.sleep(2.0)  # a window to see that it stays
        later = speeds(run, rest)
        code, output, summary = run.finish()
    assert later and max(abs(v) for v in later) < 1e-3
    assert code == 1, output[-3000:]  # the goal is not reached, and the summary says why
    assert not summary["reached"] and summary["stalls"]["bridge"]["stalls"] >= 1
    bridge_log = (next(tmp_path.iterdir()) / "logs" / "bridge.log").read_text()
    assert "not re-arming (bridge.rearm = never)" in bridge_log and "re-arming left" not in bridge_log


def test_one_axis_idled_by_another_node_brakes_the_other_wheel(tmp_path):
    with running(tmp_path, "bridge.rearm=never", "scenario.timeout=15") as run:
        wheels: list[tuple[float, float, float]] = []  # (monotonic arrival, left, right) [rad/s]
        lock = threading.Lock()

        def on_wheels(m: Any) -> None:
            with lock:
                wheels.append((time.monotonic(), float(m.velocity[0]), float(m.velocity[1])))

        sub = subscribe(run.session, topics.robot_key("robot", topics.WHEEL_STATE), msgs.JOINT_STATE, on_wheels,
                        Counter())
        bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=run.endpoint)
        try:
            arb, data = protocol.encode(1, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.IDLE))
            deadline = time.monotonic() + 20
            while not any("stalled" in message for _level, message in list(run.bridge_status)):
                assert time.monotonic() < deadline, "the right axis never went down"
                if bus.has_receivers:  # a frame sent before the emulator's subscription reaches us would be lost
                    bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
                time.sleep(0.2)  # resending until the bridge reports the axis down
            idled = time.monotonic()
            time.sleep(1.5)  # the window the wheels are watched in
        finally:
            bus.shutdown()
            sub.undeclare()
        with lock:
            after = [w for w in wheels if w[0] > idled + 0.5]
        _code, _output, summary = run.finish(stop=True)  # seen what it shows: no need to wait for scenario.timeout
    assert after
    assert max(abs(left) for _t, left, _r in after) < 0.05  # the left wheel, commanded zero, braked to rest
    assert min(right for _t, _l, right in after) > 1.0  # the idle right one still coasts
    assert "right_wheel_joint IDLE" in summary["stalls"]["bridge"]["last"]


def wheel_commands(log: Path) -> list[tuple[float, float, float, float]]:
    """(publish time, stamp, left, right) of every recorded wheels/cmd: the publish time is the publisher's own Zenoh
    timestamp, so publish time - stamp is the age of the odometry when control acted on it [s]."""
    out = []
    with open(log, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=["/robot/wheels/cmd"]):
            m = msgs.decode(message.data, msgs.JOINT_STATE)
            out.append((message.publish_time * 1e-9, msgs.to_seconds(m.header.stamp), float(m.velocity[0]),
                        float(m.velocity[1])))
    return out


def test_two_hogs_and_a_frozen_measurement_path_get_zero_commands_and_nothing_acts_on_old_data(tmp_path):
    with hogs(2) as busy, running(tmp_path, "realtime.priority=0") as run:
        frozen = time.time()
        freeze(run.pid("localization"), 1.0)  # no odometry for 1 s, then a backlog of 1 s old ticks
        thawed = time.time()
        code, output, summary = run.finish()
        assert all(p.poll() is None for p in busy)  # the hogs ran all along
    run_dir = next(tmp_path.iterdir())
    with run.lock:
        truth = [(t, v, w) for t, (_a, _x, v, w) in zip(run.truth_stamps, run.truth, strict=True)]
    max_age = Config().control.max_odometry_age  # [s]
    # Both wheels brake to rest while the odometry is late: ground truth at rest over the last 0.4 s of the freeze
    # (velocity control brakes from full speed in about 0.2 s).
    at_rest = [(v, w) for t, v, w in truth if thawed - 0.4 <= t < thawed]
    assert at_rest, output[-3000:]
    assert max(abs(v) for v, _w in at_rest) < 5e-3 and max(abs(w) for _v, w in at_rest) < 0.02, at_rest
    commands = wheel_commands(run_dir / "run.mcap")
    during = [c for c in commands if frozen + 0.2 <= c[0] < thawed]
    assert during and all(c[2] == c[3] == 0.0 for c in during), during  # zero commands on the late inputs
    # Nothing acts on old data: every non-zero command was computed from odometry younger than
    # control.max_odometry_age (+0.1 s for the compute and the put themselves, on a machine this busy).
    moving = [c for c in commands if c[2] or c[3]]
    assert moving
    assert max(pub - stamp for pub, stamp, _l, _r in moving) < max_age + 0.1, [c for c in moving if c[0] - c[1] > 0.1]
    assert code == 0, output[-4000:]
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    assert summary["late_inputs"].get("stale_odometry", 0) >= 1
    assert "LATE INPUTS: control commanded zero" in output
    control_log = (run_dir / "logs" / "control.log").read_text()
    assert "odometry stale for more than" in control_log


ZENOH_OWN_REALTIME = "Watchdog "  # zenoh's shared-memory watchdog threads, real-time in every process by its choice


def thread_name(pid: int, tid: str) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
    return ""


def test_the_real_time_path_runs_under_sched_fifo_with_its_threads_and_the_rest_does_not(tmp_path):
    with running(tmp_path) as run:
        policies = {}
        for name in ("emu", "bridge", "localization", "planning", "control", "record"):
            pid = run.pid(name)
            policies[name] = {os.sched_getscheduler(int(t)) for t in os.listdir(f"/proc/{pid}/task")
                              if not thread_name(pid, t).startswith(ZENOH_OWN_REALTIME)}
        run.proc.send_signal(signal.SIGINT)
        run.finish()
    if os.geteuid() != 0:
        pytest.skip("SCHED_FIFO needs root here (the processes said so and ran normally)")
    for name in ("emu", "bridge", "localization", "control"):
        assert policies[name] == {os.SCHED_FIFO}, (name, policies[name])  # every thread, Zenoh's included
    assert policies["planning"] == {os.SCHED_OTHER} and policies["record"] == {os.SCHED_OTHER}
