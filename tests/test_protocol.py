"""ODrive CAN Simple through the DBC: byte layout checked against `struct` and the spec notes, not against itself."""

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd, ProtocolError


def test_arbitration_id_is_node_shifted_by_5():
    assert protocol.arbitration_id(0, Cmd.HEARTBEAT) == 0x001
    assert protocol.arbitration_id(1, Cmd.SET_INPUT_VEL) == (1 << 5) | 0x00D == 0x02D
    assert protocol.split_id(0x02D) == (1, 0x00D)
    with pytest.raises(ProtocolError):
        protocol.arbitration_id(64, Cmd.HEARTBEAT)


def test_set_input_vel_layout():
    arb, data = protocol.encode(1, Cmd.SET_INPUT_VEL, Input_Vel=-3.25, Input_Torque_FF=0.5)
    assert arb == 0x02D
    assert data == struct.pack("<ff", -3.25, 0.5)


def test_heartbeat_layout():
    arb, data = protocol.encode(0, Cmd.HEARTBEAT, Axis_Error=0x4800, Axis_State=8, Motor_Error_Flag=1,
                                Encoder_Error_Flag=0, Controller_Error_Flag=1, Trajectory_Done_Flag=1)
    assert arb == 0x001
    assert struct.unpack_from("<I", data, 0)[0] == 0x4800  # bytes 0-3
    assert data[4] == 8  # byte 4
    assert data[5] == 0x01  # bit 40
    assert data[6] == 0x00  # bit 48
    assert data[7] == 0x81  # bits 56 and 63


def test_heartbeat_decodes_from_struct_bytes():
    raw = struct.pack("<IB", int(AxisError.WATCHDOG_TIMER_EXPIRED), int(AxisState.IDLE)) + b"\x00\x00\x00"
    d = protocol.decode(0x021, raw)
    assert (d.node_id, d.cmd) == (1, Cmd.HEARTBEAT)
    assert d.signals["Axis_Error"] == 0x800
    assert d.signals["Axis_State"] == 1


def test_encoder_messages_layout():
    raw = struct.pack("<ff", 12.5, -0.75)
    d = protocol.decode(0x009, raw)
    assert d.signals == {"Pos_Estimate": 12.5, "Vel_Estimate": -0.75}
    arb, data = protocol.encode(1, Cmd.GET_ENCODER_COUNT, Shadow_Count=-123456, Count_In_CPR=4567)
    assert arb == 0x02A and data == struct.pack("<ii", -123456, 4567)


def test_set_axis_state_and_controller_mode_layout():
    assert protocol.encode(0, Cmd.SET_AXIS_STATE, Axis_Requested_State=8)[1] == struct.pack("<I", 8) + bytes(4)
    assert protocol.encode(0, Cmd.SET_CONTROLLER_MODE, Control_Mode=2, Input_Mode=2)[1] == struct.pack("<II", 2, 2)
    assert protocol.encode(0, Cmd.SET_LIMITS, Velocity_Limit=20.0, Current_Limit=5.0)[1] == struct.pack("<ff", 20, 5)


@pytest.mark.parametrize("cmd", [Cmd.ESTOP, Cmd.CLEAR_ERRORS, Cmd.REBOOT])
def test_empty_commands(cmd):
    arb, data = protocol.encode(1, cmd)
    assert arb == (1 << 5) | cmd and data == b""


def test_rtr_request_decodes_without_payload():
    d = protocol.decode(0x029, b"", is_rtr=True)
    assert d.is_rtr and d.cmd == Cmd.GET_ENCODER_ESTIMATES and d.node_id == 1


@pytest.mark.parametrize("arb, data, extended", [
    (0x003, bytes(8), False),  # unknown cmd id
    (0x009, bytes(3), False),  # too short
    (0x1FFFFFFF, bytes(8), True),  # extended id
])
def test_malformed_frames_raise_protocol_error_only(arb, data, extended):
    with pytest.raises(ProtocolError):
        protocol.decode(arb, data, is_extended=extended)


def test_a_short_frame_holding_all_signals_decodes_zero_padded_as_odrive_firmware_reads_it():
    d = protocol.decode(0x007, bytes.fromhex("08000000"))  # Set_Axis_State, DLC 4: how cansend users write it
    assert d.cmd == Cmd.SET_AXIS_STATE and d.signals["Axis_Requested_State"] == 8
    with pytest.raises(ProtocolError, match="its signals need 4"):
        protocol.decode(0x007, bytes.fromhex("080000"))
    assert protocol.signal_bytes(Cmd.SET_INPUT_VEL) == 8 and protocol.signal_bytes(Cmd.HEARTBEAT) == 8


def test_nan_passes_through_decode_for_the_caller_to_reject():
    d = protocol.decode(0x00D, struct.pack("<ff", math.nan, 0.0))
    assert math.isnan(d.signals["Input_Vel"])


# ---- the compiled (struct) form against cantools, the reference it is derived from ------------------------------

COMPILED = [c for c in Cmd if protocol.layout(c) is not None]


def test_every_cyclic_message_but_the_heartbeat_is_compiled():
    assert set(COMPILED) == {Cmd.SET_AXIS_STATE, Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_ENCODER_COUNT,
                             Cmd.SET_CONTROLLER_MODE, Cmd.SET_INPUT_VEL, Cmd.SET_LIMITS, Cmd.GET_BUS_VOLTAGE_CURRENT}
    assert protocol.layout(Cmd.HEARTBEAT) is None  # 1-bit flags: cantools packs it


def _cantools_encode(cmd, signals):
    msg = protocol.database().get_message_by_frame_id(int(cmd))
    try:
        return bytes(msg.encode(signals, scaling=True, strict=True))
    except Exception as exc:
        return type(exc)


def _value(sig):
    if sig.is_float:
        return st.floats(allow_nan=True, allow_infinity=True) | st.floats(-4e38, 4e38)
    bits = sig.length
    return st.integers(-(1 << bits), 1 << bits) | st.integers(-(1 << (bits - 1)), (1 << bits) - 1)


@st.composite
def _signals(draw):
    cmd = draw(st.sampled_from(COMPILED))
    msg = protocol.database().get_message_by_frame_id(int(cmd))
    return cmd, {s.name: draw(_value(s)) for s in msg.signals}


@settings(max_examples=400, deadline=None)
@given(_signals())
def test_compiled_encode_gives_cantools_bytes_or_its_error(case):
    cmd, signals = case
    expected = _cantools_encode(cmd, signals)
    try:
        got = protocol.encode(5, cmd, **signals)[1]
    except Exception as exc:
        got = type(exc)
    assert got == expected


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(COMPILED), st.binary(min_size=0, max_size=8))
def test_compiled_decode_gives_cantools_values(cmd, data):
    msg = protocol.database().get_message_by_frame_id(int(cmd))
    try:
        got = protocol.decode(protocol.arbitration_id(2, cmd), data).signals
    except ProtocolError:
        assert len(data) < protocol.signal_bytes(cmd)
        return
    expected = msg.decode(data.ljust(msg.length, b"\x00"), decode_choices=False, scaling=True)
    assert list(got) == list(expected)
    for name, value in expected.items():
        assert type(got[name]) is type(value)
        assert got[name] == value or (math.isnan(value) and math.isnan(got[name]))
