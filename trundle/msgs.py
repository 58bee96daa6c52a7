"""ROS 2 message types in CDR: the one schema of every Zenoh payload and every MCAP channel.

Standard types from rosbags' ROS 2 Humble type store, and four registered here (can_msgs Frame, trundle_msgs
CanFrameArray, WheelTicks and Trajectory), whose definitions go into every MCAP file.
Details: docs/runtime.md#msgs
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

CAN_FRAME_MSG = """\
std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
"""

CAN_FRAME_ARRAY_MSG = """\
# CAN frames read off or written to the bus together (one read of the bus, the frames of one command), oldest first.
# header.stamp is the newest frame's; header.frame_id the bus channel.
std_msgs/Header header
can_msgs/Frame[] frames
"""

WHEEL_TICKS_MSG = """\
# Raw encoder counts of the drive wheels, exactly as the motor controllers report them (Get_Encoder_Count).
std_msgs/Header header
string[] name
int32[] shadow_count
int32[] count_in_cpr
float64[] counts_per_wheel_turn
"""

TRAJECTORY_MSG = """\
# A time-parameterised trajectory of the robot (section 11.5), in columns: sample k is at time t[k] on the trajectory,
# pose (x[k], y[k], theta[k]) and inputs (v[k], w[k]) of the unicycle (11.13); evaluated between samples by linear
# interpolation. header.stamp is the instant t = 0 (an odometry stamp), header.frame_id the frame of the poses.
std_msgs/Header header
string planner
float64[] t
float64[] x
float64[] y
float64[] theta
float64[] v
float64[] w
"""

ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CAN_FRAME = "can_msgs/msg/Frame"
CAN_FRAME_ARRAY = "trundle_msgs/msg/CanFrameArray"
WHEEL_TICKS = "trundle_msgs/msg/WheelTicks"
TRAJECTORY = "trundle_msgs/msg/Trajectory"

CDR_ENCODING_PREFIX = "application/cdr;"


@lru_cache(maxsize=1)
def typestore() -> Any:
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSG, CAN_FRAME))
    store.register(get_types_from_msg(CAN_FRAME_ARRAY_MSG, CAN_FRAME_ARRAY))
    store.register(get_types_from_msg(WHEEL_TICKS_MSG, WHEEL_TICKS))
    store.register(get_types_from_msg(TRAJECTORY_MSG, TRAJECTORY))
    return store


def msg_class(typename: str) -> Any:
    return typestore().types[typename]


def prepare(typename: str) -> None:
    """Generate the CDR code of a type (and the types it nests) now: rosbags does it at the first message, which
    costs 5-20 ms (ten times that in the vcan VM), a stall in a fixed-rate loop. Publishers and subscribers call it."""
    typestore().get_msgdef(typename)


def encode(msg: Any, typename: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, typename))


def decode(data: bytes | bytearray | memoryview, typename: str) -> Any:
    return typestore().deserialize_cdr(bytes(data), typename)


def msgdef(typename: str) -> str:
    """The ros2msg schema text (with dependencies) that MCAP channels carry."""
    return typestore().generate_msgdef(typename, ros_version=2)[0]


# ---- builders for the messages the stack uses -------------------------------------------------------------------


def stamp_parts(t: float) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time from seconds since the epoch."""
    sec = math.floor(t)
    nanosec = round((t - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return int(sec), nanosec


def stamp(t: float) -> Any:
    """builtin_interfaces/Time from seconds since the epoch."""
    sec, nanosec = stamp_parts(t)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def to_seconds(time_msg: Any) -> float:
    return time_msg.sec + time_msg.nanosec * 1e-9


def to_nanoseconds(time_msg: Any) -> int:
    """builtin_interfaces/Time as integer nanoseconds since the epoch (exact: a key to find a message by its stamp)."""
    return int(time_msg.sec) * 1_000_000_000 + int(time_msg.nanosec)


def header(t: float, frame_id: str = "") -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=stamp(t), frame_id=frame_id)


def yaw_quaternion(theta: float) -> tuple[float, float]:
    """(z, w) of the unit quaternion of a rotation by theta [rad] about z (x = y = 0)."""
    return math.sin(theta / 2), math.cos(theta / 2)


def quaternion_from_yaw(theta: float) -> Any:
    z, w = yaw_quaternion(theta)
    return msg_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=z, w=w)


def yaw_from_quaternion(q: Any) -> float:
    return float(yaw_from_xyzw(q.x, q.y, q.z, q.w))


def yaw_from_xyzw(x: Any, y: Any, z: Any, w: Any) -> Any:
    """Yaw of a rotation about z (planar robot; REP-103, counter-clockwise positive); scalars or numpy columns."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose(x: float, y: float, theta: float) -> Any:
    point = msg_class("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0)
    return msg_class("geometry_msgs/msg/Pose")(position=point, orientation=quaternion_from_yaw(theta))


def pose_stamped(t: float, frame_id: str, x: float, y: float, theta: float) -> Any:
    return msg_class(POSE_STAMPED)(header=header(t, frame_id), pose=pose(x, y, theta))


def pose_xytheta(p: Any) -> tuple[float, float, float]:
    return p.position.x, p.position.y, yaw_from_quaternion(p.orientation)


def twist(v: float, omega: float) -> Any:
    vec = msg_class("geometry_msgs/msg/Vector3")
    return msg_class("geometry_msgs/msg/Twist")(
        linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(omega))
    )


def twist_stamped(t: float, frame_id: str, v: float, omega: float) -> Any:
    return msg_class(TWIST_STAMPED)(header=header(t, frame_id), twist=twist(v, omega))


def odometry(
    t: float, frame_id: str, child_frame_id: str, x: float, y: float, theta: float, v: float, omega: float
) -> Any:
    cov = np.zeros(36, dtype=np.float64)
    pwc = msg_class("geometry_msgs/msg/PoseWithCovariance")(pose=pose(x, y, theta), covariance=cov)
    twc = msg_class("geometry_msgs/msg/TwistWithCovariance")(twist=twist(v, omega), covariance=cov.copy())
    return msg_class(ODOMETRY)(header=header(t, frame_id), child_frame_id=child_frame_id, pose=pwc, twist=twc)


def joint_state(
    t: float, names: list[str], position: list[float] | None = None, velocity: list[float] | None = None
) -> Any:
    empty = np.zeros(0, dtype=np.float64)
    return msg_class(JOINT_STATE)(
        header=header(t),
        name=list(names),
        position=np.asarray(position, dtype=np.float64) if position is not None else empty,
        velocity=np.asarray(velocity, dtype=np.float64) if velocity is not None else empty,
        effort=empty.copy(),
    )


def wheel_ticks(
    t: float, names: list[str], shadow_count: list[int], count_in_cpr: list[int], counts_per_wheel_turn: list[float]
) -> Any:
    return msg_class(WHEEL_TICKS)(
        header=header(t),
        name=list(names),
        shadow_count=np.asarray(shadow_count, dtype=np.int32),
        count_in_cpr=np.asarray(count_in_cpr, dtype=np.int32),
        counts_per_wheel_turn=np.asarray(counts_per_wheel_turn, dtype=np.float64),
    )


def stamp_after(t: float, offset: float) -> Any:
    """builtin_interfaces/Time of t + offset, added in integer nanoseconds: an epoch-sized t as a float resolves only
    ~0.2 us, so t + offset computed in floats would jitter the spacing of closely spaced stamps."""
    base = stamp(t)
    total = int(base.sec) * 1_000_000_000 + int(base.nanosec) + round(offset * 1e9)
    return msg_class("builtin_interfaces/msg/Time")(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def path(t: float, frame_id: str, poses: list[tuple[float, float, float]], offsets: list[float] | None = None) -> Any:
    """nav_msgs/Path stamped t; each pose stamped t + its offset [s] when `offsets` is given, else with t."""
    times = offsets if offsets is not None else [0.0] * len(poses)
    out = []
    for dt, p in zip(times, poses, strict=True):
        ps = pose_stamped(t, frame_id, *p)
        ps.header.stamp = stamp_after(t, dt)
        out.append(ps)
    return msg_class(PATH)(header=header(t, frame_id), poses=out)


def path_samples(msg: Any) -> tuple[list[float], list[float], list[float], list[float]]:
    """(time of each pose since the first [s], x, y, theta) of a nav_msgs/Path.

    The times are differences of the integer (sec, nanosec) stamps, so epoch-sized stamps keep nanosecond resolution
    (a float of ~1.7e9 s resolves only ~0.2 us, which finite differences over 20 ms would turn into 1e-5 errors).
    """
    stamps, xs, ys, ths = [], [], [], []
    first = msg.poses[0].header.stamp if msg.poses else None
    for ps in msg.poses:
        x, y, th = pose_xytheta(ps.pose)
        st = ps.header.stamp
        stamps.append((int(st.sec) - int(first.sec)) + (int(st.nanosec) - int(first.nanosec)) * 1e-9)
        xs.append(x)
        ys.append(y)
        ths.append(th)
    return stamps, xs, ys, ths


def trajectory(start: Any, frame_id: str, planner: str, columns: tuple[Any, ...]) -> Any:
    """trundle_msgs/Trajectory starting at `start` (a builtin_interfaces/Time, kept exactly) from the columns
    (t [s], x [m], y [m], theta [rad], v [m/s], w [rad/s])."""
    t, x, y, theta, v, w = (np.asarray(c, dtype=np.float64) for c in columns)
    hdr = msg_class("std_msgs/msg/Header")(stamp=start, frame_id=frame_id)
    return msg_class(TRAJECTORY)(header=hdr, planner=planner, t=t, x=x, y=y, theta=theta, v=v, w=w)


def can_frame(t: float, arbitration_id: int, data: bytes, is_rtr: bool = False, is_extended: bool = False,
              is_error: bool = False, dlc: int | None = None) -> Any:
    payload = np.zeros(8, dtype=np.uint8)
    payload[: len(data)] = np.frombuffer(bytes(data[:8]), dtype=np.uint8)
    return msg_class(CAN_FRAME)(
        header=header(t),
        id=int(arbitration_id),
        is_rtr=bool(is_rtr),
        is_extended=bool(is_extended),
        is_error=bool(is_error),
        dlc=int(len(data) if dlc is None else dlc),
        data=payload,
    )


def can_frame_array(t: float, frame_id: str, frames: list[Any]) -> Any:
    """trundle_msgs/CanFrameArray of can_msgs/Frame messages (see can_frame), stamped t."""
    return msg_class(CAN_FRAME_ARRAY)(header=header(t, frame_id), frames=list(frames))


# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3


def diagnostic_array(t: float, statuses: list[tuple[int, str, str, str, dict[str, Any]]]) -> Any:
    """statuses: (level, name, message, hardware_id, key/values)."""
    kv = msg_class("diagnostic_msgs/msg/KeyValue")
    status = msg_class("diagnostic_msgs/msg/DiagnosticStatus")
    return msg_class(DIAGNOSTIC_ARRAY)(
        header=header(t),
        status=[
            status(level=int(level), name=name, message=message, hardware_id=hw,
                   values=[kv(key=str(k), value=str(v)) for k, v in values.items()])
            for level, name, message, hw, values in statuses
        ],
    )


def diagnostic_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}
