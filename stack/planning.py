"""Planning process: a goal pose in, the goal and a cubic Cartesian path (section 11.5.3) out.

Plans from the current odometric pose when a goal arrives on `goal_pose` (geometry_msgs/PoseStamped, frame odom) and
republishes the goal (`planning/goal`) and the path (`planning/path`, nav_msgs/Path with orientations from (11.45)) at
a fixed rate, so late subscribers get them. A goal that cannot be planned is logged and counted, never fatal.
"""

from __future__ import annotations

import argparse
import logging
import math
from typing import Any

from stack.core.cartesian_polynomial import PlanningError, plan_cubic
from stack.core.geometry import Pose2D
from trundle import msgs, topics
from trundle.component import Component, run_main
from trundle.config import Config

log = logging.getLogger("planning")


def run(cfg: Config, _args: argparse.Namespace) -> int:
    comp = Component("planning", cfg)
    goals = comp.latest(topics.GOAL_POSE)
    odometry = comp.latest(topics.ODOM)
    goal_pub = comp.publisher(topics.PLANNED_GOAL)
    path_pub = comp.publisher(topics.PLAN)
    loop = comp.rate(cfg.planning.rate_hz)
    comp.ready()
    plan: tuple[Any, Any] | None = None  # (goal message, path message) being served
    status = (msgs.OK, "waiting for a goal")
    try:
        while not comp.stop.is_set():
            odom = odometry.get()[0]
            # a goal waits (untaken) until the first odometry gives the start pose
            goal = goals.take() if odom is not None else None
            if goal is not None:
                plan, status = make_plan(cfg, goal, odom, comp)
            if plan is not None:
                goal_pub.put(plan[0])
                path_pub.put(plan[1])
            comp.diagnostics(level=status[0], message=status[1])
            loop.sleep()
    finally:
        comp.close()
    return 0


def make_plan(cfg: Config, goal: Any, odom: Any, comp: Component) -> tuple[tuple[Any, Any] | None, tuple[int, str]]:
    x, y, theta = msgs.pose_xytheta(goal.pose)
    start = Pose2D(*msgs.pose_xytheta(odom.pose.pose))
    target = Pose2D(x, y, theta)
    try:
        if not all(math.isfinite(v) for v in target):
            raise PlanningError(f"goal has non-finite values {tuple(target)}")
        path = plan_cubic(start, target, cfg.planning.k)
    except PlanningError as exc:
        comp.counters.inc("rejected_goals")
        log.error("cannot plan to goal %s: %s", tuple(target), exc)
        return None, (msgs.ERROR, f"goal rejected: {exc}")
    stamp = msgs.to_seconds(odom.header.stamp)
    frame = goal.header.frame_id or "odom"
    comp.counters.inc("plans")
    log.info("planned %.2f m from (%.3f, %.3f, %.3f) to (%.3f, %.3f, %.3f), k=%.2f", path.length(), *start, *target,
             cfg.planning.k)
    goal_msg = msgs.pose_stamped(msgs.to_seconds(goal.header.stamp), frame, *target)
    return (goal_msg, msgs.path(stamp, frame, path.sample(cfg.planning.samples))), (msgs.OK, "serving plan")


def main(argv: list[str] | None = None) -> int:
    return run_main("planning", run, argv, __doc__ or "")
