"""Processes killed mid-run (SIGKILL), on the default bus: what the robot does, and how the launcher restarts them.

Control, planning, the recorder, the viewer, the bridge and localization in turn: the robot stops or drives on safely,
the launcher restarts the process, and the run picks up again: the log kept, the axes re-armed, the odom frame resumed.
Details: docs/testing.md#test_e2e_faults
"""

from __future__ import annotations

import os
import signal
import threading
import time
import warnings
from typing import Any

import can
import pytest
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from tests.support.stack_run import CFG, FAR, Commands, Run, running, speeds, wait_for
from tools.logs.log_cli import recover
from tools.runtime import viewer
from trundle import topics
from trundle.fast_cdr import joint_command
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd

pytestmark = pytest.mark.e2e


class Loop:
    """Odometry and control's wheel commands as they arrive at the test (wall time)."""

    def __init__(self, run: Run) -> None:
        self.lock = threading.Lock()
        self.odom: list[float] = []
        self.commands: list[tuple[float, bool]] = []  # (arrival, all zero)

        def on_odom(_sample: Any) -> None:
            with self.lock:
                self.odom.append(time.time())

        def on_cmd(sample: Any) -> None:
            zero = not any(joint_command(sample.payload.to_bytes()).velocity)
            with self.lock:
                self.commands.append((time.time(), zero))

        self.subs = [run.session.declare_subscriber(topics.robot_key("robot", topics.ODOM), on_odom),
                     run.session.declare_subscriber(topics.robot_key("robot", topics.WHEEL_CMD), on_cmd)]

    def moving_since(self, t: float) -> bool:
        """Odometry and only non-zero wheel commands since wall time `t`: driving on odometry."""
        with self.lock:
            since = [zero for at, zero in self.commands if at >= t]
            return bool(since) and not any(since) and any(at >= t for at in self.odom)

    def zero_after(self, killed: float) -> float | None:
        """[s] from the last odometry that came before `killed` (wall) to control's first zero command after it."""
        with self.lock:
            last = max((at for at in self.odom if at <= killed + 0.005), default=None)
            if last is None:
                return None
            zero = next((at for at, is_zero in self.commands if at > last and is_zero), None)
        return None if zero is None else zero - last


def test_control_planning_and_the_recorder_killed_are_restarted_and_the_goal_is_reached(tmp_path):
    with running(tmp_path, goal=FAR) as run:
        commands = Commands(run)
        time.sleep(1.0)  # the mirror's first batches arrive (it goes out every 0.1 s)

        killed = time.monotonic()
        os.kill(run.pid("control"), signal.SIGKILL)
        stopped = run.wait_truth(lambda s: abs(s[2]) < 1e-3 and abs(s[3]) < 1e-2, 5)  # braked to rest
        last_command = commands.last_from_control()
        wait_for(lambda: commands.zeroed_after(last_command) is not None, 5,
                 "the bridge never commanded zero on both axes after control died")
        zeroed = commands.zeroed_after(last_command)
        run.wait_truth(lambda s: s[2] > 0.2, 20)  # control restarted: driving again

        killed_planning = time.monotonic()
        os.kill(run.pid("planning"), signal.SIGKILL)
        time.sleep(1.0)  # the window in which the robot must keep driving
        driving_on = speeds(run, killed_planning, killed_planning + 1.0)

        killed_recorder = time.time()
        os.kill(run.pid("record"), signal.SIGKILL)
        time.sleep(1.0)  # the recorder's restart delay and start-up, before the run ends
        code, output, summary = run.finish()
    assert code == 0, output[-4000:]
    # the bridge's stale check runs at its command rate: zero goes out within one command period of the timeout
    within = CFG.bridge.command_timeout + 1.0 / CFG.bridge.command_rate_hz + 0.01
    assert zeroed is not None and zeroed - last_command <= within, zeroed - last_command
    assert stopped - killed <= 0.5, f"at rest {stopped - killed:.3f} s after control died"
    assert driving_on and min(driving_on) > 0.1, "the regulator stopped when planning died"
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    assert summary["restarts"] == {"control": 1, "planning": 1, "record": 1}
    assert "RESTARTED: control died and was restarted 1 time(s)" in output
    run_dir = next(tmp_path.iterdir())
    assert summary["recordings"] == ["run.mcap", "run.1.mcap"]
    recovered = recover(run_dir / "run.mcap", tmp_path / "recovered.mcap")  # killed mid-write: flushed chunks stay
    with open(tmp_path / "recovered.mcap", "rb") as f:
        kept = sum(1 for _ in make_reader(f).iter_messages(topics=["/sim/robot/ground_truth"]))
    # the recorder flushes a chunk every second: at most about that is lost
    assert kept > 100 and recovered.last_log_time * 1e-9 > killed_recorder - 1.5, (kept, recovered)
    print(f"FIGURES control kill: zero on both axes {1000 * (zeroed - last_command):.0f} ms after control's last "
          f"command, at rest {1000 * (stopped - killed):.0f} ms after the kill; recorder kill: the last "
          f"{1000 * (killed_recorder - recovered.last_log_time * 1e-9):.0f} ms before it lost")
    assert (run_dir / "logs" / "control.1.log").exists() and (run_dir / "logs" / "control.log").exists()


def test_the_bridge_and_localization_killed_stop_the_robot_and_their_restarts_resume_the_same_odom_frame(tmp_path):
    with running(tmp_path, goal=FAR) as run:
        states: list[tuple[float, int, int, int]] = []  # (monotonic, node, axis_state, axis_error) of heartbeats
        lock = threading.Lock()
        bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=run.endpoint,
                      receive_own_messages=False)
        stop = threading.Event()

        def listen() -> None:
            while not stop.is_set():
                m = bus.recv(timeout=0.1)
                if m is None:
                    continue
                node, cmd = protocol.split_id(m.arbitration_id)
                if cmd == Cmd.HEARTBEAT and not m.is_remote_frame:
                    s = protocol.decode(m.arbitration_id, bytes(m.data)).signals
                    with lock:
                        states.append((time.monotonic(), node, int(s["Axis_State"]), int(s["Axis_Error"])))

        seen = Loop(run)
        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        try:
            time.sleep(0.5)  # heartbeats flowing to the listener
            killed = time.monotonic()
            os.kill(run.pid("bridge"), signal.SIGKILL)

            def tripped() -> dict[int, float]:
                with lock:
                    return {node: at for at, node, state, error in states if at > killed
                            and state == AxisState.IDLE and error & AxisError.WATCHDOG_TIMER_EXPIRED}

            wait_for(lambda: len(tripped()) == 2, 5, "both watchdogs did not trip after the bridge died")
            trip = max(tripped().values())

            def rearmed() -> bool:
                with lock:
                    return {node for at, node, state, _e in states
                            if at > trip and state == AxisState.CLOSED_LOOP_CONTROL} == {0, 1}

            wait_for(rearmed, 20, "the restarted bridge did not re-arm both axes")
            coast = speeds(run, trip, trip + 0.3)
            wait_for(lambda: seen.moving_since(time.time() - 0.5), 10, "not driving on odometry after the re-arm")

            killed_localization = time.time()
            os.kill(run.pid("localization"), signal.SIGKILL)
            wait_for(lambda: seen.zero_after(killed_localization) is not None, 5, "control never commanded zero")
            zero_after = seen.zero_after(killed_localization)
            wait_for(lambda: seen.moving_since(time.time() - 0.5), 20, "not driving again after localization's restart")
        finally:
            stop.set()
            listener.join(timeout=2)
            bus.shutdown()
        code, output, summary = run.finish()
    assert code == 0, output[-4000:]
    within = CFG.odrive.watchdog_timeout + CFG.odrive.heartbeat_period + 0.05  # + the session's own delivery
    assert trip - killed <= within, f"tripped {trip - killed:.3f} s after the bridge died"
    assert coast and min(coast) > 0.05, "idle axes coast; they do not brake"
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    assert summary["restarts"] == {"bridge": 1, "localization": 1}
    # the ticks across both gaps were integrated in one odom frame: no jump, no restart at the origin
    assert summary["odom_vs_truth_position_m"] < 0.02
    logs = next(tmp_path.iterdir()) / "logs"
    assert "re-arming" in (logs / "bridge.1.log").read_text()
    assert "resuming the odom frame" in (logs / "localization.1.log").read_text()
    stale = CFG.control.stale_periods / CFG.control.rate_hz
    assert zero_after is not None and zero_after <= stale + 1.0 / CFG.control.rate_hz + 0.02, zero_after
    print(f"FIGURES bridge kill: both watchdogs tripped {1000 * (trip - killed):.0f} ms after it, coasting at "
          f"{min(coast):.2f}-{max(coast):.2f} m/s; odometry vs ground truth at the end "
          f"{1000 * summary['odom_vs_truth_position_m']:.1f} mm; localization kill: control at zero "
          f"{1000 * zero_after:.0f} ms after the last odometry")


def test_the_viewer_killed_is_restarted_into_a_file_of_its_own_and_the_robot_drives_on(tmp_path):
    with running(tmp_path, goal=FAR, viewer="none") as run:
        time.sleep(1.0)  # the viewer has written part of run.rrd
        killed = time.monotonic()
        os.kill(run.pid("view"), signal.SIGKILL)
        time.sleep(1.0)  # the window in which the robot must keep driving
        driving_on = speeds(run, killed, killed + 1.0)
        code, output, summary = run.finish()
    assert code == 0, output[-4000:]
    assert driving_on and min(driving_on) > 0.1, "the robot slowed down when the viewer died"
    assert summary["reached"] and summary["goal_position_error_m"] < 0.05
    assert summary["restarts"] == {"view": 1}
    assert "RESTARTED: view died and was restarted 1 time(s)" in output
    run_dir = next(tmp_path.iterdir())
    first, second = run_dir / "run.rrd", run_dir / "run.1.rrd"
    assert first.stat().st_size > 0, "the killed viewer's file is kept"
    assert viewer.closed_stats(first) is None, "a killed viewer's file must not look cleanly closed"
    # the restarted viewer's file is complete (it stopped cleanly) and holds the run from its start on
    assert viewer.closed_stats(second) is not None
    with warnings.catch_warnings():  # a live file has no chunk index: read it whole
        warnings.simplefilter("ignore")
        assert "/" + viewer.ODOM_TRACE in set(RrdReader(second).stream().collect().schema().entity_paths())
    assert (run_dir / "logs" / "view.1.log").exists()
