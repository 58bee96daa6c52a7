"""The bridge process reports clearly, and exits non-zero, when the axes do not come up."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support.procs import free_port


def trundle(*args: str) -> list[str]:
    return [sys.executable, "-m", "trundle", *args]


def test_bridge_without_controller_names_the_problem():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run(trundle("bridge", "--zenoh", endpoint, "--set", "bridge.startup_timeout=1.0"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "no heartbeat at all" in proc.stderr
    assert "left_wheel_joint (node 0) did not reach CLOSED_LOOP_CONTROL" in proc.stderr


@pytest.mark.e2e
def test_bridge_names_the_axis_that_does_not_come_up():
    # The emulator has axes 0 and 1; this bridge expects the right wheel on node 5, which never answers.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    emu = subprocess.Popen(trundle("emu", "--zenoh", endpoint), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)
    try:
        proc = subprocess.run(
            trundle("bridge", "--zenoh", endpoint, "--set", "bridge.startup_timeout=3.0",
                    "--set", "robot.right.node_id=5"),
            capture_output=True, text=True, timeout=60)
    finally:
        emu.terminate()
        emu.wait(timeout=10)
    assert proc.returncode == 1
    assert "right_wheel_joint (node 5) did not reach CLOSED_LOOP_CONTROL: UNDEFINED" in proc.stderr
    assert "left_wheel_joint (node 0) did not reach" not in proc.stderr  # the left axis came up
    assert "no heartbeat at all" not in proc.stderr
