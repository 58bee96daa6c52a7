"""The planning process over real Zenoh: a query plans from odometry and is answered; bad ones get error replies."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests.test_e2e import free_port
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.transport import Counter, Publisher, alive_key, encoding_for, open_session, subscribe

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


def retries(timeout: float = 30.0, pace: float = 0.05):
    """Attempts until a deadline, `pace` apart: a new peer link takes a moment before samples get through."""
    deadline = time.monotonic() + timeout
    pause = threading.Event()
    while time.monotonic() < deadline:
        yield
        pause.wait(pace)


def query(session, goal_payload: bytes, params: str) -> tuple[bool, object]:
    replies = list(session.get(f"{NS}/{topics.PLAN_SERVICE}?{params}", payload=goal_payload,
                               encoding=encoding_for(msgs.POSE_STAMPED), timeout=10.0))
    assert len(replies) == 1
    reply = replies[0]
    if reply.ok is not None:
        return True, msgs.decode(reply.ok.payload.to_bytes(), msgs.PATH)
    return False, reply.err.payload.to_string()


def test_query_plans_from_odometry_and_streams_the_reference(planning):
    session = planning
    odom_pub = Publisher(session, f"{NS}/{topics.ODOM.key}", msgs.ODOMETRY)
    references, got_ref = [], threading.Event()

    def on_ref(m):
        references.append(m)
        got_ref.set()

    ref_sub = subscribe(session, f"{NS}/{topics.REFERENCE.key}", msgs.ODOMETRY, on_ref, Counter())
    goal = msgs.encode(msgs.pose_stamped(100.0, "odom", 1.0, 1.0, math.pi), msgs.POSE_STAMPED)
    t0 = 1000.0
    ok, answer = False, None
    for _ in retries():  # until the planner has seen odometry (and the peers are linked)
        odom_pub.put(msgs.odometry(t0, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
        ok, answer = query(session, goal, "planner=reeds_shepp;v_max=0.4")
        if ok or "no odometry yet" not in str(answer):
            break
    assert ok, answer
    last = answer.poses[-1].pose
    assert (last.position.x, last.position.y) == pytest.approx((1.0, 1.0), abs=1e-6)
    assert msgs.to_seconds(answer.poses[0].header.stamp) == pytest.approx(t0)
    duration = msgs.to_seconds(answer.poses[-1].header.stamp) - t0
    assert duration > 0

    # the reference follows odometry stamps: at t0 + duration it is the goal, at rest
    references.clear()
    for _ in range(100):
        got_ref.clear()  # wait for a reference published after this odometry, not for an old one
        odom_pub.put(msgs.odometry(t0 + duration, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
        if got_ref.wait(1.0) and msgs.to_seconds(references[-1].header.stamp) == pytest.approx(t0 + duration):
            break
    ref = references[-1]
    assert msgs.to_seconds(ref.header.stamp) == pytest.approx(t0 + duration)
    assert msgs.pose_xytheta(ref.pose.pose)[:2] == pytest.approx((1.0, 1.0), abs=1e-6)
    ref_sub.undeclare()


def test_bad_queries_get_error_replies(planning):
    session = planning
    odom_pub = Publisher(session, f"{NS}/{topics.ODOM.key}", msgs.ODOMETRY)
    goal = msgs.encode(msgs.pose_stamped(1.0, "odom", 1.0, 0.5, 0.0), msgs.POSE_STAMPED)
    answer = ""
    for _ in retries():
        odom_pub.put(msgs.odometry(5.0, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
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
