"""A whole `trundle run` under test (`Run`, `running`): a private endpoint, a session of the test's own watching ground
truth, diagnostics and the wheel commands, and the checks the fault tests share (stopped wheels, the goal reached,
ground truth on the goal)."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tests.support.procs import free_port, processes_mentioning
from trundle import msgs, topics
from trundle.canbus import wire
from trundle.config import Config, ZenohConfig
from trundle.odrive import protocol
from trundle.odrive.protocol import Cmd
from trundle.transport import Counter, open_session, subscribe

GOAL = (2.5, 0.0, 0.0)  # [m, m, rad]: about 8 s of driving at the default speed bound
FAR = (5.0, 0.0, 0.0)  # [m, m, rad]: about 12 s of driving, room for three faults
CFG = Config()


class Run:
    """`trundle run` to GOAL on a private endpoint, with a session on it that watches ground truth and diagnostics."""

    def __init__(self, out: Path, *overrides: str, goal: tuple[float, float, float] = GOAL,
                 viewer: str = "off") -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.out = out
        argv = [sys.executable, "-m", "trundle", "run", "--zenoh", self.endpoint, "--out-dir", str(out),
                "--viewer", viewer, "--goal", ",".join(map(str, goal))]
        for o in overrides:
            argv += ["--set", o]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lock = threading.Lock()
        self.truth: list[tuple[float, float, float, float]] = []  # (monotonic arrival, x, v, omega)
        self.truth_stamps: list[float] = []  # the stamp of each, the emulator's sim instant [s since the epoch]
        self.bridge_status: list[tuple[int, str]] = []
        self.session: Any = None
        self.subs: list[Any] = []

    def connect(self) -> None:
        """Join the stack once the launcher listens on its endpoint."""
        deadline = time.monotonic() + 60
        while self.session is None:
            try:
                self.session = open_session(ZenohConfig(endpoint=self.endpoint), rendezvous=False)
            except Exception:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise
                time.sleep(0.2)  # the launcher is still starting (importing): polling for its endpoint

        def on_truth(m: Any) -> None:
            with self.lock:
                self.truth.append((time.monotonic(), m.pose.pose.position.x, m.twist.twist.linear.x,
                                   m.twist.twist.angular.z))
                self.truth_stamps.append(msgs.to_seconds(m.header.stamp))

        def on_diag(m: Any) -> None:
            with self.lock:
                self.bridge_status += [(int(st.level[0]) if isinstance(st.level, bytes) else int(st.level),
                                        st.message) for st in m.status if st.name == "bridge"]

        self.subs = [subscribe(self.session, topics.sim_key(topics.GROUND_TRUTH, "robot"), msgs.ODOMETRY, on_truth,
                               Counter()),
                     subscribe(self.session, topics.robot_key("robot", topics.DIAGNOSTICS), msgs.DIAGNOSTIC_ARRAY,
                               on_diag, Counter())]

    def wait_truth(self, pred: Callable[[tuple[float, float, float, float]], bool], timeout: float) -> float:
        """Monotonic time of the first ground-truth sample from now on that satisfies `pred`."""
        with self.lock:
            start = len(self.truth)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                hit = next((s for s in self.truth[start:] if pred(s)), None)
            if hit is not None:
                return hit[0]
            time.sleep(0.02)  # polling the list the subscriber fills
        raise AssertionError(f"no such ground truth within {timeout} s; last {self.truth[-1:]}")

    def pid(self, component: str) -> int:
        (pid,) = [p for p in processes_mentioning(f"trundle {component} --zenoh {self.endpoint}")]
        return pid

    def finish(self, timeout: float = 120, stop: bool = False) -> tuple[int, str, dict[str, Any]]:
        """Wait for the launcher to end (or, `stop`, end it now with SIGINT: it still writes its summary); its exit
        code, output and summary."""
        if stop and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        out, err = self.proc.communicate(timeout=timeout)
        for sub in self.subs:
            sub.undeclare()
        if self.session is not None:
            self.session.close()
        (run_dir,) = sorted(self.out.iterdir())
        summary = json.loads((run_dir / "summary.json").read_text())
        assert processes_mentioning(self.endpoint) == []
        return self.proc.returncode, out + err, summary


@contextlib.contextmanager
def running(out: Path, *overrides: str, goal: tuple[float, float, float] = GOAL,
            viewer: str = "off") -> Iterator[Run]:
    run = Run(out, *overrides, goal=goal, viewer=viewer)
    try:
        run.connect()
        run.wait_truth(lambda s: s[2] > 0.2, 90)  # driving
        yield run
    finally:
        if run.proc.poll() is None:
            run.proc.send_signal(signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                run.proc.wait(timeout=60)


def speeds(run: Run, after: float, before: float = math.inf) -> list[float]:
    with run.lock:
        return [v for at, _x, v, _w in run.truth if after <= at < before]


class Commands:
    """Control's wheel commands as they arrive (wall time), and every Set_Input_Vel the bridge sent (stamp, node,
    turns/s) from the robot/can/tx mirror."""

    def __init__(self, run: Run) -> None:
        self.lock = threading.Lock()
        self.control: list[float] = []
        self.sent: list[tuple[float, int, float]] = []

        def on_tx(sample: Any) -> None:
            _stamp, _channel, frames = wire.decode(sample.payload.to_bytes())
            with self.lock:
                for f in frames:
                    node, cmd = protocol.split_id(f.arbitration_id)
                    if cmd == Cmd.SET_INPUT_VEL:
                        vel = float(protocol.decode(f.arbitration_id, f.data).signals["Input_Vel"])
                        self.sent.append((f.stamp, node, vel))

        def on_cmd(_sample: Any) -> None:
            with self.lock:
                self.control.append(time.time())

        self.subs = [run.session.declare_subscriber(topics.robot_key("robot", topics.CAN_TX), on_tx),
                     run.session.declare_subscriber(topics.robot_key("robot", topics.WHEEL_CMD), on_cmd)]

    def zeroed_after(self, t: float) -> float | None:
        """The stamp by which the bridge had commanded zero on both nodes, after wall time `t`."""
        with self.lock:
            first: dict[int, float] = {}
            for stamp, node, vel in self.sent:
                if stamp > t and vel == 0.0:
                    first.setdefault(node, stamp)
        return max(first.values()) if len(first) == 2 else None

    def last_from_control(self) -> float:
        with self.lock:
            return self.control[-1]


def wait_for(pred: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)  # polling what the subscribers fill


@contextlib.contextmanager
def ground_truth_on(endpoint: str) -> Iterator[Callable[[], Any]]:
    """Listen on `endpoint` (an emulator's own Zenoh) and keep its newest sim/robot/ground_truth; yields a getter."""
    session = open_session(ZenohConfig(endpoint=endpoint))
    newest: list[Any] = []
    lock = threading.Lock()

    def on_truth(sample: Any) -> None:
        with lock:
            newest[:] = [msgs.decode(sample.payload.to_bytes(), msgs.ODOMETRY)]

    def get() -> Any:
        with lock:
            return newest[0] if newest else None

    sub = session.declare_subscriber(topics.sim_key(topics.GROUND_TRUTH, "robot"), on_truth)
    try:
        yield get
    finally:
        sub.undeclare()
        session.close()


def assert_at(truth: Any, goal: tuple[float, float, float], tolerance: float = 0.05) -> None:
    assert truth is not None, "no ground truth from the emulator"
    x, y, theta = msgs.pose_xytheta(truth.pose.pose)
    assert math.hypot(x - goal[0], y - goal[1]) < tolerance, (x, y, theta)
    assert abs(math.remainder(theta - goal[2], math.tau)) < 2 * tolerance, (x, y, theta)
