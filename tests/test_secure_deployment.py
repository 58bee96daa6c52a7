"""The robot and its base station through `trundle router` with mutual TLS and access control (`trundle certs`,
router.certs), the whole stack as processes on loopback: the authorised path reaches the goal, though the router is
killed mid-run and restarted (the base's recorder and viewer rejoin by themselves, the recorder logs the gap); a
session with no certificate cannot join; one with the base's certificate cannot move the robot by publishing wheel
commands, as the emulator's ground truth shows, while the same commands from the robot's side do move it."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from tests.support.procs import Lines, free_port, processes_mentioning
from tools.logs.mcap_log import read_metadata
from tools.runtime import certs, viewer
from trundle import msgs, topics
from trundle.transport import zenoh_config

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[1]
START_S = 60.0  # [s] for the processes to be up on a busy 2-core machine
RUN_S = 120.0  # [s] for the base's run to end
PUSH_S = 1.0  # [s] of wheel commands sent by a session that should not, or should, be able to
WHEEL_SPEED = 5.0  # [rad/s] those commands ask of both wheels: 0.25 m/s


class Truth:
    """The newest ground-truth position of the robot, through the router."""

    def __init__(self, session: zenoh.Session) -> None:
        self.xy: tuple[float, float] | None = None
        self.count = 0
        self.arrived = threading.Event()
        self._sub = session.declare_subscriber(topics.sim_key(topics.GROUND_TRUTH, "robot"), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        p = msgs.decode(sample.payload.to_bytes(), msgs.ODOMETRY).pose.pose.position
        self.xy, self.count = (p.x, p.y), self.count + 1
        self.arrived.set()

    def after(self, n: int, timeout: float) -> tuple[float, float]:
        """The position once `n` more samples have come in (the plant has moved on past what was in flight)."""
        target, deadline = self.count + n, time.monotonic() + timeout
        while self.count < target:
            assert time.monotonic() < deadline, "ground truth stopped coming"
            time.sleep(0.01)  # polling the counter the subscriber advances
        assert self.xy is not None
        return self.xy


def push(session: zenoh.Session) -> None:
    """Wheel commands on robot/wheels/cmd at 100 Hz for PUSH_S, as control sends them."""
    pub = session.declare_publisher(topics.robot_key("robot", topics.WHEEL_CMD))
    end = time.monotonic() + PUSH_S
    while time.monotonic() < end:
        pub.put(msgs.encode(msgs.joint_state(time.time(), list(topics.WHEEL_JOINTS),
                                             velocity=[WHEEL_SPEED, WHEEL_SPEED]), msgs.JOINT_STATE))
        time.sleep(0.01)  # the command rate, not a synchronisation
    pub.undeclare()


def test_tls_and_access_control_let_the_base_send_goals_but_never_wheel_commands(tmp_path):
    d = tmp_path / "certs"
    certs.write_certs(d, ["router", "base", *certs.robot_roles(["robot"])], [])
    router_ep, robot_ep = f"tls/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    # the profiles name the certificates: each robot process its own (robot.control, ...), the base's base.crt
    secure = ["--set", f'zenoh.connect=["{router_ep}"]', "--set", f'zenoh.certs="{d}"']
    spawn = lambda *a: subprocess.Popen([sys.executable, "-m", "trundle", *a], cwd=ROOT, text=True,  # noqa: E731
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    router = spawn("router", "--listen", router_ep, "--set", f'router.certs="{d}"')
    robot: subprocess.Popen[str] | None = None
    base: subprocess.Popen[str] | None = None
    try:
        Lines(router).wait_for("access control on", START_S)
        robot = spawn("run", "--role", "robot", "--zenoh", robot_ep, "--out-dir", str(tmp_path / "robot"),
                      *secure)
        robot_log = Lines(robot)
        robot_log.wait_for("serving until stopped", START_S)
        base = spawn("run", "--role", "base", "--goal", "1.2,0.4,0", "--out-dir", str(tmp_path / "base"),
                     *secure)
        base_log = Lines(base)
        base_log.wait_for("goal sent", START_S)
        # the router dies mid-run and comes back: the robot carries on by itself, the base's processes rejoin
        router.kill()
        router.wait()
        killed = time.monotonic()
        router = spawn("router", "--listen", router_ep, "--set", f'router.certs="{d}"')
        Lines(router).wait_for("access control on", START_S)
        down_s = time.monotonic() - killed
        base.wait(timeout=RUN_S)
        assert base.returncode == 0, base_log.text()[-6000:]  # the authorised path: goal sent, planned, reached
        run_dir = next((tmp_path / "base").iterdir())
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["reached"] and summary["goal_position_error_m"] < 0.02, summary
        gaps = {k: json.loads(v) for k, v in read_metadata(run_dir / "run.mcap").get("gaps", {}).items()}
        assert gaps.get("robot/odom", {}).get("longest_s", 0) > 0.5 * down_s, (gaps, down_s)  # what it cost, said
        closed = viewer.closed_stats(run_dir / "run.rrd")  # the viewer rejoined too, and went on pairing poses
        assert closed is not None and closed["pose_pairs"] > 100, closed

        with pytest.raises(zenoh.ZError):  # no certificate: the handshake fails, nothing joins
            zenoh.open(zenoh_config([], [router_ep], mode="client"))

        as_base = zenoh.open(zenoh_config([], [router_ep], mode="client", tls=(str(d), "base")))
        as_robot = zenoh.open(zenoh_config([], [router_ep], mode="client", tls=(str(d), "robot.control")))
        try:
            truth = Truth(as_base)  # anyone authenticated may listen
            assert truth.arrived.wait(START_S)
            start = truth.after(10, START_S)
            push(as_base)
            held = truth.after(50, START_S)  # half a second more: any motion would show
            moved_by_base = math.dist(start, held)
            push(as_robot)  # the same commands with control's own certificate: the path itself works
            moved_by_robot = math.dist(held, truth.after(50, START_S))
        finally:
            as_base.close()
            as_robot.close()
        assert moved_by_base < 0.001, moved_by_base  # refused at the router: the wheels never turned
        assert moved_by_robot > 0.01, moved_by_robot
    finally:
        for proc in (base, robot, router):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (base, robot, router):
            if proc is not None:
                try:
                    proc.wait(timeout=30)  # stderr is read by Lines, stdout holds the summary alone
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    # it served until stopped, and stopped cleanly
    assert robot is not None and robot.returncode == 0, robot_log.text()[-4000:]
    assert processes_mentioning(robot_ep) == []
