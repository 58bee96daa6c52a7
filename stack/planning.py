"""Planning process: a goal in, a planned path and a reference trajectory stream out (section 11.5).

Goals come on `goal_pose` (geometry_msgs/PoseStamped, frame odom) and are planned with the configured planner
(`planning.planner`, with `planning.params.<planner>`); or as a Zenoh query on `planning/plan` whose payload is the
goal and whose selector parameters choose the planner and its parameters
(`planning/plan?planner=reeds_shepp;v_max=0.4`); the query is answered with the nav_msgs/Path, or an error reply that
says what is wrong. A whole trajectory can also be sent on `reference_path` (nav_msgs/Path, each pose stamped with its
time on the trajectory; v_d and w_d follow by finite differences, `Trajectory.from_poses`). With `planning.planner =
"none"` a goal is served as it is, for the regulation controllers, with no path. Whatever is adopted starts at the
current odometry stamp and becomes the one served:

- `planning/goal` and `planning/path` (header stamped with the start t0, each pose with t0 + its time on the
  trajectory; at most PATH_POSES poses, evenly decimated, as the picture of the plan) when adopted, then
  again at `planning.rate_hz` (1 Hz) for late joiners;
- `planning/reference` (nav_msgs/Odometry: pose, v_d, w_d) at `planning.reference_rate_hz`, sampled at the latest
  odometry stamp, so the reference follows message time (replay at any speed gives the same samples).

An infeasible request (bounds that cannot be met, degenerate geometry, unknown planner) is logged and counted, never
fatal. The thin shell over `stack.core.planners`.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import threading
from typing import Any

from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D
from stack.core.planners import PLANNERS, Limits, Plan, plan
from stack.core.trajectory import GeometricPath, Trajectory
from trundle import msgs, topics
from trundle.component import Component, run_main
from trundle.config import Config
from trundle.transport import encoding_for

log = logging.getLogger("planning")

LIMIT_PARAMS = ("v_max", "w_max", "wheel_max")
NO_PLANNER = "none"
PATH_POSES = 1000  # poses in a published planning/path at most (the reference stream carries the full resolution)


def limits_from(cfg: Config, overrides: dict[str, Any]) -> Limits:
    robot, headroom = cfg.robot, cfg.planning.headroom
    values = {"v_max": headroom * robot.max_linear_speed, "w_max": headroom * robot.max_angular_speed,
              "wheel_max": headroom * robot.max_wheel_speed}
    for key in LIMIT_PARAMS:
        if key in overrides:
            try:
                values[key] = float(overrides.pop(key))
            except ValueError:
                raise PlanningError(f"{key} must be a number [SI units]") from None
    return Limits(values["v_max"], values["w_max"], values["wheel_max"],
                  DiffDrive(robot.wheel_radius, robot.wheel_separation))


class Served:
    """The plan being served and the odometry stamp it started at; shared by the loop and the query thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.plan: Plan | None = None
        self.t0 = 0.0
        self.goal_msg: Any = None
        self.path_msg: Any = None


def make_plan(cfg: Config, goal: Any, odom: Any, planner: str, params: dict[str, Any]) -> tuple[Plan, float]:
    target = Pose2D(*msgs.pose_xytheta(goal.pose))
    if not all(math.isfinite(v) for v in target):
        raise PlanningError(f"goal has non-finite values {tuple(target)}")
    start = Pose2D(*msgs.pose_xytheta(odom.pose.pose))
    params = dict(params)
    limits = limits_from(cfg, params)
    return plan(planner, start, target, params, limits, cfg.planning.dt), msgs.to_seconds(odom.header.stamp)


def path_message(p: Plan, t0: float, frame: str) -> Any:
    traj = p.trajectory
    step = max(1, -(-len(traj.t) // PATH_POSES))
    idx = list(range(0, len(traj.t), step))
    if idx[-1] != len(traj.t) - 1:
        idx.append(len(traj.t) - 1)  # always end on the goal
    poses = [(float(traj.x[i]), float(traj.y[i]), float(traj.theta[i])) for i in idx]
    return msgs.path(t0, frame, poses, offsets=[float(traj.t[i]) for i in idx])


def received_plan(msg: Any) -> Plan:
    """A trajectory received on reference_path as a Plan (planner 'reference_path'); PlanningError if unusable."""
    stamps, xs, ys, ths = msgs.path_samples(msg)
    if len(stamps) < 2:
        raise PlanningError(f"a reference path needs at least two poses, got {len(stamps)}")
    if not all(math.isfinite(v) for v in (*stamps, *xs, *ys, *ths)):
        raise PlanningError("the reference path has non-finite stamps or poses")
    try:
        traj = Trajectory.from_poses(stamps, xs, ys, ths)  # type: ignore[arg-type]
    except ValueError as exc:
        raise PlanningError(f"reference path: {exc} (stamp each pose with its time on the trajectory)") from None
    path = GeometricPath(traj.t, traj.x, traj.y, traj.theta, traj.v, traj.w)
    return Plan("reference_path", path.start, path.end, path, traj, {"poses": len(stamps)})


def run(cfg: Config, _args: argparse.Namespace) -> int:
    if cfg.planning.planner not in (*PLANNERS, NO_PLANNER):
        log.error("planning.planner '%s' is not a planner; choose one of %s or %s", cfg.planning.planner,
                  ", ".join(PLANNERS), NO_PLANNER)
        return 2
    unknown = sorted(set(cfg.planning.params) - set(PLANNERS))
    if unknown:
        log.error("planning.params.%s: not a planner; params are keyed by planner (%s)", unknown[0],
                  ", ".join(PLANNERS))
        return 2
    comp = Component("planning", cfg)
    goals = comp.latest(topics.GOAL_POSE)
    reference_paths = comp.latest(topics.REFERENCE_PATH)
    odometry = comp.latest(topics.ODOM)
    goal_pub = comp.publisher(topics.PLANNED_GOAL)
    path_pub = comp.publisher(topics.PLAN)
    ref_pub = comp.publisher(topics.REFERENCE)
    served = Served()
    status = [msgs.OK, "waiting for a goal"]

    def adopt(goal: Any, odom: Any, planner: str, params: dict[str, Any]) -> Any:
        """Plan, and serve the plan; raises PlanningError for a request that cannot be planned."""
        try:
            p, t0 = make_plan(cfg, goal, odom, planner, params)
        except PlanningError as exc:
            comp.counters.inc("rejected_goals")
            status[:] = [msgs.ERROR, f"goal rejected: {exc}"]
            log.error("cannot plan with %s: %s", planner, exc)
            raise
        return serve(p, t0, goal.header.frame_id or "odom", msgs.to_seconds(goal.header.stamp))

    def serve(p: Plan, t0: float, frame: str, goal_stamp: float) -> Any:
        path_msg = path_message(p, t0, frame)
        with served.lock:
            served.plan, served.t0 = p, t0
            served.goal_msg = msgs.pose_stamped(goal_stamp, frame, *p.goal)
            served.path_msg = path_msg
        comp.counters.inc("plans")
        status[:] = [msgs.OK, f"serving {p.planner} plan"]
        info = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in p.summary().items())
        log.info("serving a plan from (%.3f, %.3f, %.3f) to (%.3f, %.3f, %.3f): %s", *p.start, *p.goal, info)
        goal_pub.put(served.goal_msg)
        path_pub.put(path_msg)
        return path_msg

    def serve_goal(goal: Any) -> None:
        """planner 'none': the goal as it is, for a regulation controller; no path, no reference stream."""
        target = Pose2D(*msgs.pose_xytheta(goal.pose))
        if not all(math.isfinite(v) for v in target):
            comp.counters.inc("rejected_goals")
            status[:] = [msgs.ERROR, "goal rejected: non-finite values"]
            log.error("goal has non-finite values %s: ignored", tuple(target))
            return
        with served.lock:
            served.plan, served.path_msg = None, None
            served.goal_msg = msgs.pose_stamped(msgs.to_seconds(goal.header.stamp), goal.header.frame_id or "odom",
                                                *target)
        comp.counters.inc("goals")
        status[:] = [msgs.OK, "serving a goal (no planner)"]
        log.info("serving goal (%.3f, %.3f, %.3f) with no path (planning.planner = none)", *target)
        goal_pub.put(served.goal_msg)

    def adopt_reference(msg: Any, odom: Any) -> None:
        try:
            p = received_plan(msg)
        except PlanningError as exc:
            comp.counters.inc("rejected_reference_paths")
            status[:] = [msgs.ERROR, f"reference path rejected: {exc}"]
            log.error("%s", exc)
            return
        t0 = msgs.to_seconds(odom.header.stamp)
        serve(p, t0, msg.header.frame_id or "odom", t0)

    def on_query(query: Any) -> None:
        params = dict(query.parameters)
        planner = params.pop("planner", cfg.planning.planner)
        if planner == NO_PLANNER:
            planner = "cubic"  # a query asks for a path: plan it even when goals are served without one
        odom = odometry.get()[0]
        try:
            if query.payload is None:
                raise PlanningError("the query payload must be the goal, a geometry_msgs/PoseStamped in CDR")
            if odom is None:
                raise PlanningError("no odometry yet: the start pose is unknown")
            goal = msgs.decode(query.payload.to_bytes(), msgs.POSE_STAMPED)
            path_msg = adopt(goal, odom, planner, {**cfg.planning.params.get(planner, {}), **params})
        except Exception as exc:  # every failure becomes an error reply, never a dead process
            comp.counters.inc("rejected_queries")
            query.reply_err(f"planning failed: {exc}")
            return
        query.reply(query.key_expr, msgs.encode(path_msg, msgs.PATH), encoding=encoding_for(msgs.PATH))

    queryable = comp.session.declare_queryable(comp.key_name(topics.PLAN_SERVICE), on_query)
    loop = comp.rate(cfg.planning.reference_rate_hz)
    republish_every = max(1, round(cfg.planning.reference_rate_hz / cfg.planning.rate_hz))
    comp.ready()
    log.info("planner %s %s, limits v_max=%.3f m/s w_max=%.3f rad/s wheel_max=%.3f rad/s", cfg.planning.planner,
             cfg.planning.params, cfg.robot.max_linear_speed, cfg.robot.max_angular_speed, cfg.robot.max_wheel_speed)
    try:
        while not comp.stop.is_set():
            odom = odometry.get()[0]
            # goals and reference paths wait until odometry gives the start
            goal = goals.take() if odom is not None else None
            if goal is not None and cfg.planning.planner == NO_PLANNER:
                serve_goal(goal)
            elif goal is not None:
                with contextlib.suppress(PlanningError):  # logged and counted by adopt
                    adopt(goal, odom, cfg.planning.planner, cfg.planning.params.get(cfg.planning.planner, {}))
            ref_path = reference_paths.take() if odom is not None else None
            if ref_path is not None:
                adopt_reference(ref_path, odom)
            with served.lock:
                current, t0, goal_msg, path_msg = served.plan, served.t0, served.goal_msg, served.path_msg
            if current is not None and odom is not None:
                stamp = msgs.to_seconds(odom.header.stamp)
                pose, twist = current.trajectory.pose(stamp - t0), current.trajectory.twist(stamp - t0)
                ref_pub.put(msgs.odometry(stamp, goal_msg.header.frame_id, "base_link", *pose, *twist))
            if goal_msg is not None and loop.ticks % republish_every == 0:
                goal_pub.put(goal_msg)
                if path_msg is not None:
                    path_pub.put(path_msg)
            comp.diagnostics(level=status[0], message=status[1])
            loop.sleep()
    finally:
        queryable.undeclare()
        comp.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main("planning", run, argv, __doc__ or "")
