"""A saturated CAN bus on the Zenoh virtual bus, for the bridge throughput benchmark.

`python -m bench.canload send ENDPOINT RATE SECONDS`: python-can's per-frame `send`, RATE frames/s for SECONDS, the
traffic of two ODrive axes at a very high encoder rate (Get_Encoder_Estimates and Get_Encoder_Count of nodes 0 and 1,
a closed-loop Heartbeat of each every 100 ms); prints how many it sent.
`python -m bench.canload count ENDPOINT SECONDS`: a bare python-can receiver on the same bus; prints
"received first_s last_s" once the bus has been quiet for a second (or SECONDS passed).
"""

from __future__ import annotations

import sys
import threading
import time

import can

from trundle.odrive import protocol
from trundle.odrive.protocol import AxisState, Cmd


def frames() -> list[can.Message]:
    """One cycle of the traffic: both axes' estimates and counts."""
    out = []
    for node in (0, 1):
        for arb, data in (protocol.encode(node, Cmd.GET_ENCODER_ESTIMATES, Pos_Estimate=1.5, Vel_Estimate=2.5),
                          protocol.encode(node, Cmd.GET_ENCODER_COUNT, Shadow_Count=1234, Count_In_CPR=1234)):
            out.append(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    return out


def heartbeats() -> list[can.Message]:
    return [can.Message(arbitration_id=arb, data=data, is_extended_id=False) for arb, data in (
        protocol.encode(node, Cmd.HEARTBEAT, Axis_Error=0, Axis_State=int(AxisState.CLOSED_LOOP_CONTROL),
                        Motor_Error_Flag=0, Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)
        for node in (0, 1))]


def send(endpoint: str, rate: float, seconds: float) -> int:
    bus = can.Bus(interface="zenoh", channel="vcan0", endpoint=endpoint)
    cycle, beat = frames(), heartbeats()
    pause = threading.Event()
    sent, start = 0, time.monotonic()
    next_beat = start
    try:
        while (elapsed := time.monotonic() - start) < seconds:
            due = int(elapsed * rate) - sent  # frames owed by now
            for i in range(due):
                msg = cycle[(sent + i) % len(cycle)]
                msg.timestamp = time.time()
                bus.send(msg)
            sent += max(due, 0)
            if time.monotonic() >= next_beat:
                next_beat += 0.1
                for msg in beat:
                    bus.send(msg)
            pause.wait(0.001)
    finally:
        time.sleep(0.5)  # the last frames leave before the session closes
        bus.shutdown()
    print(sent, flush=True)
    return 0


def count(endpoint: str, seconds: float) -> int:
    bus = can.Bus(interface="zenoh", channel="vcan0", endpoint=endpoint)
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
