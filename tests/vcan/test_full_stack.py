"""The whole stack over SocketCAN vcan0, every component its own process, the way it runs on a robot:
`trundle run --no-emulator --can-interface socketcan --can-channel vcan0` against controllers it did not start (an
emulator on vcan0, standing in for the ODrive pair), after the CAN preflight, to a goal. The emulator is on a Zenoh
endpoint of its own, as a robot's controllers are on no Zenoh at all; the test reads its ground truth there."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading

import pytest

from tests.test_e2e import free_port
from tests.vcan.conftest import ON_VCAN0, ROOT, START_TIMEOUT, Procs, settings
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.transport import open_session

GOAL = (0.6, 0.3, 0.5)

pytestmark = pytest.mark.timeout(600)


def test_the_stack_reaches_a_goal_over_vcan0(tmp_path, procs: Procs):
    emu_endpoint = f"tcp/127.0.0.1:{free_port()}"
    truth_session = open_session(ZenohConfig(endpoint=emu_endpoint))
    last_truth: list = []
    lock = threading.Lock()

    def on_truth(sample) -> None:
        with lock:
            last_truth[:] = [msgs.decode(sample.payload.to_bytes(), msgs.ODOMETRY)]

    sub = truth_session.declare_subscriber(topics.sim_key(topics.GROUND_TRUTH), on_truth)
    try:
        procs.start("emu", endpoint=emu_endpoint).wait_for("firmware_emu ready", START_TIMEOUT)
        run = subprocess.run(
            [sys.executable, "-m", "trundle", "run", "--no-emulator", *ON_VCAN0, "--zenoh", procs.endpoint,
             "--viewer", "off", "--ready-timeout", "180", "--out-dir", str(tmp_path),
             "--goal", ",".join(map(str, GOAL)), *settings()],
            cwd=ROOT, capture_output=True, text=True, timeout=540)
        with lock:
            truth = last_truth[0] if last_truth else None
    finally:
        sub.undeclare()
        truth_session.close()
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-6000:]
    assert "preflight: ready to arm" in run.stderr
    summary = json.loads(next(tmp_path.iterdir()).joinpath("summary.json").read_text())
    assert summary["reached"]
    assert truth is not None, "no ground truth from the emulator"
    x, y, theta = msgs.pose_xytheta(truth.pose.pose)
    assert math.hypot(x - GOAL[0], y - GOAL[1]) < 0.05 and abs(math.remainder(theta - GOAL[2], math.tau)) < 0.1
    assert summary["message_counts"]["/robot/odom"] > 0 and summary["message_counts"]["/robot/can/rx"] > 0
