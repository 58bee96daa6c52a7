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
- `planning/reference` (nav_msgs/Odometry: pose, v_d, w_d), sampled at the stamp of the first odometry message of
  each reference period (`planning.reference_rate_hz`, in message time) as it arrives: the reference follows message
  time and is phase-locked to the encoder stream (replay at any speed gives the same samples).

`PlanningCore` is all of that as a function of the messages; the shell plans on its main thread (a plan can take
seconds, which must not hold up Zenoh's receive threads), samples the reference on the odometry handler, and answers
queries. An infeasible request (bounds that cannot be met, degenerate geometry, unknown planner) is logged and
counted, never fatal. The thin shell over `stack.core.planners`.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import threading
import time
from typing import Any

from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D
from stack.core.planners import PLANNERS, Limits, Plan, plan
from stack.core.trajectory import GeometricPath, Trajectory
from trundle import msgs, topics
from trundle.component import Component, Latest, run_main
from trundle.config import Config
from trundle.rate import PhaseLock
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


class PlanningCore:
    """The plan being served (or a bare goal for a regulator) and the odometry stamp it started at; adopting goals and
    reference paths, sampling the reference. Deterministic in the messages it is given."""

    def __init__(self, cfg: Config, counters: Any) -> None:
        self.cfg = cfg
        self.counters = counters
        self.plan: Plan | None = None
        self.t0 = 0.0
        self.goal_msg: Any = None
        self.path_msg: Any = None
        self.phase = PhaseLock(cfg.planning.reference_rate_hz)
        self.status = (msgs.OK, "waiting for a goal")

    def reject(self, what: str, exc: Exception, counter: str) -> None:
        self.counters.inc(counter)
        self.status = (msgs.ERROR, f"{what} rejected: {exc}")

    def serve(self, p: Plan, t0: float, frame: str, goal_stamp: float) -> Any:
        """Make `p`, started at odometry stamp t0, the plan served; returns its path message."""
        self.plan, self.t0 = p, t0
        self.goal_msg = msgs.pose_stamped(goal_stamp, frame, *p.goal)
        self.path_msg = path_message(p, t0, frame)
        self.counters.inc("plans")
        self.status = (msgs.OK, f"serving {p.planner} plan")
        info = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in p.summary().items())
        log.info("serving a plan from (%.3f, %.3f, %.3f) to (%.3f, %.3f, %.3f): %s", *p.start, *p.goal, info)
        return self.path_msg

    def serve_goal(self, goal: Any) -> bool:
        """planner 'none': the goal as it is, for a regulation controller; no path, no reference stream."""
        target = Pose2D(*msgs.pose_xytheta(goal.pose))
        if not all(math.isfinite(v) for v in target):
            self.reject("goal", PlanningError("non-finite values"), "rejected_goals")
            log.error("goal has non-finite values %s: ignored", tuple(target))
            return False
        self.plan, self.path_msg = None, None
        self.goal_msg = msgs.pose_stamped(msgs.to_seconds(goal.header.stamp), goal.header.frame_id or "odom",
                                          *target)
        self.counters.inc("goals")
        self.status = (msgs.OK, "serving a goal (no planner)")
        log.info("serving goal (%.3f, %.3f, %.3f) with no path (planning.planner = none)", *target)
        return True

    def reference(self, odom: Any) -> Any:
        """The reference sample at this odometry's stamp, if it opens a reference period and a plan is served."""
        if self.plan is None or not self.phase.due(msgs.to_nanoseconds(odom.header.stamp)):
            return None
        stamp = msgs.to_seconds(odom.header.stamp)
        traj = self.plan.trajectory
        pose, twist = traj.pose(stamp - self.t0), traj.twist(stamp - self.t0)
        return msgs.odometry(stamp, self.goal_msg.header.frame_id, "base_link", *pose, *twist)


class PlanningShell:
    """The process around PlanningCore: inputs, the query service, planning on the main thread, publishing."""

    def __init__(self, cfg: Config, comp: Component) -> None:
        self.cfg = cfg
        self.comp = comp
        self.core = PlanningCore(cfg, comp.counters)
        self.lock = threading.Lock()  # the core and the newest odometry
        self.wake = threading.Event()  # a goal or a reference path is waiting for the main thread
        self.goals, self.reference_paths = Latest(), Latest()
        for topic, holder in ((topics.GOAL_POSE, self.goals), (topics.REFERENCE_PATH, self.reference_paths)):
            comp.subscribe(topic, self.request_to(holder))
        self.goal_pub = comp.publisher(topics.PLANNED_GOAL)
        self.path_pub = comp.publisher(topics.PLAN)
        self.ref_pub = comp.publisher(topics.REFERENCE)
        self.compute = comp.stage("odom_to_reference", 1.0 / cfg.planning.reference_rate_hz)
        self.odom: Any = None

    def on_odom(self, odom: Any, arrival: float) -> None:
        with self.lock:
            self.odom = odom
            ref = self.core.reference(odom)
        if ref is not None:
            self.ref_pub.put(ref)
            now = time.time()
            self.compute.add(now - arrival, now)

    def request_to(self, holder: Latest) -> Any:
        """A handler that keeps the newest request in `holder` and wakes the main thread to plan it."""
        def on_request(msg: Any) -> None:
            holder.put(msg)
            self.wake.set()
        return on_request

    def adopt(self, goal: Any, odom: Any, planner: str, params: dict[str, Any]) -> Any:
        """Plan (outside the lock: it may take seconds), serve and publish the plan; PlanningError if it cannot be."""
        try:
            p, t0 = make_plan(self.cfg, goal, odom, planner, params)
        except PlanningError as exc:
            with self.lock:
                self.core.reject("goal", exc, "rejected_goals")
            log.error("cannot plan with %s: %s", planner, exc)
            raise
        with self.lock:
            path = self.core.serve(p, t0, goal.header.frame_id or "odom", msgs.to_seconds(goal.header.stamp))
        self.publish_plan()
        return path

    def adopt_reference(self, msg: Any, odom: Any) -> None:
        try:
            p = received_plan(msg)
        except PlanningError as exc:
            with self.lock:
                self.core.reject("reference path", exc, "rejected_reference_paths")
            log.error("%s", exc)
            return
        t0 = msgs.to_seconds(odom.header.stamp)
        with self.lock:
            self.core.serve(p, t0, msg.header.frame_id or "odom", t0)
        self.publish_plan()

    def publish_plan(self) -> None:
        with self.lock:
            goal_msg, path_msg = self.core.goal_msg, self.core.path_msg
        if goal_msg is not None:
            self.goal_pub.put(goal_msg)
        if path_msg is not None:
            self.path_pub.put(path_msg)

    def on_query(self, query: Any) -> None:
        cfg = self.cfg
        params = dict(query.parameters)
        planner = params.pop("planner", cfg.planning.planner)
        if planner == NO_PLANNER:
            planner = "cubic"  # a query asks for a path: plan it even when goals are served without one
        with self.lock:
            odom = self.odom
        try:
            if query.payload is None:
                raise PlanningError("the query payload must be the goal, a geometry_msgs/PoseStamped in CDR")
            if odom is None:
                raise PlanningError("no odometry yet: the start pose is unknown")
            goal = msgs.decode(query.payload.to_bytes(), msgs.POSE_STAMPED)
            path_msg = self.adopt(goal, odom, planner, {**cfg.planning.params.get(planner, {}), **params})
        except Exception as exc:  # every failure becomes an error reply, never a dead process
            self.comp.counters.inc("rejected_queries")
            query.reply_err(f"planning failed: {exc}")
            return
        query.reply(query.key_expr, msgs.encode(path_msg, msgs.PATH), encoding=encoding_for(msgs.PATH))

    def handle_requests(self) -> None:
        """Goals and reference paths wait until odometry gives the start."""
        with self.lock:
            odom = self.odom
        if odom is None:
            return
        cfg = self.cfg
        goal = self.goals.take()
        if goal is not None and cfg.planning.planner == NO_PLANNER:
            with self.lock:
                served = self.core.serve_goal(goal)
            if served:
                self.publish_plan()
        elif goal is not None:
            with contextlib.suppress(PlanningError):  # logged and counted by adopt
                self.adopt(goal, odom, cfg.planning.planner, cfg.planning.params.get(cfg.planning.planner, {}))
        ref_path = self.reference_paths.take()
        if ref_path is not None:
            self.adopt_reference(ref_path, odom)

    def loop(self) -> None:
        """The main thread: plan what came in, keep the goal and path alive at planning.rate_hz, diagnostics."""
        period = 1.0 / self.cfg.planning.rate_hz
        next_republish = time.monotonic() + period
        while not self.comp.stop.is_set():
            self.wake.wait(max(0.0, min(next_republish - time.monotonic(), 1.0)))
            self.wake.clear()
            self.handle_requests()
            if time.monotonic() >= next_republish:
                next_republish += period
                self.publish_plan()
            with self.lock:
                level, message = self.core.status
            self.comp.diagnostics(level=level, message=message)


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
    shell = PlanningShell(cfg, comp)
    comp.subscribe(topics.ODOM, shell.on_odom, timed=True)
    queryable = comp.session.declare_queryable(comp.key_name(topics.PLAN_SERVICE), shell.on_query)
    comp.ready()
    log.info("planner %s %s, limits v_max=%.3f m/s w_max=%.3f rad/s wheel_max=%.3f rad/s", cfg.planning.planner,
             cfg.planning.params, cfg.robot.max_linear_speed, cfg.robot.max_angular_speed, cfg.robot.max_wheel_speed)
    try:
        shell.loop()
    finally:
        queryable.undeclare()
        comp.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main("planning", run, argv, __doc__ or "")
