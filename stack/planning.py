"""Planning process: a goal in, a planned path and the trajectory to track out (section 11.5).

Plans each goal (on `goal_pose`, or a query on `planning/plan`) with the configured planner on its main thread and
serves the adopted trajectory, goal and path; nothing of planning is on the real-time path.
Details: docs/runtime.md#planning
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import queue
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
from trundle.transport import encoding_for

log = logging.getLogger("planning")

LIMIT_PARAMS = ("v_max", "w_max", "wheel_max")
NO_PLANNER = "none"
PATH_POSES = 1000  # poses in a published planning/path at most (planning/trajectory carries the full resolution)
ODOM_TIMEOUT = 1.0  # [s] to wait for localization's answer with the newest odometry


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


def make_plan(cfg: Config, goal: Any, odom: Any, planner: str, params: dict[str, Any]) -> Plan:
    target = Pose2D(*msgs.pose_xytheta(goal.pose))
    if not all(math.isfinite(v) for v in target):
        raise PlanningError(f"goal has non-finite values {tuple(target)}")
    start = Pose2D(*msgs.pose_xytheta(odom.pose.pose))
    params = dict(params)
    limits = limits_from(cfg, params)
    return plan(planner, start, target, params, limits, cfg.planning.dt)


def path_message(p: Plan, t0: float, frame: str) -> Any:
    traj = p.trajectory
    step = max(1, -(-len(traj.t) // PATH_POSES))
    idx = list(range(0, len(traj.t), step))
    if idx[-1] != len(traj.t) - 1:
        idx.append(len(traj.t) - 1)  # always end on the goal
    poses = [(float(traj.x[i]), float(traj.y[i]), float(traj.theta[i])) for i in idx]
    return msgs.path(t0, frame, poses, offsets=[float(traj.t[i]) for i in idx])


def trajectory_message(p: Plan, start: Any, frame: str) -> Any:
    """The whole trajectory of `p` from `start` (the odometry stamp it begins at), every sample kept."""
    traj = p.trajectory
    return msgs.trajectory(start, frame, p.planner, (traj.t, traj.x, traj.y, traj.theta, traj.v, traj.w))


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
    """The messages of the plan being served (goal, path and trajectory from the odometry stamp it started at; a bare
    goal for a regulator); adopting goals and reference paths. Deterministic in the messages it is given."""

    def __init__(self, cfg: Config, counters: Any) -> None:
        self.cfg = cfg
        self.counters = counters
        self.goal_msg: Any = None
        self.path_msg: Any = None
        self.trajectory_msg: Any = None
        self.status = (msgs.OK, "waiting for a goal")

    def reject(self, what: str, exc: Exception, counter: str) -> None:
        self.counters.inc(counter)
        self.status = (msgs.ERROR, f"{what} rejected: {exc}")

    def serve(self, p: Plan, start: Any, frame: str, goal_stamp: float) -> Any:
        """Make `p`, started at odometry stamp `start` (builtin_interfaces/Time), the plan served; returns its path
        message."""
        self.goal_msg = msgs.pose_stamped(goal_stamp, frame, *p.goal)
        self.path_msg = path_message(p, msgs.to_seconds(start), frame)
        self.trajectory_msg = trajectory_message(p, start, frame)
        self.counters.inc("plans")
        self.status = (msgs.OK, f"serving {p.planner} plan")
        info = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in p.summary().items())
        log.info("serving a plan from (%.3f, %.3f, %.3f) to (%.3f, %.3f, %.3f): %s", *p.start, *p.goal, info)
        return self.path_msg

    def serve_goal(self, goal: Any) -> bool:
        """planner 'none': the goal as it is, for a regulation controller; no path, no trajectory."""
        target = Pose2D(*msgs.pose_xytheta(goal.pose))
        if not all(math.isfinite(v) for v in target):
            self.reject("goal", PlanningError("non-finite values"), "rejected_goals")
            log.error("goal has non-finite values %s: ignored", tuple(target))
            return False
        self.path_msg, self.trajectory_msg = None, None
        self.goal_msg = msgs.pose_stamped(msgs.to_seconds(goal.header.stamp), goal.header.frame_id or "odom",
                                          *target)
        self.counters.inc("goals")
        self.status = (msgs.OK, "serving a goal (no planner)")
        log.info("serving goal (%.3f, %.3f, %.3f) with no path (planning.planner = none)", *target)
        return True


class PlanningShell:
    """The process around PlanningCore: requests in, planning and queries on the main thread, publishing."""

    def __init__(self, cfg: Config, comp: Component) -> None:
        self.cfg = cfg
        self.comp = comp
        self.core = PlanningCore(cfg, comp.counters)
        self.lock = threading.Lock()  # the core: the main thread, and Zenoh's threads answering trajectory queries
        self.wake = threading.Event()  # a goal, a reference path or a query is waiting for the main thread
        comp.wake_on_stop(self.wake)  # or the process is stopping: it used to take up to 1 s to notice
        self.goals, self.reference_paths = Latest(), Latest()
        self.queries: queue.SimpleQueue[Any] = queue.SimpleQueue()
        for topic, holder in ((topics.GOAL_POSE, self.goals), (topics.REFERENCE_PATH, self.reference_paths)):
            comp.subscribe(topic, self.request_to(holder))
        self.goal_pub = comp.publisher(topics.PLANNED_GOAL)
        self.path_pub = comp.publisher(topics.PLAN)
        self.trajectory_pub = comp.publisher(topics.TRAJECTORY, block=True)  # sent once: never dropped
        self.trajectory_cdr: bytes | None = None  # the served trajectory, encoded once for every query
        comp.answer(topics.TRAJECTORY, lambda: self.trajectory_cdr)

    def request_to(self, holder: Latest) -> Any:
        """A handler that keeps the newest request in `holder` and wakes the main thread to plan it."""
        def on_request(msg: Any) -> None:
            holder.put(msg)
            self.wake.set()
        return on_request

    def on_query(self, query: Any) -> None:
        """A plan query, on Zenoh's thread: queued for the main thread (it needs a query of its own, for the start)."""
        self.queries.put(query)
        self.wake.set()

    def adopt(self, goal: Any, odom: Any, planner: str, params: dict[str, Any]) -> Any:
        """Plan, serve and publish the plan; PlanningError if it cannot be."""
        try:
            p = make_plan(self.cfg, goal, odom, planner, params)
        except PlanningError as exc:
            with self.lock:
                self.core.reject("goal", exc, "rejected_goals")
            log.error("cannot plan with %s: %s", planner, exc)
            raise
        with self.lock:
            path = self.core.serve(p, odom.header.stamp, goal.header.frame_id or "odom",
                                   msgs.to_seconds(goal.header.stamp))
        self.publish_trajectory()
        return path

    def adopt_reference(self, msg: Any, odom: Any) -> None:
        try:
            p = received_plan(msg)
        except PlanningError as exc:
            with self.lock:
                self.core.reject("reference path", exc, "rejected_reference_paths")
            log.error("%s", exc)
            return
        with self.lock:
            self.core.serve(p, odom.header.stamp, msg.header.frame_id or "odom", msgs.to_seconds(odom.header.stamp))
        self.publish_trajectory()

    def publish_trajectory(self) -> None:
        """The new trajectory (the controller's input) first, then the goal and the path that picture it."""
        with self.lock:
            traj = self.core.trajectory_msg
        self.trajectory_cdr = None if traj is None else msgs.encode(traj, msgs.TRAJECTORY)
        if self.trajectory_cdr is not None:
            self.trajectory_pub.put_bytes(self.trajectory_cdr)
        self.publish_plan()

    def publish_plan(self) -> None:
        with self.lock:
            goal_msg, path_msg = self.core.goal_msg, self.core.path_msg
        if goal_msg is not None:
            self.goal_pub.put(goal_msg)
        if path_msg is not None:
            self.path_pub.put(path_msg)

    def answer(self, query: Any) -> None:
        cfg = self.cfg
        params = dict(query.parameters)
        planner = params.pop("planner", cfg.planning.planner)
        if planner == NO_PLANNER:
            planner = "cubic"  # a query asks for a path: plan it even when goals are served without one
        try:
            if query.payload is None:
                raise PlanningError("the query payload must be the goal, a geometry_msgs/PoseStamped in CDR")
            goal = msgs.decode(query.payload.to_bytes(), msgs.POSE_STAMPED)
            odom = self.comp.fetch(topics.ODOM, ODOM_TIMEOUT)
            if odom is None:
                raise PlanningError("no odometry yet: the start pose is unknown (is localization running?)")
            path_msg = self.adopt(goal, odom, planner, {**cfg.planning.params.get(planner, {}), **params})
        except Exception as exc:  # every failure becomes an error reply, never a dead process
            self.comp.counters.inc("rejected_queries")
            query.reply_err(f"planning failed: {exc}")
            return
        query.reply(query.key_expr, msgs.encode(path_msg, msgs.PATH), encoding=encoding_for(msgs.PATH))

    def handle_requests(self) -> bool:
        """Queries, then goals and reference paths, which wait until localization answers with the start; True if a
        request is still waiting for it."""
        while True:
            try:
                query = self.queries.get_nowait()
            except queue.Empty:
                break
            self.answer(query)
        if self.goals.get()[0] is None and self.reference_paths.get()[0] is None:
            return False
        odom = self.comp.fetch(topics.ODOM, ODOM_TIMEOUT)
        if odom is None:
            return True
        cfg = self.cfg
        goal = self.goals.take()
        if goal is not None and cfg.planning.planner == NO_PLANNER:
            with self.lock:
                served = self.core.serve_goal(goal)
            if served:
                self.publish_trajectory()
        elif goal is not None:
            with contextlib.suppress(PlanningError):  # logged and counted by adopt
                self.adopt(goal, odom, cfg.planning.planner, cfg.planning.params.get(cfg.planning.planner, {}))
        ref_path = self.reference_paths.take()
        if ref_path is not None:
            self.adopt_reference(ref_path, odom)
        return False

    def loop(self) -> None:
        """The main thread: plan what came in, keep the goal and path alive at planning.rate_hz, diagnostics."""
        period = 1.0 / self.cfg.planning.rate_hz
        next_republish = time.monotonic() + period
        waiting = False
        while not self.comp.stop.is_set():
            # a request waiting for the start is retried soon; the fetch itself waits up to ODOM_TIMEOUT
            self.wake.wait(0.05 if waiting else max(0.0, min(next_republish - time.monotonic(), 1.0)))
            self.wake.clear()
            waiting = self.handle_requests()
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
