"""ODrive CAN Simple: arbitration ids, enums, and encode/decode through the DBC (cantools).

Pure: works on (arbitration_id, payload bytes), the id being (node_id << 5) | cmd_id. Byte-aligned messages are also
compiled to a `struct` format, which gives the same bytes and errors as cantools.
Details: docs/can-bridge.md#protocol
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from functools import cache, lru_cache
from importlib import resources
from typing import Any

import cantools

NODE_SHIFT = 5
CMD_MASK = 0x1F
MAX_NODE_ID = 0x3F
F32_PACKABLE = 3.4e38  # the compiled form packs a float signal up to this magnitude; beyond, cantools judges


class Cmd(enum.IntEnum):
    HEARTBEAT = 0x001
    ESTOP = 0x002
    SET_AXIS_STATE = 0x007
    GET_ENCODER_ESTIMATES = 0x009
    GET_ENCODER_COUNT = 0x00A
    SET_CONTROLLER_MODE = 0x00B
    SET_INPUT_VEL = 0x00D
    SET_LIMITS = 0x00F
    REBOOT = 0x016
    GET_BUS_VOLTAGE_CURRENT = 0x017
    CLEAR_ERRORS = 0x018


class AxisState(enum.IntEnum):
    UNDEFINED = 0
    IDLE = 1
    CLOSED_LOOP_CONTROL = 8


class AxisError(enum.IntFlag):
    NONE = 0
    INVALID_STATE = 0x1
    WATCHDOG_TIMER_EXPIRED = 0x800
    ESTOP_REQUESTED = 0x4000


class ControlMode(enum.IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2


class ProtocolError(ValueError):
    """A frame that is not a valid CAN Simple message of our subset."""


@dataclass(frozen=True)
class Decoded:
    node_id: int
    cmd: Cmd
    signals: dict[str, Any]
    is_rtr: bool = False


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    text = resources.files("trundle.odrive").joinpath("odrive_can_simple.dbc").read_text()
    return cantools.database.load_string(text, database_format="dbc")


@cache
def signal_bytes(cmd: Cmd) -> int:
    """Bytes a frame of `cmd` must carry to hold all of its signals (little-endian, as every CAN Simple signal)."""
    msg = database().get_message_by_frame_id(int(cmd))
    return max(((s.start + s.length + 7) // 8 for s in msg.signals), default=0)


@dataclass(frozen=True)
class Layout:
    """A message compiled to a `struct` format (see the module docstring)."""

    codec: struct.Struct
    length: int  # DBC length [bytes]
    names: tuple[str, ...]  # signals in payload order
    int_ranges: tuple[tuple[int, int] | None, ...]  # (min, max) of an integer signal; None for a float


_INT_FORMATS = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i",
                (64, False): "Q", (64, True): "q"}
_FLOAT_FORMATS = {32: "f", 64: "d"}


@cache
def layout(cmd: Cmd) -> Layout | None:
    """The compiled form of `cmd`'s message, or None when a signal is not a whole byte-aligned field."""
    msg = database().get_message_by_frame_id(int(cmd))
    if msg.is_multiplexed() or not msg.signals:
        return None
    fmt, at, names, ranges = "<", 0, [], []
    for sig in sorted(msg.signals, key=lambda x: x.start):
        code = _FLOAT_FORMATS.get(sig.length) if sig.is_float else _INT_FORMATS.get((sig.length, sig.is_signed))
        if (code is None or sig.byte_order != "little_endian" or sig.start % 8 or sig.start < at
                or sig.scale != 1 or sig.offset != 0):
            return None
        fmt += "x" * ((sig.start - at) // 8) + code
        at = sig.start + sig.length
        names.append(sig.name)
        if sig.is_float:
            ranges.append(None)
        else:
            low, high = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (
                0, (1 << sig.length) - 1)
            ranges.append((max(low, int(sig.minimum)) if sig.minimum is not None else low,
                           min(high, int(sig.maximum)) if sig.maximum is not None else high))
    if at > msg.length * 8:
        return None
    fmt += "x" * (msg.length - at // 8)
    return Layout(struct.Struct(fmt), msg.length, tuple(names), tuple(ranges))


def _pack(lay: Layout, signals: dict[str, Any]) -> bytes | None:
    """The payload by `struct`, or None when cantools must judge (a missing signal, a value it may refuse)."""
    if len(signals) != len(lay.names):
        return None
    values = []
    for name, bounds in zip(lay.names, lay.int_ranges, strict=True):
        v = signals.get(name)
        if bounds is None:
            if type(v) is not float or not math.isfinite(v) or abs(v) > F32_PACKABLE:  # inf, NaN, beyond f32: cantools
                return None
        elif type(v) is not int or not bounds[0] <= v <= bounds[1]:
            return None
        values.append(v)
    return lay.codec.pack(*values)


def arbitration_id(node_id: int, cmd: Cmd) -> int:
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ProtocolError(f"node id {node_id} out of range 0..{MAX_NODE_ID}")
    return (node_id << NODE_SHIFT) | int(cmd)


def split_id(arb_id: int) -> tuple[int, int]:
    return arb_id >> NODE_SHIFT, arb_id & CMD_MASK


def encode(node_id: int, cmd: Cmd, **signals: Any) -> tuple[int, bytes]:
    """(arbitration id, payload) for `cmd` to/from `node_id`, signal values in DBC units."""
    arb = arbitration_id(node_id, cmd)
    lay = layout(cmd)
    if lay is not None and (payload := _pack(lay, signals)) is not None:
        return arb, payload
    msg = database().get_message_by_frame_id(int(cmd))
    return arb, bytes(msg.encode(signals, scaling=True, strict=True))


def decode(arb_id: int, data: bytes, is_rtr: bool = False, is_extended: bool = False) -> Decoded:
    """Decode one frame; raises ProtocolError (never anything else) for frames outside the protocol."""
    if is_extended or arb_id > 0x7FF:
        raise ProtocolError(f"extended id 0x{arb_id:X}: CAN Simple uses 11-bit ids")
    node_id, cmd_id = split_id(arb_id)
    try:
        cmd = Cmd(cmd_id)
    except ValueError:
        raise ProtocolError(f"unknown cmd_id 0x{cmd_id:03X} from node {node_id}") from None
    if is_rtr:
        return Decoded(node_id, cmd, {}, is_rtr=True)
    need = signal_bytes(cmd)
    lay = layout(cmd)
    if lay is not None and len(data) >= need:
        payload = bytes(data[: lay.length]).ljust(lay.length, b"\x00")
        return Decoded(node_id, cmd, dict(zip(lay.names, lay.codec.unpack(payload), strict=True)))
    msg = database().get_message_by_frame_id(cmd_id)
    if len(data) < need:
        raise ProtocolError(f"{msg.name} from node {node_id}: {len(data)} bytes, its signals need {need}")
    try:
        # zero-padded to the DBC length: ODrive firmware reads its signals whatever the DLC, so a Set_Axis_State
        # sent as `007#08000000` (4 bytes) works on a real axis, and must here
        payload = bytes(data[: msg.length]).ljust(msg.length, b"\x00")
        signals = msg.decode(payload, decode_choices=False, scaling=True)
    except Exception as exc:
        raise ProtocolError(f"{msg.name} from node {node_id}: {exc}") from None
    return Decoded(node_id, cmd, dict(signals))


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# ---- status in words: heartbeats as the preflight, the watchdog proof and the bridge log them ----------------------

FLAGS = ("Motor_Error_Flag", "Encoder_Error_Flag", "Controller_Error_Flag")  # the Heartbeat's error flag signals
RATE_TOLERANCE = 0.2  # a controller's message rate within +-20 % of the configured one passes the preflight


def state_name(state: int | None) -> str:
    if state is None:
        return "no heartbeat"
    try:
        return AxisState(state).name
    except ValueError:
        return f"state {state}"


def error_names(error: int, sep: str = " | ") -> str:
    """The AxisError flags set in `error` by name (unknown bits in hex), or "no error"."""
    if not error:
        return "no error"
    names = [e.name for e in AxisError if e and error & e and e.name]
    unknown = error & ~sum(int(e) for e in AxisError)
    return sep.join(names + ([f"0x{unknown:X}"] if unknown else []))
