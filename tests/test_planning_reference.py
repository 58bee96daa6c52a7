"""The planning process over real Zenoh: a received reference path, bad reference paths, and planner = none.

The test plays localization (it answers queries on `odom`) and the user (`reference_path`, `goal_pose`) and reads
what planning serves: `planning/path`, `planning/trajectory`, `planning/goal` and its `diagnostics`.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from stack.control import planned_from
from tests.support.nodes import Stream, launched, retries, stamp_key
from trundle import msgs, topics
from trundle.transport import Publisher, encoding_for

pytestmark = pytest.mark.e2e
NS = "robot"


class Planning:
    """A running planning process: publishers for its inputs, streams of its outputs."""

    def __init__(self, session: Any) -> None:
        def pub(topic: topics.Topic) -> Publisher:
            return Publisher(session, topics.robot_key(NS, topic), topic.type)

        self.odom: Any = None  # what localization answers with
        self.odom_server = session.declare_queryable(topics.robot_key(NS, topics.ODOM), self._answer_odom)
        self.reference_path = pub(topics.REFERENCE_PATH)
        self.goal_pose = pub(topics.GOAL_POSE)
        self.path = Stream(session, topics.PLAN)
        self.trajectory = Stream(session, topics.TRAJECTORY)
        self.goal = Stream(session, topics.PLANNED_GOAL)
        self.diagnostics = Stream(session, topics.DIAGNOSTICS)

    def _answer_odom(self, query: Any) -> None:
        if self.odom is not None:
            query.reply(query.key_expr, msgs.encode(self.odom, msgs.ODOMETRY), encoding=encoding_for(msgs.ODOMETRY))

    def put_odom(self, t: float) -> None:
        """Localization's newest odometry is now stamped t."""
        self.odom = msgs.odometry(t, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0)

    def close(self) -> None:
        self.odom_server.undeclare()
        for s in (self.path, self.trajectory, self.goal, self.diagnostics):
            s.close()


@pytest.fixture
def planning(tmp_path, request):
    overrides = getattr(request, "param", ())
    with launched("planning", tmp_path / "planning.log", *overrides) as session:
        rig = Planning(session)
        try:
            yield rig
        finally:
            rig.close()


def planning_diagnostics(pred) -> Any:
    return lambda m: m.status[0].name == "planning" and pred(m.status[0])


def line(offset: float, speed: float = 0.5, step: float = 0.02, duration: float = 4.0) -> Any:
    """A straight line along x at `speed`, a pose every `step` s for `duration` s, stamped offset + time on it."""
    n = round(duration / step)
    return msgs.path(offset, "odom", [(speed * step * k, 0.0, 0.0) for k in range(n + 1)],
                     offsets=[step * k for k in range(n + 1)])


def until_served(send: Any, stream: Any, wait: float) -> Any:
    """Send until the answer shows on `stream` (a new peer link takes a moment); the answer, or None at the deadline."""
    for _ in retries():
        send()
        answer = stream.wait_for(lambda _m: True, timeout=wait)
        if answer is not None:
            return answer
    return None


def test_a_reference_path_starts_at_the_newest_odometry_stamp_and_goes_out_whole(planning):
    p = planning
    t0 = 2000.125  # odometry stamp at adoption
    path_in = line(offset=37.5)
    p.put_odom(t0)
    path_out = until_served(lambda: p.reference_path.put(path_in), p.path, 1.0)
    assert path_out is not None, "the reference path was never served on planning/path"
    assert stamp_key(path_out) == stamp_key(msgs.stamp(t0))
    assert path_out.header.frame_id == "odom"
    stamps, xs, ys, ths = msgs.path_samples(path_out)
    assert len(stamps) == len(path_in.poses) == 201
    assert stamps == pytest.approx([0.02 * k for k in range(201)], abs=1e-9)  # offsets from the first pose
    assert msgs.to_seconds(path_out.poses[0].header.stamp) == pytest.approx(t0, abs=1e-9)
    assert xs == pytest.approx([0.01 * k for k in range(201)], abs=1e-9)
    assert ys == pytest.approx([0.0] * 201, abs=1e-12) and ths == pytest.approx([0.0] * 201, abs=1e-12)

    traj = p.trajectory.wait_for(lambda _m: True, timeout=5.0)
    assert traj is not None, "no planning/trajectory"
    assert stamp_key(traj) == stamp_key(msgs.stamp(t0)) and traj.header.frame_id == "odom"
    assert traj.planner == "reference_path" and len(traj.t) == 201
    planned = planned_from(traj)  # sampled as control samples it, at odometry stamps
    for tau in (0.0, 0.02, 0.5, 1.234, 2.0, 3.999):
        ref = planned.sample(t0 + tau)
        assert tuple(ref.pose) == pytest.approx((0.5 * tau, 0.0, 0.0), abs=1e-6), tau
        assert (ref.v, ref.w) == pytest.approx((0.5, 0.0), abs=1e-6), tau
    for tau in (4.5, 10.0):  # after the end: at rest on the last pose
        ref = planned.sample(t0 + tau)
        assert tuple(ref.pose) == pytest.approx((2.0, 0.0, 0.0), abs=1e-6), tau
        assert (ref.v, ref.w) == (0.0, 0.0), tau


def test_unusable_reference_paths_are_rejected_and_counted(planning):
    p = planning
    t0 = 3000.0
    one_pose = msgs.path(t0, "odom", [(0.0, 0.0, 0.0)], offsets=[0.0])
    decreasing = msgs.path(t0, "odom", [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.2, 0.0, 0.0)], offsets=[0.2, 0.1, 0.0])
    not_a_number = msgs.path(t0, "odom", [(0.0, 0.0, 0.0), (math.nan, 0.0, 0.0)], offsets=[0.0, 0.1])
    seen = {}
    for name, bad, reason in (("one pose", one_pose, "at least two poses, got 1"),
                              ("decreasing stamps", decreasing, "strictly increasing stamps"),
                              ("nan", not_a_number, "non-finite")):
        diag = None
        p.put_odom(t0)
        for _ in retries(pace=0.1):  # until the planning diagnostics report this rejection
            p.reference_path.put(bad)
            diag = p.diagnostics.wait_for(planning_diagnostics(lambda s, r=reason: r in s.message), timeout=0.0)
            if diag is not None:
                break
        messages = {m.status[0].message for m in p.diagnostics.snapshot()}
        assert diag is not None, f"{name}: no rejection reported, diagnostics said {messages}"
        seen[name] = diag.status[0]
    assert seen["one pose"].level == msgs.ERROR
    assert seen["one pose"].message.startswith("reference path rejected")
    assert int(msgs.diagnostic_values(seen["one pose"])["rejected_reference_paths"]) >= 1
    assert int(msgs.diagnostic_values(seen["decreasing stamps"])["rejected_reference_paths"]) >= 2
    assert int(msgs.diagnostic_values(seen["nan"])["rejected_reference_paths"]) >= 3

    # none is adopted: no planning/path and no planning/trajectory by two diagnostics later (1 Hz, sent by the loop
    # that handles the requests)
    assert p.diagnostics.wait_count(p.diagnostics.count() + 2, timeout=10.0)
    assert p.path.count() == 0, "an unusable reference path was served"
    assert p.trajectory.count() == 0

    # the process survives: a usable one is adopted afterwards
    path_out = None
    p.put_odom(t0 + 1.0)
    for _ in retries():
        p.reference_path.put(line(offset=0.0, duration=1.0))
        path_out = p.path.wait_for(lambda _m: True, timeout=1.0)
        if path_out is not None:
            break
    assert path_out is not None
    assert stamp_key(path_out) == stamp_key(msgs.stamp(t0 + 1.0))


@pytest.mark.parametrize("planning", [("planning.planner=none",)], indirect=True)
def test_planner_none_serves_the_goal_as_it_is(planning):
    p = planning
    t0 = 4000.0
    goal_in = msgs.pose_stamped(123.5, "odom", 1.5, -0.7, 2.0)
    p.put_odom(t0)
    goal_out = until_served(lambda: p.goal_pose.put(goal_in), p.goal, 0.5)
    assert goal_out is not None, "the goal was never served on planning/goal"
    assert msgs.pose_xytheta(goal_out.pose) == pytest.approx((1.5, -0.7, 2.0), abs=1e-9)
    assert goal_out.header.frame_id == "odom"
    assert stamp_key(goal_out) == stamp_key(goal_in)

    # a bounded window, the goal republished, and never a path or a trajectory
    served = p.goal.count()
    p.put_odom(t0 + 0.1)
    assert p.goal.wait_count(served + 3, timeout=5.0), "planning/goal is not republished"
    assert all(msgs.pose_xytheta(m.pose) == pytest.approx((1.5, -0.7, 2.0), abs=1e-9) for m in p.goal.snapshot())
    assert p.path.count() == 0, "planner none published a planning/path"
    assert p.trajectory.count() == 0, "planner none published a planning/trajectory"
