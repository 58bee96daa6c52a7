"""The planning process over real Zenoh: a query plans from the odometry localization answers with, and is answered;
the trajectory goes out whole; bad queries get error replies."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading

import pytest

from stack.control import planned_from
from tests.support.nodes import retries
from tests.support.procs import free_port
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.transport import Counter, alive_key, encoding_for, open_session, subscribe

pytestmark = pytest.mark.e2e
NS = "robot"


@pytest.fixture
def planning():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohConfig(endpoint=endpoint))
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "planning", "--zenoh", endpoint],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ready = threading.Event()
    token_sub = session.liveliness().declare_subscriber(alive_key(NS, "planning"), lambda _s: ready.set(),
                                                        history=True)
    try:
        assert ready.wait(60), "planning did not announce itself"
        yield session
    finally:
        token_sub.undeclare()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=20)
        session.close()
        assert code == 0, proc.stdout.read() if proc.stdout else ""


def query(session, goal_payload: bytes, params: str) -> tuple[bool, object]:
    replies = list(session.get(f"{NS}/{topics.PLAN_SERVICE}?{params}", payload=goal_payload,
                               encoding=encoding_for(msgs.POSE_STAMPED), timeout=10.0))
    assert len(replies) == 1
    reply = replies[0]
    if reply.ok is not None:
        return True, msgs.decode(reply.ok.payload.to_bytes(), msgs.PATH)
    return False, reply.err.payload.to_string()


def serve_odometry(session, odom) -> object:
    """Stand in for localization: answer queries on the odometry key with `odom`."""
    payload = msgs.encode(odom, msgs.ODOMETRY)
    return session.declare_queryable(f"{NS}/{topics.ODOM.key}", lambda q: q.reply(
        q.key_expr, payload, encoding=encoding_for(msgs.ODOMETRY)))


def test_query_plans_from_the_odometry_localization_answers_and_publishes_the_whole_trajectory(planning):
    session = planning
    trajectories, got = [], threading.Event()

    def on_trajectory(m):
        trajectories.append(m)
        got.set()

    traj_sub = subscribe(session, f"{NS}/{topics.TRAJECTORY.key}", msgs.TRAJECTORY, on_trajectory, Counter())
    goal = msgs.encode(msgs.pose_stamped(100.0, "odom", 1.0, 1.0, math.pi), msgs.POSE_STAMPED)
    t0 = 1000.25
    server = serve_odometry(session, msgs.odometry(t0, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
    ok, answer = False, None
    for _ in retries():  # until the planner's query reaches our odometry (the peers are linked)
        ok, answer = query(session, goal, "planner=reeds_shepp;v_max=0.4")
        if ok or "no odometry yet" not in str(answer):
            break
    assert ok, answer
    last = answer.poses[-1].pose
    assert (last.position.x, last.position.y) == pytest.approx((1.0, 1.0), abs=1e-6)
    assert msgs.to_seconds(answer.poses[0].header.stamp) == pytest.approx(t0)
    duration = msgs.to_seconds(answer.poses[-1].header.stamp) - t0
    assert duration > 0

    # the whole trajectory, from t0 = the odometry stamp (exactly), at full resolution, ending at the goal at rest
    assert got.wait(10.0), "no planning/trajectory published"
    traj = trajectories[-1]
    assert msgs.to_nanoseconds(traj.header.stamp) == 1000_250_000_000 and traj.planner == "reeds_shepp"
    assert traj.t[0] == 0.0 and traj.t[-1] == pytest.approx(duration, abs=1e-6)
    assert len(traj.t) > len(answer.poses) / 2 and (traj.t[1:] > traj.t[:-1]).all()
    assert (traj.x[-1], traj.y[-1]) == pytest.approx((1.0, 1.0), abs=1e-6)
    after = planned_from(traj).sample(t0 + duration + 1.0)  # as control samples it: at rest on the goal after the end
    assert tuple(after.pose)[:2] == pytest.approx((1.0, 1.0), abs=1e-6) and (after.v, after.w) == (0.0, 0.0)
    assert 0.1 < max(abs(traj.v)) <= 0.4 + 1e-9  # within the v_max asked for
    # and a query on its key answers the same trajectory (a controller that starts late asks that way)
    replies = [r for r in session.get(f"{NS}/{topics.TRAJECTORY.key}", timeout=5.0) if r.ok is not None]
    assert len(replies) == 1
    again = msgs.decode(replies[0].ok.payload.to_bytes(), msgs.TRAJECTORY)
    assert (again.t == traj.t).all() and (again.x == traj.x).all() and (again.w == traj.w).all()
    traj_sub.undeclare()
    server.undeclare()


def test_bad_queries_get_error_replies(planning):
    session = planning
    goal = msgs.encode(msgs.pose_stamped(1.0, "odom", 1.0, 0.5, 0.0), msgs.POSE_STAMPED)
    ok, answer = query(session, goal, "planner=cubic")
    assert not ok and "no odometry yet" in answer  # nobody answers for localization yet
    server = serve_odometry(session, msgs.odometry(5.0, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
    for _ in retries():
        ok, answer = query(session, goal, "planner=teleport")
        assert not ok
        if "no odometry yet" not in answer:
            break
    assert "unknown planner 'teleport'" in answer
    ok, answer = query(session, goal, "planner=cubic;k_i=2;k_f=-2")
    assert not ok and "same sign" in answer
    ok, answer = query(session, b"\x00garbage", "planner=cubic")
    assert not ok and "planning failed" in answer
    ok, answer = query(session, goal, "planner=reeds_shepp;v_max=-1")
    assert not ok and "v_max" in answer
    ok, _ = query(session, goal, "planner=chained")  # and it still plans afterwards
    assert ok
    server.undeclare()
