"""The vcan suite: the emulator, the bridge, can-utils and the whole stack on SocketCAN vcan0, each its own process.

These tests need a kernel with vcan and vcan0/vcan1 up: natively (a laptop after `sudo modprobe vcan`) or inside the
VM of tools.vcan_vm, which tests/test_vcan.py starts from `make test` (`make test-vcan` runs this directory alone,
natively or in the VM, whichever this host can). Elsewhere every test here is skipped, saying so.

Rates are lowered for the whole suite (VCAN_RATES) so that a software-emulated VM, where Python runs about 12x
slower, keeps them; timeouts allow for its slow process start (about 10 s for `import can, zenoh, numpy`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.test_e2e import free_port
from tests.test_firmware_node import Lines
from tools.vcan_vm import native_vcan_problem
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.transport import open_session

ROOT = Path(__file__).resolve().parents[2]
PROBLEM = native_vcan_problem()
IN_VM = os.environ.get("TRUNDLE_VCAN_VM") == "1"
START_TIMEOUT = 90.0  # [s] for a process to come up in the VM
# A tenth of the default rates: the whole stack (six processes on the VM's two emulated CPUs) keeps these, with
# about 70 frames/s on the bus. At 20 Hz encoder frames it sometimes did not: the bridge's backlog grew to 30 s.
# Even so the VM is saturated while the stack's processes start (each `import` costs 5-15 s of CPU there) and at
# times after (1.9-2.0 of the 2 emulated CPUs busy; a frame costs the bridge about 1 ms there): the bridge fell 4-30 s
# behind the bus and acted on old heartbeats (bring-up timed out with both axes "IDLE") and counts (control refused
# odometry 25 s old). bridge.max_frame_lag = 0.3 s (3 encoder periods) lets it shed superseded frames and catch up in
# one drain (bridge.backlog). What remains is 0.1-1.2 s from encoder sample to wheel command. The chapter's posture
# gains give a heading loop gain of k2 + k1 (1 + k3) = 6.5 1/s, stable only below pi/2 / 6.5 = 0.24 s of delay; at half
# of them (2.5 1/s: 0.63 s) the heading still spun at +-2 rad/s around the goal when the delay reached 0.5-1 s. A
# quarter of them (1.06 1/s: up to about 1.5 s) is what this VM needs; the goal tolerance is what 10 Hz odometry
# resolves.
ENCODER_PERIOD = 0.1  # [s] 10 Hz encoder frames per axis
HEARTBEAT_PERIOD = 0.2
WATCHDOG_TIMEOUT = 1.0
COMMAND_TIMEOUT = 0.5
VCAN_RATES = [
    "emulator.rate_hz=100", "emulator.ground_truth_rate_hz=10", f"odrive.encoder_period={ENCODER_PERIOD}",
    f"odrive.heartbeat_period={HEARTBEAT_PERIOD}", f"odrive.watchdog_timeout={WATCHDOG_TIMEOUT}",
    "bridge.command_rate_hz=10", f"bridge.command_timeout={COMMAND_TIMEOUT}", "bridge.startup_timeout=30",
    "bridge.bus_silence_timeout=1.5", "bridge.pair_window=0.02", "bridge.max_frame_lag=0.3",
    "localization.rate_hz=10", "control.rate_hz=10",
    "planning.reference_rate_hz=10", "scenario.timeout=120", "realtime.priority=0",
    "control.params.posture.k1=0.25", "control.params.posture.k2=0.625", "control.params.posture.k3=0.75",
    "control.goal_tolerance=0.02", "control.heading_tolerance=0.035", "control.max_odometry_age=2.0",
]
ON_VCAN0 = ["--can-interface", "socketcan", "--can-channel", "vcan0"]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if PROBLEM is None:
        return
    skip = pytest.mark.skip(reason=f"needs vcan0/vcan1: {PROBLEM}. tests/test_vcan.py runs this suite in a VM "
                                   "(tools.vcan_vm); `make test-vcan` runs it alone")
    for item in items:
        if Path(str(item.fspath)).parent == Path(__file__).parent:
            item.add_marker(skip)


def settings(*extra: str) -> list[str]:
    out = []
    for s in [*VCAN_RATES, *extra]:
        out += ["--set", s]
    return out


class Procs:
    """trundle processes of one test on one private Zenoh endpoint; all stopped (then killed) at the end."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.lines: dict[str, Lines] = {}

    def start(self, name: str, *args: str, endpoint: str | None = None) -> Lines:
        cmd = [sys.executable, "-m", "trundle", name, "--zenoh", endpoint or self.endpoint, *ON_VCAN0, *settings(),
               *args]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        self.procs[name], self.lines[name] = proc, Lines(proc)
        return self.lines[name]

    def kill(self, name: str) -> None:
        proc = self.procs[name]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)

    def stop(self) -> None:
        for proc in reversed(list(self.procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def session(endpoint: str) -> Iterator[Any]:
    """A Zenoh session that listens on the test's endpoint (the processes connect to it)."""
    s = open_session(ZenohConfig(endpoint=endpoint))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def procs(endpoint: str) -> Iterator[Procs]:
    p = Procs(endpoint)
    try:
        yield p
    finally:
        p.stop()


class Latest:
    """Every decoded message of one robot topic, with its arrival time, for polling with a timeout."""

    def __init__(self, session: Any, topic: topics.Topic) -> None:
        self.items: list[tuple[float, Any]] = []
        self._lock = threading.Lock()

        def on_sample(sample: Any) -> None:
            msg = msgs.decode(sample.payload.to_bytes(), topic.type)
            with self._lock:
                self.items.append((time.monotonic(), msg))

        self._sub = session.declare_subscriber(topics.robot_key("robot", topic), on_sample)

    def since(self, t: float) -> list[Any]:
        with self._lock:
            return [m for at, m in self.items if at >= t]

    def wait(self, pred: Callable[[Any], bool], timeout: float, what: str) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                found = next((m for _at, m in reversed(self.items) if pred(m)), None)
            if found is not None:
                return found
            time.sleep(0.05)  # polling a list the subscriber fills
        raise AssertionError(f"no {what} within {timeout:g} s (got {len(self.items)} messages)")


def ip_link(channel: str, state: str) -> None:
    subprocess.run(["ip", "link", "set", channel, state], check=True, timeout=30)


@contextlib.contextmanager
def link_restored(channel: str) -> Iterator[None]:
    try:
        yield
    finally:
        subprocess.run(["ip", "link", "set", channel, "up"], timeout=30)
