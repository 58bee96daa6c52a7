"""The whole stack over SocketCAN vcan0, every component its own process, the way it runs on a robot:
`trundle run --no-emulator --can-interface socketcan --can-channel vcan0` against controllers it did not start (an
emulator on vcan0, standing in for the ODrive pair), after the CAN preflight, to a goal. The emulator is on a Zenoh
endpoint of its own, as a robot's controllers are on no Zenoh at all; the test reads its ground truth there."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.support.procs import free_port
from tests.support.stack_run import assert_at, ground_truth_on
from tests.vcan.conftest import ON_VCAN0, ROOT, START_TIMEOUT, Procs, settings

GOAL = (0.6, 0.3, 0.5)

pytestmark = pytest.mark.timeout(600)


@pytest.mark.realtime
def test_the_stack_reaches_a_goal_over_vcan0(tmp_path, procs: Procs):
    emu_endpoint = f"tcp/127.0.0.1:{free_port()}"
    with ground_truth_on(emu_endpoint) as truth:
        procs.start("emu", endpoint=emu_endpoint).wait_for("emu ready", START_TIMEOUT)
        run = subprocess.run(
            [sys.executable, "-m", "trundle", "run", "--no-emulator", *ON_VCAN0, "--zenoh", procs.endpoint,
             "--viewer", "off", "--ready-timeout", "180", "--out-dir", str(tmp_path),
             "--goal", ",".join(map(str, GOAL)), *settings()],
            cwd=ROOT, capture_output=True, text=True, timeout=540)
        final = truth()
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-6000:]
    assert "preflight: ready to arm" in run.stderr
    summary = json.loads(next(tmp_path.iterdir()).joinpath("summary.json").read_text())
    assert summary["reached"]
    assert summary["message_counts"]["/robot/odom"] > 0 and summary["message_counts"]["/robot/can/rx"] > 0  # recorded
    assert_at(final, GOAL)
