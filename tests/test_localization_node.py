"""The localization process over real Zenoh: odometry on each wheel-ticks message, and a tick from the future refused.

The test plays the bridge (`wheels/ticks`, stamped with the wall clock as the bus side stamps them) and reads `odom`
and `diagnostics`.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from tests.support.nodes import Stream, launched
from trundle import msgs, topics
from trundle.config import RobotConfig
from trundle.transport import Publisher

pytestmark = pytest.mark.e2e
NS = "robot"
ROBOT = RobotConfig()
STEP = 40  # counts per tick on both wheels: a straight line forward


def ticks(t: float, counts: int) -> Any:
    left, right = ROBOT.left.direction * counts, ROBOT.right.direction * counts
    cpt = ROBOT.counts_per_wheel_turn
    return msgs.wheel_ticks(t, list(topics.WHEEL_JOINTS), [left, right], [left % 8192, right % 8192], [cpt, cpt])


def test_a_tick_stamped_an_hour_ahead_is_refused_and_odometry_goes_on(tmp_path):
    with launched("localization", tmp_path / "localization.log") as session:
        odom, diagnostics = Stream(session, topics.ODOM), Stream(session, topics.DIAGNOSTICS)
        pub = Publisher(session, topics.robot_key(NS, topics.WHEEL_TICKS), msgs.WHEEL_TICKS)
        pace, counts = threading.Event(), 0
        for _ in range(300):  # until odometry flows (a new peer link takes a moment)
            counts += STEP
            pub.put(ticks(time.time(), counts))
            if odom.count() >= 5:
                break
            pace.wait(0.01)
        assert odom.count() >= 5, "no odometry from the ticks"

        counts += STEP
        future = time.time() + 3600.0
        pub.put(ticks(future, counts))  # a corrupt clock on the bus side
        after = odom.count()
        sent_after: list[float] = []
        for _ in range(50):  # 0.5 s of normal ticks
            counts += STEP
            sent_after.append(time.time())
            pub.put(ticks(sent_after[-1], counts))
            pace.wait(0.01)
        last = odom.wait_for(lambda m: msgs.to_seconds(m.header.stamp) == pytest.approx(sent_after[-1], abs=1e-6),
                             timeout=10.0, start=after)
        assert last is not None, "odometry froze after the tick from the future"
        got = odom.snapshot(after)
        assert max(msgs.to_seconds(m.header.stamp) for m in got) < future - 3000.0  # never integrated
        assert len(got) >= 45  # one odometry per normal tick (100 Hz), a few lost at most to a busy machine
        xs = [m.pose.pose.position.x for m in got]
        assert xs[-1] > xs[0] + 0.005  # and the pose moves on with the normal ticks (50 x 40 counts: ~8 mm)
        diag = diagnostics.wait_for(lambda m: m.status[0].name == "localization"
                                    and int(msgs.diagnostic_values(m.status[0]).get("future_ticks", 0)) >= 1)
        assert diag is not None, "the refused tick is not counted"
        log = (tmp_path / "localization.log").read_text()
        assert log.count("in the future") == 1 and "localization.max_future_stamp" in log
        for s in (odom, diagnostics):
            s.close()
