"""A saturated CAN bus on the Zenoh virtual bus, for the bridge throughput benchmark.

`python -m bench.canload send ENDPOINT RATE SECONDS` puts the robot's two axes on a bus other devices fill up to
RATE frames/s; `python -m bench.canload count ENDPOINT SECONDS` counts what a bare python-can receiver gets.
Details: docs/benchmarks.md#canload
"""

from __future__ import annotations

import sys
import threading
import time

import can

from trundle.odrive import protocol
from trundle.odrive.protocol import AxisState, Cmd


def frames(node: int) -> list[can.Message]:
    """One encoder sample of `node`: its estimates and counts."""
    return [can.Message(arbitration_id=arb, data=data, is_extended_id=False) for arb, data in (
        protocol.encode(node, Cmd.GET_ENCODER_ESTIMATES, Pos_Estimate=1.5, Vel_Estimate=2.5),
        protocol.encode(node, Cmd.GET_ENCODER_COUNT, Shadow_Count=1234, Count_In_CPR=1234))]


def heartbeats() -> list[can.Message]:
    return [can.Message(arbitration_id=arb, data=data, is_extended_id=False) for arb, data in (
        protocol.encode(node, Cmd.HEARTBEAT, Axis_Error=0, Axis_State=int(AxisState.CLOSED_LOOP_CONTROL),
                        Motor_Error_Flag=0, Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)
        for node in (0, 1))]


def send(endpoint: str, rate: float, seconds: float) -> int:
    bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=endpoint)
    robot = frames(0) + frames(1)
    others = [m for node in range(2, 10) for m in frames(node)]
    beat = heartbeats()
    pause = threading.Event()
    sent, start = 0, time.monotonic()
    next_sample = next_beat = start
    try:
        while (elapsed := time.monotonic() - start) < seconds:
            now = time.monotonic()
            if now >= next_beat:
                next_beat += 0.1
                for msg in beat:
                    bus.send(msg)
            if now >= next_sample:  # the robot's own encoder frames, every 10 ms
                next_sample += 0.01
                for msg in robot:
                    msg.timestamp = time.time()
                    bus.send(msg)
                sent += len(robot)
            for i in range(int(elapsed * rate) - sent):  # the rest of the bus, up to the rate
                msg = others[(sent + i) % len(others)]
                msg.timestamp = time.time()
                bus.send(msg)
            sent = max(sent, int(elapsed * rate))
            pause.wait(0.001)
    finally:
        time.sleep(0.5)  # the last frames leave before the session closes
        bus.shutdown()
    print(sent, flush=True)
    return 0


def count(endpoint: str, seconds: float) -> int:
    bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=endpoint)
    print("ready", flush=True)
    received, first, last = 0, 0.0, 0.0
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=1.0)
            if msg is None:
                if received:
                    break  # the load is over
                continue
            if msg.arbitration_id & protocol.CMD_MASK == Cmd.HEARTBEAT:
                continue
            last = time.monotonic()
            first = first or last
            received += 1
    finally:
        bus.shutdown()
    print(received, first, last, flush=True)
    return 0


if __name__ == "__main__":
    if sys.argv[1] == "send":
        sys.exit(send(sys.argv[2], float(sys.argv[3]), float(sys.argv[4])))
    sys.exit(count(sys.argv[2], float(sys.argv[3])))
