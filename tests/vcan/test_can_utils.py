"""can-utils as an independent peer on vcan0: candump sees the emulator's heartbeat and encoder frames at their
nominal rates, decodable with the DBC (cantools, not trundle's protocol module); frames built by hand from the byte
layout and sent with cansend arm an axis and turn its wheel at the commanded speed; canplayer replays a candump log
the bridge's frame log wrote."""

from __future__ import annotations

import re
import struct
import subprocess
import time
from collections import Counter
from pathlib import Path

import can
import cantools
import pytest

from bridge.frame_log import FrameLog
from tests.vcan.conftest import ENCODER_PERIOD, HEARTBEAT_PERIOD, START_TIMEOUT, Procs

pytestmark = pytest.mark.timeout(300)
DBC = Path(__file__).resolve().parents[2] / "trundle" / "odrive" / "odrive_can_simple.dbc"
LINE = re.compile(r"^\((\d+\.\d+)\) (\w+) ([0-9A-F]{3})#([0-9A-F]*)$")


def candump(seconds: float, channel: str = "vcan0") -> list[tuple[float, int, bytes]]:
    """(timestamp, arbitration id, data) of every frame candump prints in `seconds`."""
    proc = subprocess.Popen(["candump", "-L", channel], stdout=subprocess.PIPE, text=True)
    time.sleep(seconds)  # the capture window
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    frames = []
    for line in out.splitlines():
        m = LINE.match(line.strip())
        if m:
            frames.append((float(m[1]), int(m[3], 16), bytes.fromhex(m[4])))
    return frames


def test_candump_sees_heartbeats_and_encoder_frames_at_their_rates_and_the_dbc_decodes_them(procs: Procs):
    procs.start("emu").wait_for("emu ready", START_TIMEOUT)
    frames = candump(4.0)
    db = cantools.database.load_file(str(DBC))
    span = frames[-1][0] - frames[0][0]
    counts = Counter((arb >> 5, arb & 0x1F) for _t, arb, _d in frames)
    for node in (0, 1):
        assert counts[(node, 0x01)] / span == pytest.approx(1 / HEARTBEAT_PERIOD, rel=0.25), counts
        assert counts[(node, 0x09)] / span == pytest.approx(1 / ENCODER_PERIOD, rel=0.25), counts
    heartbeat = next(d for _t, arb, d in frames if arb == 0x001)
    decoded = db.decode_message(0x01, heartbeat)
    assert decoded["Axis_State"] in (1, "IDLE") and decoded["Axis_Error"] in (0, "NONE")  # powered up, idle
    estimate = next(d for _t, arb, d in frames if arb == 0x029)  # node 1, Get_Encoder_Estimates
    assert set(db.decode_message(0x09, estimate)) == {"Pos_Estimate", "Vel_Estimate"}


def test_cansend_by_hand_arms_an_axis_and_turns_its_wheel_at_the_commanded_speed(procs: Procs):
    procs.start("emu").wait_for("emu ready", START_TIMEOUT)
    node, turns_s = 0, 2.0
    set_axis_state = f"{(node << 5) | 0x07:03X}#{struct.pack('<I', 8).hex().upper()}"  # CLOSED_LOOP_CONTROL
    set_input_vel = f"{(node << 5) | 0x0D:03X}#{struct.pack('<ff', turns_s, 0.0).hex().upper()}"
    assert set_axis_state == "007#08000000" and set_input_vel == "00D#0000004000000000"  # the byte layout itself
    db = cantools.database.load_file(str(DBC))
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        # the speed first, then arm: the axis runs at it at once, and the feeding below keeps its watchdog happy
        subprocess.run(["cansend", "vcan0", set_input_vel], check=True, timeout=30)
        subprocess.run(["cansend", "vcan0", set_axis_state], check=True, timeout=30)
        velocities: list[float] = []
        states: list[tuple[int, int]] = []
        start = time.monotonic()
        while time.monotonic() - start < 6.0:  # feed the watchdog as a host would, and watch the estimates
            subprocess.run(["cansend", "vcan0", set_input_vel], check=True, timeout=30)
            end = time.monotonic() + 0.1
            while (left := end - time.monotonic()) > 0:
                frame = bus.recv(timeout=left)
                if frame is not None and frame.arbitration_id == (node << 5) | 0x09:
                    velocities.append(db.decode_message(0x09, bytes(frame.data))["Vel_Estimate"])
                elif frame is not None and frame.arbitration_id == (node << 5) | 0x01:
                    hb = db.decode_message(0x01, bytes(frame.data), decode_choices=False)
                    states.append((hb["Axis_State"], hb["Axis_Error"]))
    assert states and states[-1] == (8, 0), f"node 0 (state, error) over the run: {states}"
    assert velocities, "no encoder estimates from node 0"
    settled = velocities[len(velocities) // 2:]
    assert sum(settled) / len(settled) == pytest.approx(turns_s, rel=0.02)


def test_canplayer_replays_a_candump_log_written_by_the_frame_log(tmp_path):
    path = tmp_path / "can.log"
    log = FrameLog(path, "vcan0")
    sent = [(0x001 + 0x20 * (i % 2), bytes([i, 0, 0, 0, 8, 0, 0, 0])) for i in range(20)]
    for i, (arb, data) in enumerate(sent):
        log.write(can.Message(timestamp=1000.0 + 0.01 * i, arbitration_id=arb, data=data, is_extended_id=False),
                  rx=True)
    log.close()
    with can.Bus(interface="socketcan", channel="vcan1") as bus:
        subprocess.run(["canplayer", "-I", str(path), "vcan1=vcan0"], check=True, timeout=60)
        got = []
        while (frame := bus.recv(timeout=2.0)) is not None and len(got) < len(sent):
            got.append((frame.arbitration_id, bytes(frame.data)))
    assert got == sent
