"""The control process over real Zenoh: tracking, refusal, staleness, saturation and a bad controller name.

The test plays localization and planning from a feeder thread and tells each output apart by its inputs' stamps.
Details: docs/testing.md#test_control_node
"""

from __future__ import annotations

import contextlib
import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from stack.core.controllers import CONTROLLERS, make_controller
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D
from stack.core.reference import RefSample
from stack.core.speed_limiter import SpeedLimits, limit
from tests.support.nodes import NS, Stream, launched, stamp_key
from tests.support.procs import free_port
from trundle import msgs, topics
from trundle.config import ControlConfig, RobotConfig
from trundle.transport import Publisher, encoding_for

pytestmark = pytest.mark.e2e
ROBOT = RobotConfig()
DRIVE = DiffDrive(ROBOT.wheel_radius, ROBOT.wheel_separation)
CONTROL = ControlConfig()
TEST_STALE_PERIODS = 25  # 0.5 s at 50 Hz (see the `control` fixture)
LIMITS = SpeedLimits(ROBOT.max_linear_speed, ROBOT.max_angular_speed, ROBOT.max_wheel_speed)


class Feeder:
    """Publishes the latest goal, trajectory and odometry (in that order) every 10 ms from a thread; odometry is
    stamped with the stamp given plus 10 ms per publication, as an encoder stream advances. (Control takes a
    trajectory once: the repeats, same t0, are ignored; they only make sure one gets through a new peer link.)"""

    ORDER = (topics.PLANNED_GOAL, topics.TRAJECTORY, topics.ODOM)
    PERIOD = 0.01
    ADVANCING = (topics.ODOM.key,)

    def __init__(self, session: Any) -> None:
        self.pubs = {t.key: Publisher(session, topics.robot_key(NS, t), t.type) for t in self.ORDER}
        self.lock = threading.Lock()
        self.current: dict[str, tuple[Any, float]] = {}
        self.k = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def feed(self, odom: Any = None, trajectory: Any = None, goal: Any = None) -> None:
        """From now on publish these (None: not that topic), odometry from its own stamp on."""
        with self.lock:
            given = {topics.ODOM.key: odom, topics.TRAJECTORY.key: trajectory, topics.PLANNED_GOAL.key: goal}
            self.current = {k: (m, msgs.to_seconds(m.header.stamp)) for k, m in given.items() if m is not None}
            self.k = 0

    def _run(self) -> None:
        while not self.stop.is_set():
            with self.lock:
                current, k = dict(self.current), self.k
                self.k += 1
            for t in self.ORDER:
                if t.key in current:
                    msg, base = current[t.key]
                    if t.key in self.ADVANCING:
                        msg.header.stamp = msgs.stamp_after(base, k * self.PERIOD)
                    self.pubs[t.key].put(msg)
            self.stop.wait(self.PERIOD)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


class Rig:
    """A running control process with the feeder and the streams it answers on."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self.cmd_vel = Stream(session, topics.CMD_VEL)
        self.wheels = Stream(session, topics.WHEEL_CMD)
        self.status = Stream(session, topics.CONTROL_STATUS)
        self.reference = Stream(session, topics.REFERENCE)
        self.diagnostics = Stream(session, topics.DIAGNOSTICS)
        self.feeder = Feeder(session)

    def close(self) -> None:
        self.feeder.close()
        for s in (self.cmd_vel, self.wheels, self.status, self.reference, self.diagnostics):
            s.close()

    def output_at(self, stream: Stream, stamp: Any, timeout: float = 5.0) -> Any:
        """The newest message of `stream` stamped `stamp` (waiting for one)."""
        first = stream.wait_for(lambda m: stamp_key(m) == stamp_key(stamp), timeout)
        assert first is not None, f"no {stream.sub.key_expr} stamped {msgs.to_seconds(stamp)}"
        return [m for m in stream.snapshot() if stamp_key(m) == stamp_key(stamp)][-1]


@pytest.fixture
def control(tmp_path):
    """start(*overrides) -> Rig: the control process with `--set` overrides, stopped (exit 0 asserted) at the end.

    The tests' inputs carry synthetic stamps (3000 s since the epoch, ...), so the wall-clock age check of odometry
    is off unless a test turns it on (control.max_odometry_age, tested on its own below). So is a stale guard as
    tight as the default (3 periods, 60 ms): the feeder is a Python thread in a test process on a busy machine, and a
    test of refusal or tracking must not fail on a feeder that paused. The staleness test sets the default back."""
    with contextlib.ExitStack() as stack:

        def start(*overrides: str) -> Rig:
            session = stack.enter_context(launched("control", tmp_path / "control.log", "control.max_odometry_age=0",
                                                   f"control.stale_periods={TEST_STALE_PERIODS}", *overrides))
            rig = Rig(session)
            stack.callback(rig.close)
            return rig

        yield start


def since(t: float, horizon: float = 100.0) -> Callable[[Any], bool]:
    """Stamped in [t, t + horizon) [s]: an output of odometry fed from t on (the synthetic stamps are far from the
    wall-clock stamps of the ticks control sends while it has no odometry)."""
    first, last = stamp_key(msgs.stamp(t)), stamp_key(msgs.stamp(t + horizon))
    return lambda m: first <= stamp_key(m) < last


def state(status_msg: Any) -> str:
    return status_msg.status[0].message


def values(status_msg: Any) -> dict[str, str]:
    return msgs.diagnostic_values(status_msg.status[0])


def vw(cmd: Any) -> tuple[float, float]:
    return cmd.twist.linear.x, cmd.twist.angular.z


def odometry(t: float, x: float, y: float, theta: float) -> Any:
    return msgs.odometry(t, "odom", "base_link", x, y, theta, 0.0, 0.0)


def held(t: float, x: float, y: float, theta: float, v: float, w: float, duration: float = 1000.0) -> Any:
    """A trajectory from t0 = t that holds the pose (x, y, theta) with inputs (v, w) throughout: not a motion of
    (11.13), but it makes every sample the same, so a test knows the reference of any tick exactly."""
    n = 3
    return msgs.trajectory(msgs.stamp(t), "odom", "test", ([0.0, duration / 2, duration], [x] * n, [y] * n,
                                                           [theta] * n, [v] * n, [w] * n))


def control_diagnostics(pred: Callable[[dict[str, str]], bool]) -> Callable[[Any], bool]:
    return lambda m: m.status[0].name == "control" and pred(msgs.diagnostic_values(m.status[0]))


def test_nonlinear_tracks_with_the_feedforward_then_corrects_a_lateral_offset(control):
    rig = control("control.controller=nonlinear")
    v_d, w_d, xd, yd, thd = 0.3, 0.1, 1.0, 2.0, 0.3
    s1 = 1000.25
    rig.feeder.feed(odom=odometry(s1, xd, yd, thd), trajectory=held(s1, xd, yd, thd, v_d, w_d))
    cmd = rig.cmd_vel.wait_for(lambda m: since(s1)(m) and vw(m) == pytest.approx((v_d, w_d), abs=1e-3))
    assert cmd is not None, f"cmd_vel never reached the feedforward: last {rig.cmd_vel.snapshot()[-1:]}"
    status = rig.output_at(rig.status, cmd.header.stamp)
    assert state(status) == "tracking"
    assert values(status)["trajectory_stamp"] == str(msgs.to_nanoseconds(msgs.stamp(s1)))
    ref = rig.output_at(rig.reference, cmd.header.stamp)  # the sample it tracked, at the odometry stamp
    assert msgs.pose_xytheta(ref.pose.pose) == pytest.approx((xd, yd, thd), abs=1e-9)
    assert (ref.twist.twist.linear.x, ref.twist.twist.angular.z) == pytest.approx((v_d, w_d), abs=1e-12)
    assert float(values(status)["error"]) == pytest.approx(0.0, abs=1e-6)
    assert float(values(status)["scale"]) == 1.0
    wheels = rig.output_at(rig.wheels, cmd.header.stamp)
    assert list(wheels.name) == list(topics.WHEEL_JOINTS)
    expected_wheels = DRIVE.wheel_speeds(Twist2D(v_d, w_d))
    assert list(wheels.velocity) == pytest.approx([expected_wheels.left, expected_wheels.right], abs=1e-3)

    # 0.2 m to the left of the reference (same heading), on a new trajectory: the command is exactly the controller's
    # on (pose, sample)
    s2 = s1 + 1.0
    x, y = xd - 0.2 * math.sin(thd), yd + 0.2 * math.cos(thd)
    sample = RefSample(Pose2D(xd, yd, thd), v_d, w_d, v_d * math.cos(thd), v_d * math.sin(thd))
    expected = make_controller("nonlinear").update(Pose2D(x, y, thd), sample, None)
    # (11.71)(11.72): e1 = e3 = 0, e2 = -0.2 m: u1 = 0, u2 = -k2 v_d e2 = +0.06, so w = w_d - u2 < w_d (turn right,
    # toward the reference) and v = v_d
    assert (expected.twist.v, expected.twist.omega) == pytest.approx((v_d, w_d - 1.0 * v_d * 0.2), abs=1e-12)
    rig.feeder.feed(odom=odometry(s2, x, y, thd), trajectory=held(s2, xd, yd, thd, v_d, w_d))
    cmd = rig.cmd_vel.wait_for(lambda m: since(s2)(m)
                               and vw(m) == pytest.approx((expected.twist.v, expected.twist.omega), abs=1e-6))
    last = [m for m in rig.cmd_vel.snapshot() if since(s2)(m)][-1:]
    assert cmd is not None, f"expected {expected.twist}, got {[vw(m) for m in last]}"
    later = rig.cmd_vel.wait_for(since(s2 + 0.1))
    assert later is not None
    v, w = vw(later)  # and it stays there
    assert (v, w) == pytest.approx((expected.twist.v, expected.twist.omega), abs=1e-6)
    assert w < w_d - 0.05 and v == pytest.approx(v_d, abs=1e-6)
    status = rig.output_at(rig.status, cmd.header.stamp)
    assert state(status) == "tracking"
    assert float(values(status)["error"]) == pytest.approx(0.2, abs=1e-6)


def test_approx_linearization_refuses_a_spin_and_keeps_running(control):
    rig = control("control.controller=approx_linearization")
    s = 2000.5
    rig.feeder.feed(odom=odometry(s, 0.5, -0.5, 1.0), trajectory=held(s, 0.5, -0.5, 1.0, 0.0, 0.5))
    i = rig.status.wait_index(lambda m: state(m) == "refused_reference")
    assert i is not None, f"never refused: states {sorted({state(m) for m in rig.status.snapshot()})}"
    refused = rig.status.snapshot(i)[0]
    assert stamp_key(refused) == stamp_key(msgs.stamp(s))  # the first odometry fed
    # still publishing, and every command so far (waiting or refused) is exactly zero
    n = rig.cmd_vel.count()
    assert rig.cmd_vel.wait_count(n + 25, timeout=10)
    assert all(vw(m) == (0.0, 0.0) for m in rig.cmd_vel.snapshot())
    assert all(list(m.velocity) == [0.0, 0.0] for m in rig.wheels.snapshot())
    assert {state(m) for m in rig.status.snapshot(i)} == {"refused_reference"}
    diag = rig.diagnostics.wait_for(control_diagnostics(lambda v: int(v.get("refused_reference", 0)) >= 1
                                                        and v.get("state") == "refused_reference"), timeout=10)
    assert diag is not None, "the refusal is not counted in the control diagnostics"

    # and a persistent reference is tracked again
    s2 = s + 1.0
    rig.feeder.feed(odom=odometry(s2, 0.5, -0.5, 1.0), trajectory=held(s2, 0.5, -0.5, 1.0, 0.3, 0.5))
    cmd = rig.cmd_vel.wait_for(lambda m: since(s2)(m) and vw(m) == pytest.approx((0.3, 0.5), abs=1e-6))
    assert cmd is not None
    assert state(rig.output_at(rig.status, cmd.header.stamp)) == "tracking"


def test_stale_odometry_commands_zero(control):
    rig = control("control.controller=nonlinear", f"control.stale_periods={CONTROL.stale_periods}")
    s = 3000.0
    traj = held(s, 0.0, 0.0, 0.0, 0.3, 0.0)
    rig.feeder.feed(odom=odometry(s, 0.0, 0.0, 0.0), trajectory=traj)
    assert rig.cmd_vel.wait_for(lambda m: vw(m) == pytest.approx((0.3, 0.0), abs=1e-6)) is not None

    rig.feeder.feed(trajectory=traj)  # odometry stops, the trajectory is still there
    start, stopped_at = rig.status.count(), time.monotonic()
    i = rig.status.wait_index(lambda m: state(m) == "stale_odometry", timeout=5.0, start=start)
    assert i is not None, f"never stale: {[state(m) for m in rig.status.snapshot(start)][-5:]}"
    stale = rig.status.snapshot(i)[0]
    assert time.monotonic() - stopped_at < 2.0  # 3 periods of 20 ms, plus the transport
    assert vw(rig.output_at(rig.cmd_vel, stale.header.stamp)) == (0.0, 0.0)
    assert list(rig.output_at(rig.wheels, stale.header.stamp).velocity) == [0.0, 0.0]
    assert rig.status.wait_count(i + 20, timeout=10)
    later = rig.status.snapshot(i)
    assert {state(m) for m in later} == {"stale_odometry"}
    stamps = {stamp_key(m) for m in later}
    assert all(vw(m) == (0.0, 0.0) for m in rig.cmd_vel.snapshot() if stamp_key(m) in stamps)
    diag = rig.diagnostics.wait_for(control_diagnostics(lambda v: int(v.get("stale_odometry", 0)) >= 1), timeout=10)
    assert diag is not None, "the stale odometry is not counted in the control diagnostics"

    # fresh odometry: tracking again
    s2 = s + 5.0
    rig.feeder.feed(odom=odometry(s2, 0.0, 0.0, 0.0), trajectory=traj)
    cmd = rig.cmd_vel.wait_for(since(s2), timeout=10)
    assert cmd is not None
    assert state(rig.output_at(rig.status, cmd.header.stamp)) == "tracking"


def test_odometry_older_than_max_age_by_the_clock_commands_zero(control, tmp_path):
    rig = control("control.max_odometry_age=0.5")  # posture
    goal = msgs.pose_stamped(10.0, "odom", 1.0, 0.5, 0.0)
    now = time.time()
    rig.feeder.feed(odom=odometry(now, 0.0, 0.0, 0.0), goal=goal)  # current: acted on
    status = rig.status.wait_for(since(now), timeout=10)
    assert status is not None and state(status) == "regulating"
    assert vw(rig.output_at(rig.cmd_vel, status.header.stamp))[0] > 0.0

    old = time.time() - 2.0  # arriving now, but sampled 2 s ago: the measurement path is behind
    start = rig.status.count()
    rig.feeder.feed(odom=odometry(old, 0.0, 0.0, 0.0), goal=goal)
    i = rig.status.wait_index(lambda m: state(m) == "stale_odometry", timeout=5.0, start=start)
    assert i is not None, f"late odometry acted on: {[state(m) for m in rig.status.snapshot(start)][-5:]}"
    stale = rig.status.snapshot(i)[0]
    assert vw(rig.output_at(rig.cmd_vel, stale.header.stamp)) == (0.0, 0.0)
    assert list(rig.output_at(rig.wheels, stale.header.stamp).velocity) == [0.0, 0.0]
    diag = rig.diagnostics.wait_for(control_diagnostics(lambda v: int(v.get("late_odometry_ticks", 0)) >= 1),
                                    timeout=10)
    assert diag is not None, "late odometry is not counted in the control diagnostics"
    log = (tmp_path / "control.log").read_text()
    assert log.count("odometry is 2.") == 1 and "control.max_odometry_age = 0.5 s" in log  # logged once


def test_no_odometry_ever_waits_with_zero_commands(control):
    rig = control()  # posture, the default
    rig.feeder.feed(goal=msgs.pose_stamped(10.0, "odom", 1.0, 0.5, 0.0))
    assert rig.status.wait_count(1, timeout=30), "no control/status at all"
    start = rig.status.count()
    assert rig.status.wait_count(start + 40, timeout=10)  # ~0.8 s of control periods with the goal published
    assert {state(m) for m in rig.status.snapshot()} == {"waiting_for_odometry"}
    assert all(vw(m) == (0.0, 0.0) for m in rig.cmd_vel.snapshot())
    assert all(list(m.velocity) == [0.0, 0.0] for m in rig.wheels.snapshot())

    # the goal was there all along: odometry is all it lacked
    s = 4000.0
    rig.feeder.feed(odom=odometry(s, 0.0, 0.0, 0.0), goal=msgs.pose_stamped(10.0, "odom", 1.0, 0.5, 0.0))
    status = rig.status.wait_for(lambda m: state(m) == "regulating", timeout=10)
    assert status is not None
    assert vw(rig.output_at(rig.cmd_vel, status.header.stamp))[0] > 0.0


def test_posture_saturates_a_far_goal(control):
    rig = control()  # posture, the default
    s = 5000.0
    rig.feeder.feed(odom=odometry(s, 0.0, 0.0, 0.0), goal=msgs.pose_stamped(s, "odom", 5.0, 0.0, 0.0))
    status = rig.status.wait_for(lambda m: state(m) == "regulating" and since(s)(m))
    assert status is not None, f"states {sorted({state(m) for m in rig.status.snapshot()})}"
    raw = make_controller("posture").update(Pose2D(0.0, 0.0, 0.0), None, Pose2D(5.0, 0.0, 0.0))
    expected, expected_wheels, expected_scale = limit(raw.twist, DRIVE, LIMITS)
    assert raw.twist.v > LIMITS.v_max and expected_scale < 1.0  # the law asks for more than the robot may do
    v, w = vw(rig.output_at(rig.cmd_vel, status.header.stamp))
    assert 0.0 < v <= LIMITS.v_max + 1e-9
    assert abs(w) <= LIMITS.omega_max + 1e-9
    assert (v, w) == pytest.approx((expected.v, expected.omega), abs=1e-6)
    wheels = list(rig.output_at(rig.wheels, status.header.stamp).velocity)
    assert max(abs(x) for x in wheels) <= LIMITS.wheel_max + 1e-9
    assert wheels == pytest.approx([expected_wheels.left, expected_wheels.right], abs=1e-6)
    scale = float(values(status)["scale"])
    assert scale < 1.0
    assert scale == pytest.approx(expected_scale, abs=1e-4)
    assert float(values(status)["error"]) == pytest.approx(5.0, abs=1e-6)


def test_unknown_controller_exits_nonzero_naming_the_known_ones():
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "trundle", "control", "--zenoh", f"tcp/127.0.0.1:{free_port()}",
                           "--set", "control.controller=pid"], capture_output=True, text=True, timeout=60)
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, output
    assert time.monotonic() - started < 30
    assert "'pid'" in output
    for name in CONTROLLERS:
        assert name in output, output
    assert "Traceback" not in output


def test_a_tracker_that_starts_after_the_trajectory_was_sent_asks_planning_for_it(control):
    rig = control("control.controller=nonlinear")
    s = 5000.0
    served: list[Any] = []  # what planning answers a query on planning/trajectory with (nothing yet)

    def answer(query: Any) -> None:
        if served:
            query.reply(query.key_expr, msgs.encode(served[0], msgs.TRAJECTORY), encoding=encoding_for(msgs.TRAJECTORY))

    server = rig.session.declare_queryable(topics.robot_key(NS, topics.TRAJECTORY), answer)
    try:
        rig.feeder.feed(odom=odometry(s, 0.0, 0.0, 0.0))  # odometry only: the trajectory went out before control
        start = rig.status.count()
        assert rig.status.wait_count(start + 40, timeout=10)  # ~0.8 s of ticks with nothing to track
        assert {state(m) for m in rig.status.snapshot(start)} == {"waiting_for_trajectory"}
        assert all(vw(m) == (0.0, 0.0) for m in rig.cmd_vel.snapshot(start))

        served.append(held(s - 3.0, 0.0, 0.0, 0.0, 0.3, 0.0))  # planning serves one now: control asks about 1 Hz
        cmd = rig.cmd_vel.wait_for(lambda m: vw(m) == pytest.approx((0.3, 0.0), abs=1e-6), timeout=10.0)
        assert cmd is not None, f"states {sorted({state(m) for m in rig.status.snapshot()})}"
        status = rig.output_at(rig.status, cmd.header.stamp)
        assert state(status) == "tracking"
        assert values(status)["trajectory_stamp"] == str(msgs.to_nanoseconds(msgs.stamp(s - 3.0)))
    finally:
        server.undeclare()
