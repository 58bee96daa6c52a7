"""The virtual bus's wire format (trundle.canbus.wire): the fast path writes and reads exactly rosbags' CDR of
trundle_msgs/CanFrameArray, and hands every other shape to rosbags."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from trundle import msgs
from trundle.canbus import wire

frame = st.builds(
    lambda stamp, arb, data, rtr, ext, err: wire.WireFrame(stamp, arb, b"" if rtr else data, 8 if rtr else len(data),
                                                           rtr, ext, err),
    st.floats(min_value=0.0, max_value=2.1e9, allow_nan=False), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
    st.booleans(), st.booleans(), st.booleans())


def rosbags_bytes(stamp: float, channel: str, frames: list[wire.WireFrame]) -> bytes:
    return msgs.encode(msgs.can_frame_array(stamp, channel, [
        msgs.can_frame(f.stamp, f.arbitration_id, f.data, f.is_rtr, f.is_extended, f.is_error, f.dlc)
        for f in frames]), msgs.CAN_FRAME_ARRAY)


@given(st.floats(min_value=0.0, max_value=2.1e9, allow_nan=False), st.sampled_from(["", "vcan0", "can12", "x" * 7]),
       st.lists(frame, max_size=20))
def test_the_fast_path_is_byte_for_byte_rosbags_and_reads_back(stamp, channel, frames):
    payload = wire.encode(stamp, channel, frames)
    assert payload == rosbags_bytes(stamp, channel, frames)
    got_stamp, got_channel, got = wire.decode(payload)
    assert got_channel == channel and got_stamp == msgs.to_seconds(msgs.stamp(stamp))
    assert [(f.arbitration_id, f.data, f.dlc, f.is_rtr, f.is_extended, f.is_error) for f in got] == [
        (f.arbitration_id, f.data, f.dlc, f.is_rtr, f.is_extended, f.is_error) for f in frames]
    assert [f.stamp for f in got] == [msgs.to_seconds(msgs.stamp(f.stamp)) for f in frames]


def test_another_shape_goes_through_rosbags():
    f = msgs.can_frame(12.5, 0x29, b"\x01\x02\x03")
    f.header.frame_id = "can0"  # a writer that names the interface in every frame, as ros2_socketcan does
    payload = msgs.encode(msgs.can_frame_array(13.0, "can0", [f]), msgs.CAN_FRAME_ARRAY)
    assert wire._decode_fast(payload) is None
    stamp, channel, (got,) = wire.decode(payload)
    assert (stamp, channel, got.arbitration_id, got.data, got.dlc) == (13.0, "can0", 0x29, b"\x01\x02\x03", 3)


@pytest.mark.parametrize("payload", [b"", b"\x00\x01\x00\x00", b"garbage that is not CDR at all",
                                     wire.encode(1.0, "vcan0", [wire.WireFrame(1.0, 9, b"", 0)])[:-5]])
def test_garbage_is_refused_with_an_exception_not_misread(payload):
    with pytest.raises(Exception):  # noqa: B017 - rosbags raises its own errors; any exception is a refusal
        wire.decode(payload)


def test_a_dlc_beyond_8_is_refused():
    f = msgs.can_frame(1.0, 9, bytes(8), dlc=9)
    with pytest.raises(ValueError, match="dlc 9"):
        wire.decode(msgs.encode(msgs.can_frame_array(1.0, "vcan0", [f]), msgs.CAN_FRAME_ARRAY))
