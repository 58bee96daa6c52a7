"""Control process: the configured controller of section 11.6 at 50 Hz; tracks the reference or regulates to the goal.

`control.controller` picks one of `stack.core.controllers.CONTROLLERS` (gains from `control.params.<controller>`,
merged over the chapter's). Tracking controllers (approx_linearization, nonlinear, io_linearization) follow the
`planning/reference` stream; each reference sample is brought to the stamp of the odometry it is paired with by
`stack.core.reference.advance` (they are stamped a few milliseconds apart). Regulation controllers (cartesian,
posture) drive to the goal served on `planning/goal`.

Publishes the body twist (`cmd_vel`, geometry_msgs/TwistStamped) and the wheel speed command (`wheels/cmd`,
sensor_msgs/JointState velocity[] in rad/s) through the inverse of (11.14), saturated by one common scale so the
curvature is kept (`stack.core.speed_limiter`). Commands zero when it has nothing to act on (no goal, no reference),
when a regulator's goal is reached, when odometry or the reference goes stale (none for `control.stale_periods`
periods), and when the approximate linearization refuses a non-persistent reference (|v_d| < v_bar, (11.69)); each
such event is logged once and counted. Outputs carry the stamp of the odometry they used.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from typing import Any

from stack.core.controllers import CONTROLLERS, Command, Controller, ControllerError, Tolerances, make_controller
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D
from stack.core.reference import RefSample, advance
from stack.core.speed_limiter import SpeedLimits, limit
from stack.core.tracking import NonPersistentReferenceError
from trundle import msgs, topics
from trundle.component import Component, run_main
from trundle.config import Config, ControlConfig

log = logging.getLogger("control")

IDLE = Command(Twist2D(0.0, 0.0), 0.0, 0.0, False)


def reference_sample(msg: Any) -> RefSample:
    """A planning/reference message (nav_msgs/Odometry: q_d, v_d, w_d) as a sample; x_d', y_d' from (11.57)."""
    pose = Pose2D(*msgs.pose_xytheta(msg.pose.pose))
    v, w = float(msg.twist.twist.linear.x), float(msg.twist.twist.angular.z)
    return RefSample(pose, v, w, v * math.cos(pose.theta), v * math.sin(pose.theta))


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


def run(cfg: Config, _args: argparse.Namespace) -> int:
    c = cfg.control
    try:
        controller = controller_from(c)
    except ControllerError as exc:
        log.error("%s", exc)
        return 2
    comp = Component("control", cfg)
    spec = CONTROLLERS[c.controller]
    drive = DiffDrive(cfg.robot.wheel_radius, cfg.robot.wheel_separation)
    limits = SpeedLimits(cfg.robot.max_linear_speed, cfg.robot.max_angular_speed, cfg.robot.max_wheel_speed)
    odometry = comp.latest(topics.ODOM)
    goals = comp.latest(topics.PLANNED_GOAL)
    references = comp.latest(topics.REFERENCE)
    cmd_vel = comp.publisher(topics.CMD_VEL)
    wheel_cmd = comp.publisher(topics.WHEEL_CMD)
    status_pub = comp.publisher(topics.CONTROL_STATUS)
    loop = comp.rate(c.rate_hz)
    stale_after = c.stale_periods * loop.period
    gains = {**spec.defaults, **c.params.get(c.controller, {})}
    log.info("%s: %s, gains %s", c.controller, spec.description, gains)
    comp.ready()
    goal: Pose2D | None = None
    state = "idle"

    def enter(new_state: str, level: int, message: str, *fmt: Any) -> None:
        nonlocal state
        if new_state != state:
            comp.counters.inc(new_state)
            log.log(level, message, *fmt)
        state = new_state

    try:
        while not comp.stop.is_set():
            odom, odom_received = odometry.get()
            cmd, stamp = IDLE, time.time()
            if odom is None:
                state = "waiting_for_odometry"
            elif time.monotonic() - odom_received > stale_after:
                enter("stale_odometry", logging.WARNING, "odometry stale for more than %.3f s: commanding zero",
                      stale_after)
            else:
                stamp = msgs.to_seconds(odom.header.stamp)
                pose = Pose2D(*msgs.pose_xytheta(odom.pose.pose))
                if spec.needs == "goal":
                    goal_msg = goals.get()[0]
                    if goal_msg is not None and Pose2D(*msgs.pose_xytheta(goal_msg.pose)) != goal:
                        goal = Pose2D(*msgs.pose_xytheta(goal_msg.pose))
                        controller.reset()
                        log.info("regulating to goal (%.3f, %.3f, %.3f)", *goal)
                    if goal is None:
                        state = "idle"
                    else:
                        cmd = controller.update(pose, None, goal)
                        if cmd.arrived and state != "arrived":
                            log.info("goal reached: %.4f m from it", cmd.error)
                        state = "arrived" if cmd.arrived else "regulating"
                else:
                    ref_msg, ref_received = references.get()
                    if ref_msg is None:
                        state = "waiting_for_reference"
                    elif time.monotonic() - ref_received > stale_after:
                        enter("stale_reference", logging.WARNING,
                              "reference stale for more than %.3f s: commanding zero", stale_after)
                    else:
                        sample = advance(reference_sample(ref_msg), stamp - msgs.to_seconds(ref_msg.header.stamp))
                        try:
                            cmd = controller.update(pose, sample, None)
                            state = "tracking"
                        except NonPersistentReferenceError as exc:
                            enter("refused_reference", logging.ERROR, "%s: commanding zero", exc)
            twist, wheels, scale = limit(cmd.twist, drive, limits)
            if scale == 0.0:
                comp.counters.inc("non_finite_command")
            cmd_vel.put(msgs.twist_stamped(stamp, "base_link", twist.v, twist.omega))
            wheel_cmd.put(msgs.joint_state(stamp, list(topics.WHEEL_JOINTS), velocity=[wheels.left, wheels.right]))
            status_pub.put(msgs.diagnostic_array(stamp, [(
                msgs.OK, "control", state, c.controller,
                {"state": state, "error": f"{cmd.error:.6f}", "heading_error": f"{cmd.heading_error:.6f}",
                 "scale": f"{scale:.4f}"},
            )]))
            comp.diagnostics(extra={"state": state})
            loop.sleep()
    finally:
        comp.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main("control", run, argv, __doc__ or "")
