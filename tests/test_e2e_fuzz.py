"""Garbage into the running stack, on the default bus: random CAN frames into the bridge and the emulator, and random,
truncated and oversized payloads on every key the stack subscribes to.

No process dies, every rejection is counted, and the wheels never turn faster than the motor controllers' own bound.
Details: docs/testing.md#test_e2e_fuzz
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import can
import numpy as np
import pytest

from firmware_emu.axis import MAX_ABS_INPUT_VEL
from tests.support.stack_run import running
from trundle import msgs, topics
from trundle.canbus import send_frames
from trundle.config import Config

pytestmark = pytest.mark.e2e
CFG = Config()
FRAMES = 100_000
PAYLOADS = 10_000
FUZZED_KEYS = [topics.robot_key("robot", t) for t in (topics.WHEEL_CMD, topics.WHEEL_TICKS, topics.ODOM,
                                                      topics.GOAL_POSE, topics.REFERENCE_PATH, topics.PLANNED_GOAL,
                                                      topics.TRAJECTORY)]


def random_frames(rng: np.random.Generator, n: int) -> list[can.Message]:
    out = []
    for _ in range(n):
        own = rng.random() < 0.5  # half addressed to the robot's nodes (0 and 1), every command id
        arb = int(rng.integers(0, 0x40)) if own else int(rng.integers(0, 0x800))
        kind = rng.random()
        dlc = int(rng.integers(0, 9))
        out.append(can.Message(arbitration_id=arb, is_extended_id=False, is_remote_frame=kind < 0.05,
                               is_error_frame=0.05 <= kind < 0.08, dlc=dlc,
                               data=b"" if kind < 0.05 else rng.bytes(dlc)))
    return out


def random_payloads(rng: np.random.Generator, n: int) -> list[bytes]:
    good = msgs.encode(msgs.odometry(time.time(), "odom", "base_link", 1.0, 2.0, 0.3, 0.1, 0.2), msgs.ODOMETRY)
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            out.append(rng.bytes(int(rng.integers(0, 200))))  # noise
        elif kind == 1:
            out.append(good[:int(rng.integers(0, len(good)))])  # truncated, a valid header first
        elif kind == 2:
            out.append(b"\x00\x01\x00\x00" + rng.bytes(int(rng.integers(0, 2000))))  # CDR header, noise body
        else:
            out.append(good + rng.bytes(int(rng.integers(1, 70_000))))  # oversized
    return out


def shortfalls(seen: dict[str, dict[str, str]]) -> list[str]:
    """What the diagnostics `seen` do not show yet of the rejections the fuzz must have caused (empty: all of it).
    Polled until empty, then asserted."""
    def n(name: str, *keys: str) -> int:
        return sum(int(seen.get(name, {}).get(key, 0)) for key in keys)

    wanted = [("bridge", ("other_frames",), 10_000), ("bridge", ("error_frames",), 1000),
              ("bridge", ("bad_frame", "rtr_frames"), 0),
              ("emu", ("rx_frames",), FRAMES * 0.9), ("emu", ("ignored_other_node",), 10_000),
              ("emu", ("bad_frames", "error_frames"), 1000),
              # each counted the garbage on the keys it subscribes to
              *((name, ("bad_payload",), 100) for name in ("bridge", "localization", "control", "planning"))]
    return [f"{name} {'+'.join(keys)} = {n(name, *keys)}, not > {least:g}" for name, keys, least in wanted
            if not n(name, *keys) > least]


def test_random_frames_and_payloads_crash_nothing_are_counted_and_nothing_runs_away(tmp_path):
    rng = np.random.default_rng(20261218)
    # the run lasts until the test stops it (run.finish): a fresh clone at 14 % steal began the injection after
    # the goal was reached and the launcher had ended the run, and every frame went to no one
    with running(tmp_path, "scenario.timeout=600", "scenario.settle_time=600") as run:
        diags: dict[str, dict[str, str]] = {}
        lock = threading.Lock()

        def on_diag(sample: Any) -> None:
            m = msgs.decode(sample.payload.to_bytes(), msgs.DIAGNOSTIC_ARRAY)
            with lock:
                for st in m.status:
                    diags[st.name] = msgs.diagnostic_values(st)

        sub = run.session.declare_subscriber(topics.robot_key("robot", topics.DIAGNOSTICS), on_diag)
        bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=run.endpoint)
        try:
            deadline = time.monotonic() + 30
            while not bus.has_receivers:  # frames sent before the mesh knows the bus's subscribers reach no one
                assert time.monotonic() < deadline, "nobody subscribes to the virtual bus"
                time.sleep(0.01)  # polling Zenoh's matching status
            frames = random_frames(rng, FRAMES)
            for i in range(0, FRAMES, 200):  # one virtual-bus message per 200 frames, ~10,000 frames a second
                send_frames(bus, frames[i:i + 200])
                time.sleep(0.02)  # paces the injection near a saturated 1 Mbit/s bus; not a synchronisation
            payloads = random_payloads(rng, PAYLOADS)
            for i, payload in enumerate(payloads):
                run.session.put(FUZZED_KEYS[i % len(FUZZED_KEYS)], payload)
                if i % 100 == 99:
                    time.sleep(0.01)  # paces the injection; not a synchronisation
        finally:
            bus.shutdown()

        def counted() -> dict[str, dict[str, str]]:
            with lock:
                return {name: dict(values) for name, values in diags.items()}

        # the 1 Hz diagnostics bring the counters in; each process drains its backlog first on a loaded machine
        deadline, seen = time.monotonic() + 60, counted()
        while shortfalls(seen) and time.monotonic() < deadline:
            time.sleep(0.2)  # polling the diagnostics the subscriber fills
            seen = counted()
        sub.undeclare()
        code, output, summary = run.finish(stop=True)  # the counters are in: no need to wait for scenario.timeout
    assert summary["restarts"] == {}, output[-4000:]  # no process died
    assert "Traceback" not in output
    assert shortfalls(seen) == []
    bridge, emu = seen["bridge"], seen["emu"]
    bad = {name: int(values.get("bad_payload", 0)) for name, values in seen.items()}
    with run.lock:
        wheel_bound = MAX_ABS_INPUT_VEL * 2 * math.pi / CFG.robot.gear_ratio * CFG.robot.wheel_radius  # [m/s]
        peak = max(abs(v) for _at, _x, v, _w in run.truth)
    assert peak <= wheel_bound, peak
    print(f"FIGURES fuzz: bad payloads counted {bad}; bridge other/error/rtr frames {bridge.get('other_frames')}/"
          f"{bridge.get('error_frames')}/{bridge.get('rtr_frames')}; emulator bad/ignored {emu.get('bad_frames')}/"
          f"{emu.get('ignored_other_node')}; peak ground-truth speed {peak:.2f} m/s; exit {code}")
