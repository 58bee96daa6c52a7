"""Control process: posture regulation (11.81)(11.82) toward the planned goal at 50 Hz.

Publishes the body twist (`cmd_vel`, geometry_msgs/TwistStamped) and the wheel speed command (`wheels/cmd`,
sensor_msgs/JointState velocity[] in rad/s) through the inverse of (11.14), saturated by one common scale so the
curvature is kept (`stack.core.speed_limiter`). Commands zero when there is no goal, when the goal is reached, and when
odometry goes stale (none for `control.stale_periods` periods). Outputs carry the stamp of the odometry they used.
"""

from __future__ import annotations

import argparse
import logging
import time

from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D
from stack.core.posture_regulation import PolarError, PostureGains, PostureRegulator
from stack.core.speed_limiter import SpeedLimits, limit
from trundle import msgs, topics
from trundle.component import Component, run_main
from trundle.config import Config

log = logging.getLogger("control")


def run(cfg: Config, _args: argparse.Namespace) -> int:
    comp = Component("control", cfg)
    c = cfg.control
    drive = DiffDrive(cfg.robot.wheel_radius, cfg.robot.wheel_separation)
    limits = SpeedLimits(cfg.robot.max_linear_speed, cfg.robot.max_angular_speed, cfg.robot.max_wheel_speed)
    regulator = PostureRegulator(PostureGains(c.k1, c.k2, c.k3), c.goal_tolerance, c.heading_tolerance)
    odometry = comp.latest(topics.ODOM)
    goals = comp.latest(topics.PLANNED_GOAL)
    cmd_vel = comp.publisher(topics.CMD_VEL)
    wheel_cmd = comp.publisher(topics.WHEEL_CMD)
    status_pub = comp.publisher(topics.CONTROL_STATUS)
    loop = comp.rate(c.rate_hz)
    stale_after = c.stale_periods * loop.period
    comp.ready()
    goal: Pose2D | None = None
    state = "idle"
    try:
        while not comp.stop.is_set():
            odom, odom_received = odometry.get()
            goal_msg = goals.get()[0]
            if goal_msg is not None:
                new_goal = Pose2D(*msgs.pose_xytheta(goal_msg.pose))
                if new_goal != goal:
                    goal = new_goal
                    regulator.reset()
                    log.info("regulating to goal (%.3f, %.3f, %.3f)", *goal)
            twist, error, scale, stamp = Twist2D(0.0, 0.0), PolarError(0.0, 0.0, 0.0), 1.0, time.time()
            if odom is None or time.monotonic() - odom_received > stale_after:
                if odom is not None and state != "stale":
                    comp.counters.inc("stale_odometry")
                    log.warning("odometry stale for more than %.3f s: commanding zero", stale_after)
                state = "stale" if odom is not None else "waiting_for_odometry"
            elif goal is None:
                state = "idle"
                stamp = msgs.to_seconds(odom.header.stamp)
            else:
                stamp = msgs.to_seconds(odom.header.stamp)
                out = regulator.update(Pose2D(*msgs.pose_xytheta(odom.pose.pose)), goal)
                error = out.error
                if out.arrived and state != "arrived":
                    log.info("goal reached: rho=%.4f m", error.rho)
                state = "arrived" if out.arrived else "regulating"
                twist = out.twist
            twist, wheels, scale = limit(twist, drive, limits)
            if scale == 0.0:
                comp.counters.inc("non_finite_command")
            cmd_vel.put(msgs.twist_stamped(stamp, "base_link", twist.v, twist.omega))
            wheel_cmd.put(msgs.joint_state(stamp, list(topics.WHEEL_JOINTS), velocity=[wheels.left, wheels.right]))
            status_pub.put(msgs.diagnostic_array(stamp, [(
                msgs.OK, "control", state, "posture_regulation",
                {"state": state, "rho": f"{error.rho:.6f}", "gamma": f"{error.gamma:.6f}",
                 "delta": f"{error.delta:.6f}", "scale": f"{scale:.4f}"},
            )]))
            comp.diagnostics(extra={"state": state})
            loop.sleep()
    finally:
        comp.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main("control", run, argv, __doc__ or "")
