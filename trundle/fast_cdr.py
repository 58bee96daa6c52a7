"""CDR of the messages the real-time path sends and reads at 50-100 Hz, straight from and to numbers.

Encoders pack one fixed shape into a `struct` byte template, readers take what a stage needs into a NamedTuple; both
agree with rosbags exactly, which every other message stays with (`trundle.msgs`).
Details: docs/runtime.md#fast_cdr
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, NamedTuple

from trundle import msgs

ENCAPSULATION = b"\x00\x01\x00\x00"  # plain CDR, little endian
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")


class _Layout:
    """A CDR body being laid out: fields appended with their alignment (relative to the body's start)."""

    def __init__(self) -> None:
        self.body = bytearray()

    def align(self, size: int) -> None:
        self.body.extend(b"\x00" * (-len(self.body) % size))

    def u32(self, value: int) -> None:
        self.align(4)
        self.body.extend(_U32.pack(value))

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.u32(len(data))
        self.body.extend(data)

    def strings(self, texts: Sequence[str]) -> None:
        """string[]: the count, then each string."""
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def header(self, frame_id: str) -> int:
        """std_msgs/Header with a zero stamp; returns the stamp's offset."""
        at = len(self.body)
        self.body.extend(_STAMP.pack(0, 0))
        self.string(frame_id)
        return at

    def reserve(self, count: int, size: int) -> int:
        """`count` zeroed elements of `size` bytes, aligned; returns their offset."""
        if count:
            self.align(size)
        at = len(self.body)
        self.body.extend(b"\x00" * (count * size))
        return at

    def sequence(self, count: int, size: int) -> int:
        """A sequence of `count` zeroed elements of `size` bytes; returns the offset of its first element."""
        self.u32(count)
        return self.reserve(count, size)

    def template(self) -> bytearray:
        return bytearray(ENCAPSULATION) + self.body


class _Encoder:
    __slots__ = ("_stamp_at", "_template")

    def _pack(self, stamp: float, stamp_ns: int | None = None) -> bytearray:
        """The template with its header stamp: `stamp_ns` exactly when given (a float of epoch seconds resolves only
        ~0.2 us), else `stamp` [s]."""
        out = self._template[:]
        parts = msgs.stamp_parts(stamp) if stamp_ns is None else divmod(stamp_ns, 1_000_000_000)
        _STAMP.pack_into(out, self._stamp_at, *parts)
        return out


class OdometryCdr(_Encoder):
    """nav_msgs/Odometry in a plane (z = 0, zero covariances), the shape of `msgs.odometry`."""

    __slots__ = ("_pose_at", "_twist_at")
    _POSE = struct.Struct("<2d24xdd")  # x, y, (z, qx, qy) = 0, qz, qw
    _TWIST = struct.Struct("<d32xd")  # linear.x, (linear.y, linear.z, angular.x, angular.y) = 0, angular.z

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        lay = _Layout()
        stamp_at = 4 + lay.header(frame_id)
        lay.string(child_frame_id)
        self._pose_at = 4 + lay.reserve(7, 8)
        lay.reserve(36, 8)  # pose covariance
        self._twist_at = 4 + lay.reserve(6, 8)
        lay.reserve(36, 8)  # twist covariance
        self._template, self._stamp_at = lay.template(), stamp_at

    def encode(self, stamp: float, x: float, y: float, theta: float, v: float, omega: float, *,
               stamp_ns: int | None = None) -> bytes:
        out = self._pack(stamp, stamp_ns)
        q = msgs.yaw_quaternion(theta)
        self._POSE.pack_into(out, self._pose_at, x, y, q[0], q[1])
        self._TWIST.pack_into(out, self._twist_at, v, omega)
        return bytes(out)


class TwistStampedCdr(_Encoder):
    """geometry_msgs/TwistStamped of a unicycle (v along x, omega about z), the shape of `msgs.twist_stamped`."""

    __slots__ = ("_twist_at",)

    def __init__(self, frame_id: str) -> None:
        lay = _Layout()
        stamp_at = 4 + lay.header(frame_id)
        self._twist_at = 4 + lay.reserve(6, 8)
        self._template, self._stamp_at = lay.template(), stamp_at

    def encode(self, stamp: float, v: float, omega: float) -> bytes:
        out = self._pack(stamp)
        OdometryCdr._TWIST.pack_into(out, self._twist_at, v, omega)
        return bytes(out)


class JointStateCdr(_Encoder):
    """sensor_msgs/JointState of fixed joints (empty frame_id), with position and/or velocity filled, no effort."""

    __slots__ = ("_position", "_velocity")

    def __init__(self, names: Sequence[str], position: bool = True, velocity: bool = True) -> None:
        lay = _Layout()
        stamp_at = 4 + lay.header("")
        lay.strings(names)
        n = len(names)
        values = struct.Struct(f"<{n}d")
        fields = []
        for filled in (position, velocity):  # an array left out is empty, as msgs.joint_state leaves it
            at = lay.sequence(n if filled else 0, 8)
            fields.append((4 + at, values) if filled else None)
        self._position, self._velocity = fields
        lay.sequence(0, 8)  # effort
        self._template, self._stamp_at = lay.template(), stamp_at

    def encode(self, stamp: float, position: Sequence[float] = (), velocity: Sequence[float] = ()) -> bytes:
        out = self._pack(stamp)
        for field, values in ((self._position, position), (self._velocity, velocity)):
            if field is not None:
                field[1].pack_into(out, field[0], *values)
        return bytes(out)


class WheelTicksCdr(_Encoder):
    """trundle_msgs/WheelTicks of fixed wheels (empty frame_id) and counts per wheel turn, the shape of
    `msgs.wheel_ticks`."""

    __slots__ = ("_counts",)

    def __init__(self, names: Sequence[str], counts_per_wheel_turn: Sequence[float]) -> None:
        lay = _Layout()
        stamp_at = 4 + lay.header("")
        lay.strings(names)
        n = len(names)
        shadow_at = lay.sequence(n, 4)
        in_cpr_at = lay.sequence(n, 4)
        cpt_at = lay.sequence(len(counts_per_wheel_turn), 8)
        lay.body[cpt_at:cpt_at + 8 * len(counts_per_wheel_turn)] = struct.pack(
            f"<{len(counts_per_wheel_turn)}d", *counts_per_wheel_turn)
        if in_cpr_at != shadow_at + 4 * n + 4:
            raise AssertionError("int32 sequences are contiguous after their counts")
        # both int32 arrays with the count between them, in one pack
        self._counts = (4 + shadow_at, struct.Struct(f"<{n}iI{n}i"), n)
        self._template, self._stamp_at = lay.template(), stamp_at

    def encode(self, stamp: float, shadow_count: Sequence[int], count_in_cpr: Sequence[int]) -> bytes:
        out = self._pack(stamp)
        at, fmt, n = self._counts
        fmt.pack_into(out, at, *shadow_count, n, *count_in_cpr)
        return bytes(out)


def diagnostic_array(stamp: float, statuses: Sequence[tuple[int, str, str, str, dict[str, Any]]]) -> bytes:
    """diagnostic_msgs/DiagnosticArray (empty frame_id), the message of `msgs.diagnostic_array`, in CDR."""
    lay = _Layout()
    lay.body.extend(_STAMP.pack(*msgs.stamp_parts(stamp)))
    lay.string("")
    lay.u32(len(statuses))
    for level, name, message, hardware_id, values in statuses:
        lay.body.extend(struct.pack("<b", level))
        for text in (name, message, hardware_id):
            lay.string(text)
        lay.u32(len(values))
        for key, value in values.items():
            lay.string(str(key))
            lay.string(str(value))
    return bytes(lay.template())


class PlanarOdometry(NamedTuple):
    """What a planar robot's controller reads of a nav_msgs/Odometry: the stamp, the pose (x, y, yaw) in frame_id, the
    body twist (v, omega) in child_frame_id."""

    stamp_ns: int  # header.stamp [ns since the epoch], exact
    x: float  # [m]
    y: float  # [m]
    theta: float  # yaw of the orientation [rad], REP-103
    v: float  # twist.linear.x [m/s]
    omega: float  # twist.angular.z [rad/s]
    frame_id: str
    child_frame_id: str

    @property
    def stamp(self) -> float:
        """[s since the epoch], computed as `msgs.to_seconds` computes it from (sec, nanosec), to the last bit"""
        return _seconds(self.stamp_ns)

    @classmethod
    def from_msg(cls, msg: Any) -> PlanarOdometry:
        """From a decoded nav_msgs/Odometry (a log read by rosbags)."""
        p, tw = msg.pose.pose, msg.twist.twist
        o = p.orientation
        return cls(msgs.to_nanoseconds(msg.header.stamp), float(p.position.x), float(p.position.y),
                   float(msgs.yaw_from_xyzw(o.x, o.y, o.z, o.w)), float(tw.linear.x), float(tw.angular.z),
                   msg.header.frame_id, msg.child_frame_id)


_POSE_TWIST = struct.Struct("<3d4d288x6d288x")  # position, orientation, (pose covariance), linear, angular, (cov.)


def _read_string(data: Any, at: int) -> tuple[str, int]:
    at += -at % 4
    (size,) = _U32.unpack_from(data, at)
    end = at + 4 + size
    if size == 0 or end > len(data) or data[end - 1] != 0:
        raise ValueError(f"bad CDR string at {at}")
    return bytes(data[at + 4:end - 1]).decode(), end


class _Reader:
    """Walks a little-endian CDR body; every read checks its bounds (struct.error or ValueError past the end)."""

    __slots__ = ("at", "body")

    def __init__(self, payload: bytes) -> None:
        if payload[:2] != b"\x00\x01":
            raise ValueError(f"not little-endian plain CDR: encapsulation {payload[:4].hex()}")
        self.body, self.at = memoryview(payload)[4:], 0

    def stamp_ns(self) -> int:
        sec, nanosec = _STAMP.unpack_from(self.body, self.at)
        self.at += 8
        return sec * 1_000_000_000 + nanosec

    def string(self) -> str:
        text, self.at = _read_string(self.body, self.at)
        return text

    def count(self) -> int:
        self.at += -self.at % 4
        (n,) = _U32.unpack_from(self.body, self.at)
        self.at += 4
        return n

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self.count())]

    def array(self, code: str, size: int) -> tuple[Any, ...]:
        n = self.count()
        if n:
            self.at += -self.at % size
        values = struct.unpack_from(f"<{n}{code}", self.body, self.at)
        self.at += n * size
        return values

    def end(self) -> None:
        if not self.at <= len(self.body) <= self.at + 3:  # rosbags' rule: at most 3 bytes of final alignment
            raise ValueError(f"{len(self.body) - self.at} bytes after the message")


class Ticks(NamedTuple):
    """A trundle_msgs/WheelTicks, as localization reads it."""

    stamp_ns: int  # header.stamp [ns since the epoch], exact
    name: list[str]
    shadow_count: tuple[int, ...]
    count_in_cpr: tuple[int, ...]
    counts_per_wheel_turn: tuple[float, ...]

    @property
    def stamp(self) -> float:
        """[s since the epoch], as `msgs.to_seconds` computes it"""
        return _seconds(self.stamp_ns)

    @classmethod
    def from_msg(cls, msg: Any) -> Ticks:
        return cls(msgs.to_nanoseconds(msg.header.stamp), list(msg.name), tuple(int(c) for c in msg.shadow_count),
                   tuple(int(c) for c in msg.count_in_cpr), tuple(float(c) for c in msg.counts_per_wheel_turn))


def wheel_ticks(payload: bytes) -> Ticks:
    """The Ticks of a trundle_msgs/WheelTicks payload (CDR; big-endian goes through rosbags)."""
    if payload[:2] == b"\x00\x00":
        return Ticks.from_msg(msgs.decode(payload, msgs.WHEEL_TICKS))
    r = _Reader(payload)
    stamp_ns = r.stamp_ns()
    r.string()  # frame_id
    out = Ticks(stamp_ns, r.strings(), r.array("i", 4), r.array("i", 4), r.array("d", 8))
    r.end()
    return out


class JointCommand(NamedTuple):
    """What the bridge reads of a sensor_msgs/JointState wheel command."""

    stamp_ns: int  # header.stamp [ns since the epoch], exact
    name: list[str]
    velocity: tuple[float, ...]  # [rad/s]

    @property
    def stamp(self) -> float:
        """[s since the epoch], as `msgs.to_seconds` computes it"""
        return _seconds(self.stamp_ns)


def joint_command(payload: bytes) -> JointCommand:
    """The JointCommand of a sensor_msgs/JointState payload (CDR; big-endian goes through rosbags)."""
    if payload[:2] == b"\x00\x00":
        m = msgs.decode(payload, msgs.JOINT_STATE)
        return JointCommand(msgs.to_nanoseconds(m.header.stamp), list(m.name), tuple(float(v) for v in m.velocity))
    r = _Reader(payload)
    stamp_ns = r.stamp_ns()
    r.string()  # frame_id
    name = r.strings()
    r.array("d", 8)  # position
    out = JointCommand(stamp_ns, name, r.array("d", 8))
    r.array("d", 8)  # effort
    r.end()
    return out


def _seconds(stamp_ns: int) -> float:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return sec + nanosec * 1e-9


def planar_odometry(payload: bytes) -> PlanarOdometry:
    """The PlanarOdometry of a nav_msgs/Odometry payload (CDR); raises ValueError (or struct.error) on a payload that
    is not one. Big-endian CDR goes through rosbags."""
    if payload[:2] == b"\x00\x00":
        return PlanarOdometry.from_msg(msgs.decode(payload, msgs.ODOMETRY))
    r = _Reader(payload)
    stamp_ns = r.stamp_ns()
    frame_id, child_frame_id = r.string(), r.string()
    r.at += -r.at % 8
    px, py, _pz, qx, qy, qz, qw, vx, _vy, _vz, _wx, _wy, wz = _POSE_TWIST.unpack_from(r.body, r.at)
    r.at += _POSE_TWIST.size
    r.end()
    return PlanarOdometry(stamp_ns, px, py, float(msgs.yaw_from_xyzw(qx, qy, qz, qw)), vx, wz, frame_id,
                          child_frame_id)
