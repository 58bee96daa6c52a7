"""Control process: the configured controller of section 11.6; tracks the reference or regulates to the goal.

Computes on the first odometry of each control period (phase-locked to the encoder stream) and answers at once: the
wheel command by the inverse of (11.14), speed-limited; zero when there is nothing to act on or (11.69) is not met.
Details: docs/runtime.md#control
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from typing import Any, NamedTuple

from stack.core.controllers import CONTROLLERS, Command, Controller, ControllerError, Tolerances, make_controller
from stack.core.diff_drive import DiffDrive, WheelSpeeds
from stack.core.geometry import Pose2D, Twist2D
from stack.core.reference import RefSample, TrajectoryReference, from_trajectory
from stack.core.speed_limiter import SpeedLimits, limit
from stack.core.tracking import NonPersistentReferenceError
from stack.core.trajectory import Trajectory
from trundle import fast_cdr, msgs, topics
from trundle.component import Component, Latest, run_main
from trundle.config import Config, ControlConfig
from trundle.fast_cdr import JointStateCdr, OdometryCdr, PlanarOdometry, TwistStampedCdr, planar_odometry
from trundle.rate import PhaseLock

log = logging.getLogger("control")

IDLE = Command(Twist2D(0.0, 0.0), 0.0, 0.0, False)


class Planned(NamedTuple):
    """A trajectory to track and the instant it starts at (an odometry stamp)."""

    start_ns: int  # t0 [ns since the epoch], the message's header stamp: the key control/status names it by
    t0: float  # [s]
    reference: TrajectoryReference  # as the pure simulation follows a plan

    @property
    def trajectory(self) -> Trajectory:
        return self.reference.trajectory

    def sample(self, stamp: float) -> RefSample:
        """The reference at odometry stamp `stamp` [s]: q_d, v_d, w_d, and x_d', y_d' from (11.57)."""
        return self.reference.sample(stamp - self.t0)


def planned_from(msg: Any) -> Planned:
    """A planning/trajectory message (trundle_msgs/Trajectory) as a Planned; ValueError if it cannot be tracked."""
    columns = [msg.t, msg.x, msg.y, msg.theta, msg.v, msg.w]
    if not all(math.isfinite(float(v)) for c in columns for v in (c.min(initial=0.0), c.max(initial=0.0))):
        raise ValueError("the trajectory has non-finite samples")
    if len(msg.t) and not (msg.t[1:] > msg.t[:-1]).all():
        raise ValueError("the trajectory's times do not increase")
    return Planned(msgs.to_nanoseconds(msg.header.stamp), msgs.to_seconds(msg.header.stamp),
                   from_trajectory(Trajectory(*columns)))  # it checks the lengths


def controller_from(c: ControlConfig) -> Controller:
    """The configured controller; ControllerError (naming the key) for an unknown one or unusable gains of any."""
    for name, gains in c.params.items():  # gains of the other controllers too: a typo is refused, not ignored
        try:
            make_controller(name, gains)
        except ControllerError as exc:
            raise ControllerError(f"control.params.{name}: {exc}") from None
    try:
        return make_controller(c.controller, c.params.get(c.controller, {}),
                               Tolerances(c.goal_tolerance, c.heading_tolerance))
    except ControllerError as exc:
        raise ControllerError(f"control.controller: {exc}") from None


class Tick(NamedTuple):
    """What one control tick acts on: the newest messages and whether each is fresh (younger than the stale limit)."""

    stamp: float  # the odometry stamp when it is fresh, else the wall-clock time of the tick [s]
    odom: PlanarOdometry | None
    odom_fresh: bool
    trajectory: Planned | None  # the trajectory served on planning/trajectory
    goal: Any  # planning/goal (geometry_msgs/PoseStamped) or None


class Output(NamedTuple):
    stamp: float
    twist: Twist2D  # saturated
    wheels: WheelSpeeds
    scale: float
    state: str
    command: Command  # before saturation, with its error
    used: dict[str, str]  # stamps [ns] of the odometry, trajectory and goal acted on ("" if none)
    reference: RefSample | None  # the trajectory's sample tracked, if the tick tracked one


class ControlCore:
    """One control tick as a function of its inputs (`Tick`), with the state that carries over between ticks (the
    goal being regulated to, arrival, the last state for logging once). Deterministic: `tools.logs.resim` runs it on a
    log's recorded ticks and gets the recorded commands back bit for bit."""

    def __init__(self, cfg: Config, counters: Any) -> None:
        c = cfg.control
        self.name = c.controller
        self.spec = CONTROLLERS[c.controller]
        self.controller = controller_from(c)
        self.drive = DiffDrive(cfg.robot.wheel_radius, cfg.robot.wheel_separation)
        self.limits = SpeedLimits(cfg.robot.max_linear_speed, cfg.robot.max_angular_speed, cfg.robot.max_wheel_speed)
        self.stale_after = c.stale_periods / c.rate_hz
        self.counters = counters
        self.goal: Pose2D | None = None
        self.state = "idle"
        self._cmd_vel = TwistStampedCdr("base_link")
        self._wheel_cmd = JointStateCdr(topics.WHEEL_JOINTS, position=False)
        self._reference = OdometryCdr("odom", "base_link")

    def _enter(self, new_state: str, level: int, message: str, *fmt: Any) -> None:
        if new_state != self.state:
            self.counters.inc(new_state)
            log.log(level, message, *fmt)
        self.state = new_state

    def step(self, tick: Tick) -> Output:
        cmd, stamp, sample = IDLE, tick.stamp, None
        used = {"odom_stamp": "", "trajectory_stamp": "", "goal_stamp": ""}
        if tick.odom is None:
            self.state = "waiting_for_odometry"
        elif not tick.odom_fresh:
            self._enter("stale_odometry", logging.WARNING, "odometry stale for more than %.3f s: commanding zero",
                        self.stale_after)
        else:
            odom = tick.odom
            stamp = odom.stamp
            used["odom_stamp"] = str(odom.stamp_ns)
            pose = Pose2D(odom.x, odom.y, odom.theta)
            if self.spec.needs == "goal":
                cmd = self._regulate(pose, tick.goal, used)
            else:
                cmd, sample = self._track(pose, stamp, tick.trajectory, used)
        twist, wheels, scale = limit(cmd.twist, self.drive, self.limits)
        if scale == 0.0:
            self.counters.inc("non_finite_command")
        return Output(stamp, twist, wheels, scale, self.state, cmd, used, sample)

    def _regulate(self, pose: Pose2D, goal_msg: Any, used: dict[str, str]) -> Command:
        if goal_msg is not None:
            used["goal_stamp"] = str(msgs.to_nanoseconds(goal_msg.header.stamp))
            if Pose2D(*msgs.pose_xytheta(goal_msg.pose)) != self.goal:
                self.goal = Pose2D(*msgs.pose_xytheta(goal_msg.pose))
                self.controller.reset()
                log.info("regulating to goal (%.3f, %.3f, %.3f)", *self.goal)
        if self.goal is None:
            self.state = "idle"
            return IDLE
        cmd = self.controller.update(pose, None, self.goal)
        if cmd.arrived and self.state != "arrived":
            log.info("goal reached: %.4f m from it", cmd.error)
        self.state = "arrived" if cmd.arrived else "regulating"
        return cmd

    def _track(self, pose: Pose2D, stamp: float, planned: Planned | None,
               used: dict[str, str]) -> tuple[Command, RefSample | None]:
        if planned is None:
            self.state = "waiting_for_trajectory"
            return IDLE, None
        used["trajectory_stamp"] = str(planned.start_ns)
        sample = planned.sample(stamp)
        try:
            cmd = self.controller.update(pose, sample, None)
        except NonPersistentReferenceError as exc:
            self._enter("refused_reference", logging.ERROR, "%s: commanding zero", exc)
            return IDLE, sample
        self.state = "tracking"
        return cmd, sample

    def messages(self, out: Output) -> tuple[bytes, bytes, bytes, bytes | None]:
        """The CDR payloads of cmd_vel, wheels/cmd, control/status and control/reference (None unless the tick
        tracked a trajectory) of one tick, all stamped with the odometry stamp used."""
        status = fast_cdr.diagnostic_array(out.stamp, [(
            msgs.OK, "control", out.state, self.name,
            {"state": out.state, "error": f"{out.command.error:.6f}",
             "heading_error": f"{out.command.heading_error:.6f}", "scale": f"{out.scale:.4f}", **out.used},
        )])
        ref = out.reference
        return (self._cmd_vel.encode(out.stamp, out.twist.v, out.twist.omega),
                self._wheel_cmd.encode(out.stamp, velocity=(out.wheels.left, out.wheels.right)),
                status,
                None if ref is None else self._reference.encode(out.stamp, *ref.pose, ref.v, ref.w))


class ControlShell:
    """The process around ControlCore: the inputs as they arrive, the phase lock, the staleness guard, publishing."""

    def __init__(self, cfg: Config, comp: Component) -> None:
        self.cfg = cfg
        self.comp = comp
        self.core = ControlCore(cfg, comp.counters)
        self.lock = threading.Lock()  # the core and the newest odometry: Zenoh threads and the guard
        self.phase = PhaseLock(cfg.control.rate_hz)
        self.period = 1.0 / cfg.control.rate_hz
        self.tracking = self.core.spec.needs != "goal"
        # a regulator's tick needs the goal, a tracker's the trajectory: nothing else from planning comes in
        self.goals = comp.latest(topics.PLANNED_GOAL) if not self.tracking else Latest()
        self.trajectory: Planned | None = None
        if self.tracking:
            comp.subscribe(topics.TRAJECTORY, self.on_trajectory)
        self.wheel_cmd = comp.publisher(topics.WHEEL_CMD)
        self.cmd_vel = comp.publisher(topics.CMD_VEL)
        self.status_pub = comp.publisher(topics.CONTROL_STATUS)
        self.reference_pub = comp.publisher(topics.REFERENCE)
        self.compute = comp.stage("odom_to_command", self.period)  # odometry in -> wheel command out
        self.age = comp.stage("command_age")  # the encoder sample instant -> wheel command out
        self.odom: PlanarOdometry | None = None  # the newest odometry
        self.last_odom = time.monotonic()  # when it arrived
        self.late = False  # odometry older than max_odometry_age: logged once per episode
        self.state = ""

    def on_trajectory(self, msg: Any, asked: bool = False) -> None:
        """A trajectory from planning (published, or `asked` for): tracked from the next tick on."""
        try:
            planned = planned_from(msg)
        except ValueError as exc:
            self.comp.counters.inc("bad_trajectory")
            log.error("ignoring a trajectory that cannot be tracked: %s", exc)
            return
        with self.lock:
            if self.trajectory is not None and (asked or self.trajectory.start_ns == planned.start_ns):
                return  # an answer that came after a publication: the one tracked is as new or newer
            self.trajectory = planned
        self.comp.counters.inc("trajectories")
        log.info("tracking a %s trajectory of %.2f s from t0 = %.3f", msg.planner, planned.trajectory.duration,
                 planned.t0)

    def on_odom(self, odom: PlanarOdometry, arrival: float) -> None:
        """An odometry message, on Zenoh's receive thread: the tick of its control period, if it opens one."""
        with self.lock:
            self.odom, self.last_odom = odom, time.monotonic()
            if not self.phase.due(odom.stamp_ns):
                return
            fresh = not self.too_old(odom)
            out = self.step(odom.stamp if fresh else time.time(), fresh)
        now = time.time()
        self.compute.add(now - arrival, now)
        if fresh:
            self.age.add(now - out.stamp, now)

    def too_old(self, odom: PlanarOdometry) -> bool:
        """Odometry stamped more than control.max_odometry_age ago: the measurement path is behind (the clock only
        judges whether to act, it never enters the computation)."""
        max_age = self.cfg.control.max_odometry_age
        if max_age <= 0:
            return False
        age = time.time() - odom.stamp
        old = age > max_age
        if old:
            self.comp.counters.inc("late_odometry_ticks")
            if not self.late:
                log.warning("odometry is %.2f s old (control.max_odometry_age = %g s): the bus, bridge or "
                            "localization is behind; commanding zero", age, max_age)
        self.late = old
        return old

    def step(self, stamp: float, fresh: bool) -> Output:
        """One tick (call under the lock): the core on the inputs, its messages out, wheel command first."""
        out = self.core.step(Tick(stamp, self.odom, fresh, self.trajectory, self.goals.get()[0]))
        cmd_vel, wheels, status, reference = self.core.messages(out)
        self.wheel_cmd.put_bytes(wheels)
        self.cmd_vel.put_bytes(cmd_vel)
        self.status_pub.put_bytes(status)
        if reference is not None:
            self.reference_pub.put_bytes(reference)
        self.state = out.state
        return out

    def guard(self) -> None:
        """The main thread: zero commands at the control rate while no odometry comes; diagnostics at 1 Hz; a tracker
        with no trajectory asks planning for the one it serves (control started, or restarted, after it was sent)."""
        stop = self.comp.stop
        next_ask = 0.0
        while not stop.is_set():
            if self.tracking and self.trajectory is None and time.monotonic() >= next_ask:
                next_ask = time.monotonic() + 1.0
                self.comp.ask(topics.TRAJECTORY, lambda msg: self.on_trajectory(msg, asked=True))
            with self.lock:
                silent = time.monotonic() - self.last_odom
                if silent > self.core.stale_after:
                    self.step(time.time(), False)
            wait = self.period if silent > self.core.stale_after else self.core.stale_after - silent + 1e-3
            self.comp.diagnostics(extra={"state": self.state})
            stop.wait(min(wait, 1.0))


def run(cfg: Config, _args: argparse.Namespace) -> int:
    try:
        controller_from(cfg.control)
    except ControllerError as exc:
        log.error("%s", exc)
        return 2
    comp = Component("control", cfg)
    shell = ControlShell(cfg, comp)
    comp.subscribe(topics.ODOM, shell.on_odom, timed=True, decode=planar_odometry)
    core = shell.core
    gains = {**core.spec.defaults, **cfg.control.params.get(core.name, {})}
    log.info("%s: %s, gains %s; computes on the first odometry of each %.1f ms", core.name, core.spec.description,
             gains, 1000 * shell.period)
    comp.ready()
    try:
        shell.guard()
    finally:
        comp.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main("control", run, argv, __doc__ or "")
