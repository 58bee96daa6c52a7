"""The real-time path's encoders (trundle.fast_cdr) write exactly rosbags' CDR of the same message, over the whole
range of the values they carry, and the payloads decode back to those values."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from rosbags.serde import SerdeError

from trundle import fast_cdr, msgs

stamps = st.floats(min_value=0.0, max_value=2.1e9, allow_nan=False)  # builtin_interfaces/Time.sec is int32
finite = st.floats(allow_nan=False, allow_infinity=False)
frames = st.sampled_from(["", "odom", "world", "base_link", "a" * 7, "é"])
names = st.lists(st.text(max_size=12), min_size=0, max_size=4)
int32 = st.integers(-(2**31), 2**31 - 1)


@given(stamps, frames, frames, finite, finite, st.floats(-1e6, 1e6), finite, finite)
def test_odometry_is_rosbags_odometry(stamp, frame, child, x, y, theta, v, omega):
    payload = fast_cdr.OdometryCdr(frame, child).encode(stamp, x, y, theta, v, omega)
    assert payload == msgs.encode(msgs.odometry(stamp, frame, child, x, y, theta, v, omega), msgs.ODOMETRY)
    back = msgs.decode(payload, msgs.ODOMETRY)
    assert (back.header.frame_id, back.child_frame_id) == (frame, child)
    assert (back.pose.pose.position.x, back.twist.twist.angular.z) == (x, omega)


@given(stamps, frames, finite, finite)
def test_twist_stamped_is_rosbags_twist_stamped(stamp, frame, v, omega):
    payload = fast_cdr.TwistStampedCdr(frame).encode(stamp, v, omega)
    assert payload == msgs.encode(msgs.twist_stamped(stamp, frame, v, omega), msgs.TWIST_STAMPED)


@given(stamps, names, st.booleans(), st.booleans(), st.data())
def test_joint_state_is_rosbags_joint_state(stamp, joints, with_position, with_velocity, data):
    values = st.lists(finite, min_size=len(joints), max_size=len(joints))
    position = data.draw(values) if with_position else None
    velocity = data.draw(values) if with_velocity else None
    payload = fast_cdr.JointStateCdr(joints, with_position, with_velocity).encode(stamp, position or (),
                                                                                   velocity or ())
    assert payload == msgs.encode(msgs.joint_state(stamp, joints, position, velocity), msgs.JOINT_STATE)


@given(stamps, names, st.data())
def test_wheel_ticks_are_rosbags_wheel_ticks(stamp, joints, data):
    n = len(joints)
    shadow = data.draw(st.lists(int32, min_size=n, max_size=n))
    in_cpr = data.draw(st.lists(int32, min_size=n, max_size=n))
    cpt = data.draw(st.lists(st.floats(1.0, 1e9), min_size=n, max_size=n))
    payload = fast_cdr.WheelTicksCdr(joints, cpt).encode(stamp, shadow, in_cpr)
    assert payload == msgs.encode(msgs.wheel_ticks(stamp, joints, shadow, in_cpr, cpt), msgs.WHEEL_TICKS)
    back = msgs.decode(payload, msgs.WHEEL_TICKS)
    assert list(back.shadow_count) == shadow and list(back.count_in_cpr) == in_cpr


def test_each_message_is_its_own_copy():
    enc = fast_cdr.OdometryCdr("odom", "base_link")
    first = enc.encode(1.0, 1.0, 2.0, 0.5, 0.1, 0.2)
    enc.encode(2.0, -1.0, -2.0, -0.5, -0.1, -0.2)
    assert msgs.decode(first, msgs.ODOMETRY).pose.pose.position.x == 1.0  # the template was not written through


def test_values_outside_the_wire_type_raise_instead_of_wrapping():
    with pytest.raises(struct.error):
        fast_cdr.WheelTicksCdr(["l"], [1.0]).encode(0.0, [2**31], [0])
    with pytest.raises(struct.error):  # two joints, one value: a caller's bug, not a short message
        fast_cdr.JointStateCdr(["l", "r"], position=False).encode(0.0, velocity=[1.0])


def test_stamps_round_to_the_nanosecond_like_msgs_stamp():
    for t in (0.0, 1.9999999996, 1.7e9 + 0.123456789, math.nextafter(5.0, 0.0)):
        sec, nanosec = struct.unpack_from("<iI", fast_cdr.TwistStampedCdr("").encode(t, 0.0, 0.0), 4)
        ref = msgs.stamp(t)
        assert (sec, nanosec) == (ref.sec, ref.nanosec) and 0 <= nanosec < 1_000_000_000


texts = st.text(max_size=20)
statuses = st.lists(st.tuples(st.integers(0, 3), texts, texts, texts, st.dictionaries(texts, texts, max_size=5)),
                    max_size=4)


@given(stamps, statuses)
def test_diagnostic_array_is_rosbags_diagnostic_array(stamp, status_list):
    assert fast_cdr.diagnostic_array(stamp, status_list) == msgs.encode(msgs.diagnostic_array(stamp, status_list),
                                                                         msgs.DIAGNOSTIC_ARRAY)


@given(stamps, frames, frames, finite, finite, st.floats(-1e6, 1e6), finite, finite, st.booleans())
def test_planar_odometry_reads_what_rosbags_reads(stamp, frame, child, x, y, theta, v, omega, big_endian):
    msg = msgs.odometry(stamp, frame, child, x, y, theta, v, omega)
    msg.pose.covariance[:] = 1.0  # another writer's covariances: skipped, not misread
    payload = bytes(msgs.typestore().serialize_cdr(msg, msgs.ODOMETRY, little_endian=not big_endian))
    got = fast_cdr.planar_odometry(payload)
    assert got == fast_cdr.PlanarOdometry.from_msg(msgs.decode(payload, msgs.ODOMETRY))
    assert (got.stamp, got.x, got.omega, got.frame_id) == (msgs.to_seconds(msg.header.stamp), x, omega, frame)


@given(st.binary(max_size=800))
def test_planar_odometry_refuses_what_is_not_an_odometry(junk):
    """Any bytes: a PlanarOdometry only when rosbags also reads an Odometry there, else an error (which the subscriber
    counts as bad_payload)."""
    try:
        got = fast_cdr.planar_odometry(junk)
    except (ValueError, struct.error, SerdeError):
        return
    assert got == fast_cdr.PlanarOdometry.from_msg(msgs.decode(junk, msgs.ODOMETRY))


def test_a_truncated_or_padded_odometry_is_refused():
    good = fast_cdr.OdometryCdr("odom", "base_link").encode(1.0, 1.0, 2.0, 0.5, 0.1, 0.2)
    for bad in (good[:-1], good + b"\x00" * 4, good[:20]):
        with pytest.raises((ValueError, struct.error)):
            fast_cdr.planar_odometry(bad)


@given(stamps, names, st.data(), st.booleans())
def test_wheel_ticks_reads_what_rosbags_reads(stamp, joints, data, big_endian):
    n = len(joints)
    shadow = data.draw(st.lists(int32, min_size=n, max_size=n))
    cpt = data.draw(st.lists(st.floats(1.0, 1e9), max_size=3))  # another writer may send fewer or more
    msg = msgs.wheel_ticks(stamp, joints, shadow, shadow[::-1], cpt)
    payload = bytes(msgs.typestore().serialize_cdr(msg, msgs.WHEEL_TICKS, little_endian=not big_endian))
    got = fast_cdr.wheel_ticks(payload)
    assert got == fast_cdr.Ticks.from_msg(msgs.decode(payload, msgs.WHEEL_TICKS))
    assert got.stamp == msgs.to_seconds(msg.header.stamp) and list(got.shadow_count) == shadow


@given(stamps, names, st.data(), st.booleans(), st.booleans())
def test_joint_command_reads_what_rosbags_reads(stamp, joints, data, with_position, big_endian):
    n = len(joints)
    velocity = data.draw(st.lists(finite, max_size=n + 1))  # a malformed command may have any number
    position = data.draw(st.lists(finite, min_size=n, max_size=n)) if with_position else None
    msg = msgs.joint_state(stamp, joints, position, velocity)
    payload = bytes(msgs.typestore().serialize_cdr(msg, msgs.JOINT_STATE, little_endian=not big_endian))
    got = fast_cdr.joint_command(payload)
    assert (got.stamp_ns, got.name, got.velocity) == (msgs.to_nanoseconds(msg.header.stamp), joints, tuple(velocity))


@given(st.sampled_from(["wheel_ticks", "joint_command", "planar_odometry"]), st.data())
def test_a_damaged_payload_is_read_as_rosbags_reads_it_or_refused(reader, data):
    """A valid payload with bytes flipped, cut or appended: the reader raises, or agrees with rosbags."""
    good = {"wheel_ticks": fast_cdr.WheelTicksCdr(["l", "r"], [8.0, 8.0]).encode(1.5, [1, -2], [3, 4]),
            "joint_command": fast_cdr.JointStateCdr(["l", "r"], position=False).encode(1.5, velocity=[0.5, -0.5]),
            "planar_odometry": fast_cdr.OdometryCdr("odom", "base").encode(1.5, 1.0, 2.0, 0.3, 0.1, 0.2)}[reader]
    bad = bytearray(good)
    for at in data.draw(st.lists(st.integers(0, len(good) - 1), min_size=1, max_size=3)):
        bad[at] = data.draw(st.integers(0, 255))
    bad = bad[:data.draw(st.integers(0, len(bad)))] + data.draw(st.binary(max_size=8))
    typename = {"wheel_ticks": msgs.WHEEL_TICKS, "joint_command": msgs.JOINT_STATE,
                "planar_odometry": msgs.ODOMETRY}[reader]
    try:
        got = getattr(fast_cdr, reader)(bytes(bad))
    except (ValueError, struct.error, SerdeError):
        return
    ref = msgs.decode(bytes(bad), typename)  # what the reader accepted, rosbags reads too
    assert msgs.to_nanoseconds(ref.header.stamp) == got.stamp_ns
