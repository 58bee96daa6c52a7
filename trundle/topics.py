"""Every topic of the stack: key (relative to the robot namespace), ROS 2 type, nominal rate and publisher.

Keys are plain topic names; on Zenoh they are prefixed with the robot namespace (``robot/odom``). Ground truth lives
under ``sim/``, apart from the robot's own topics: the stack never subscribes to it. The README's topic table is
generated from this list (``trundle topics``), so the two cannot disagree.
"""

from __future__ import annotations

import re
from typing import NamedTuple

from trundle import msgs


class Topic(NamedTuple):
    key: str
    type: str
    rate: str
    publisher: str
    description: str

    @property
    def nominal_hz(self) -> float | None:
        """The rate a healthy run publishes at in total [Hz]; None for topics sent on demand or at varying rates."""
        match = re.fullmatch(r"(\d+(?:\.\d+)?) Hz( per axis)?", self.rate)
        if match is None:
            return None
        return float(match.group(1)) * (len(WHEEL_JOINTS) if match.group(2) else 1)


SIM_NAMESPACE = "sim"
# Joint names of the drive wheels in every JointState, left then right.
WHEEL_JOINTS = ("left_wheel_joint", "right_wheel_joint")

WHEEL_STATE = Topic("wheels/state", msgs.JOINT_STATE, "100 Hz", "bridge",
                    "wheel angle [rad] and speed [rad/s] from Get_Encoder_Estimates, left then right")
WHEEL_TICKS = Topic("wheels/ticks", msgs.WHEEL_TICKS, "100 Hz", "bridge",
                    "raw integer encoder counts (Get_Encoder_Count), kept exactly")
WHEEL_CMD = Topic("wheels/cmd", msgs.JOINT_STATE, "50 Hz", "control",
                  "wheel speed command [rad/s] in velocity[], left then right (inverse of (11.14))")
MOTOR_STATUS = Topic("motors/status", msgs.DIAGNOSTIC_ARRAY, "10 Hz", "bridge",
                     "axis state and error flags from each Heartbeat, one status per axis")
CAN_RX = Topic("can/rx", msgs.CAN_FRAME_ARRAY, "10 Hz", "bridge",
               "every raw frame received (not those a bridge behind the bus sheds), batched every bridge.mirror_period")
CAN_TX = Topic("can/tx", msgs.CAN_FRAME_ARRAY, "10 Hz", "bridge",
               "every raw frame sent to the bus, batched every bridge.mirror_period")
ODOM = Topic("odom", msgs.ODOMETRY, "100 Hz", "localization", "odometric pose in frame odom, exact integration")
GOAL_POSE = Topic("goal_pose", msgs.POSE_STAMPED, "on demand", "user / launcher", "goal request (frame odom)")
REFERENCE_PATH = Topic("reference_path", msgs.PATH, "on demand", "user / launcher",
                       "a trajectory to track: poses stamped with their time on it, frame odom (starts on arrival)")
PLANNED_GOAL = Topic("planning/goal", msgs.POSE_STAMPED, "1 Hz", "planning",
                     "the goal being planned for (sent when adopted, then kept alive)")
PLAN = Topic("planning/path", msgs.PATH, "1 Hz", "planning",
             "planned path, each pose stamped with its time on the trajectory (section 11.5)")
TRAJECTORY = Topic("planning/trajectory", msgs.TRAJECTORY, "on demand", "planning",
                   "the trajectory a tracking controller follows, whole: t, pose, v_d, w_d from t0 = header.stamp "
                   "(sent when adopted; a query on the key answers the one being served)")
REFERENCE = Topic("control/reference", msgs.ODOMETRY, "50 Hz", "control",
                  "the trajectory sampled at the odometry stamp of each tracking tick: pose, v_d, w_d (frame odom)")
CMD_VEL = Topic("cmd_vel", msgs.TWIST_STAMPED, "50 Hz", "control", "body twist command v [m/s], omega [rad/s]")
CONTROL_STATUS = Topic("control/status", msgs.DIAGNOSTIC_ARRAY, "50 Hz", "control",
                       "controller state, the error it acts on, saturation scale, stamps of the inputs used")
DIAGNOSTICS = Topic("diagnostics", msgs.DIAGNOSTIC_ARRAY, "1 Hz per process", "every component",
                    "loop count, overruns, bad-input counters")
GROUND_TRUTH = Topic("ground_truth", msgs.ODOMETRY, "100 Hz", "emu",
                     "plant pose in frame world (under sim/, never read by the stack)")

ROBOT_TOPICS = (WHEEL_STATE, WHEEL_TICKS, WHEEL_CMD, MOTOR_STATUS, CAN_RX, CAN_TX, ODOM, GOAL_POSE, REFERENCE_PATH,
                PLANNED_GOAL, PLAN, TRAJECTORY, REFERENCE, CMD_VEL, CONTROL_STATUS, DIAGNOSTICS)

# What the stack acts on: replayed into a running robot these would move it (`trundle replay` leaves them out while a
# bridge is live, unless --allow-commands).
ACTED_ON = (WHEEL_CMD, WHEEL_TICKS, ODOM, GOAL_POSE, REFERENCE_PATH, PLANNED_GOAL, TRAJECTORY)

# Queryable of the planning process: payload a goal (PoseStamped, CDR), selector parameters the planner and its
# parameters (planner=reeds_shepp;v_max=0.4); replies the Path, or an error naming what is wrong.
PLAN_SERVICE = "planning/plan"
# Queries on the key of `odom` are answered by localization with its newest odometry, and on `planning/trajectory` by
# planning with the trajectory it serves: a process that needs the latest value once (the start of a plan, a control
# process restarted mid-run) asks for it instead of taking a stream it would mostly drop.
SIM_TOPICS = (GROUND_TRUTH,)


def by_key(key: str, namespace: str = "robot") -> Topic | None:
    """The topic a Zenoh key (or MCAP channel, with its leading slash) belongs to, if it is one of the table's."""
    key = key.lstrip("/")
    for topic in ROBOT_TOPICS:
        if key == robot_key(namespace, topic):
            return topic
    for topic in SIM_TOPICS:
        if key == sim_key(topic, namespace):
            return topic
    return None


def robot_key(namespace: str, topic: Topic) -> str:
    return f"{namespace}/{topic.key}"


def sim_key(topic: Topic, namespace: str) -> str:
    """Ground truth of the robot `namespace`, under sim/ apart from its own topics (two robots' never mix)."""
    return f"{SIM_NAMESPACE}/{namespace}/{topic.key}"


def markdown_table(namespace: str = "robot") -> str:
    rows = ["| key | type | rate | publisher | content |", "|---|---|---|---|---|"]
    for topic in ROBOT_TOPICS:
        rows.append(f"| `{robot_key(namespace, topic)}` | {topic.type} | {topic.rate} | {topic.publisher} | "
                    f"{topic.description} |")
    for topic in SIM_TOPICS:
        rows.append(f"| `{sim_key(topic, namespace)}` | {topic.type} | {topic.rate} | {topic.publisher} | "
                    f"{topic.description} |")
    return "\n".join(rows)
