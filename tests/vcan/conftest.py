"""The vcan suite: the emulator, the bridge, can-utils and the whole stack on SocketCAN vcan0, each its own process.

It needs vcan0/vcan1 up, natively or in the VM of tests.support.vcan_vm, and is skipped elsewhere; its rates are
lowered so a software-emulated VM keeps them, and its `realtime` tests skip where the kernel keeps no real time.
Details: docs/testing.md#vcan_conftest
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

from stack.core.controllers import CONTROLLERS
from tests.support.procs import Lines, free_port
from tests.support.vcan_vm import native_vcan_problem
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.transport import open_session

ROOT = Path(__file__).resolve().parents[2]
PROBLEM = native_vcan_problem()
IN_VM = os.environ.get("TRUNDLE_VCAN_VM") == "1"
# A guest under software emulation (tests.support.vcan_vm says which): no real time, see docs/testing.md#vcan_conftest.
EMULATED = IN_VM and os.environ.get("TRUNDLE_VCAN_VM_ACCEL") == "tcg" and os.environ.get("TRUNDLE_VCAN_REALTIME") != "1"
START_TIMEOUT = 90.0  # [s] for a process to come up in the VM
# Rates: a fifth of the default encoder stream (20 Hz frames per axis, odometry and control at 20 Hz, the emulator's
# physics at 200 Hz), the chapter's posture gains. The VM runs Python about 12x slower than this host, on two
# emulated CPUs. Before the real-time path was made lean (issue 12) the suite needed a tenth of the default rates and
# a quarter of the gains: the bridge fell 4-30 s behind the bus, and the delay from encoder sample to wheel command
# (0.1-1.2 s) left the posture loop (heading loop gain k2 + k1 (1 + k3) = 6.5 1/s with the chapter's gains, stable
# only below pi/2 / 6.5 = 0.24 s of delay) spinning around the goal. Measured now: 20 Hz with the chapter's gains
# passes; 50 Hz does not reach the goal (the VM cannot keep that rate). TRUNDLE_VCAN_RATE_HZ and
# TRUNDLE_VCAN_GAIN_SCALE set both for an experiment. bridge.max_frame_lag = 3 encoder periods lets the bridge shed
# superseded frames while the VM is saturated by the processes starting (each `import` costs 5-15 s of CPU there).
CHAPTER_POSTURE_GAINS = CONTROLLERS["posture"].defaults  # (11.80)-(11.82), the chapter's Fig. 11.20
GAIN_SCALE = float(os.environ.get("TRUNDLE_VCAN_GAIN_SCALE", "1.0"))  # of the chapter's posture gains
RATE_HZ = float(os.environ.get("TRUNDLE_VCAN_RATE_HZ", "20"))  # encoder frames, odometry and control [Hz]
ENCODER_PERIOD = 1.0 / RATE_HZ  # [s] per axis
HEARTBEAT_PERIOD = 0.2
WATCHDOG_TIMEOUT = 1.0
COMMAND_TIMEOUT = 0.5
VCAN_RATES = [
    f"emulator.rate_hz={10 * RATE_HZ:g}", f"emulator.ground_truth_rate_hz={RATE_HZ:g}",
    f"odrive.encoder_period={ENCODER_PERIOD!r}",
    f"odrive.heartbeat_period={HEARTBEAT_PERIOD}", f"odrive.watchdog_timeout={WATCHDOG_TIMEOUT}",
    f"bridge.command_rate_hz={RATE_HZ:g}", f"bridge.command_timeout={COMMAND_TIMEOUT}", "bridge.startup_timeout=30",
    "bridge.bus_silence_timeout=1.5", f"bridge.pair_window={ENCODER_PERIOD / 5!r}",
    f"bridge.max_frame_lag={3 * ENCODER_PERIOD!r}",
    f"localization.rate_hz={RATE_HZ:g}", f"control.rate_hz={RATE_HZ:g}",
    "scenario.timeout=120", "realtime.priority=0",
    *(f"control.params.posture.{k}={v * GAIN_SCALE:g}" for k, v in CHAPTER_POSTURE_GAINS.items()),
    "control.goal_tolerance=0.02", "control.heading_tolerance=0.035", "control.max_odometry_age=2.0",
]
ON_VCAN0 = ["--can-interface", "socketcan", "--can-channel", "vcan0"]


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "realtime: needs a kernel that keeps real time (native vcan or KVM), "
                                       "skipped under software emulation (TCG)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    here = [item for item in items if Path(str(item.fspath)).parent == Path(__file__).parent]
    if PROBLEM is not None:
        skip = pytest.mark.skip(reason=f"needs vcan0/vcan1: {PROBLEM}. tests/test_vcan.py runs this suite in a VM "
                                       "(tests.support.vcan_vm); `make test-vcan` runs it alone")
        for item in here:
            item.add_marker(skip)
    elif EMULATED:
        skip = pytest.mark.skip(reason="a realtime test, and this VM runs under software emulation (TCG), about 12x "
                                       "slower than real time: it needs native vcan or KVM (TRUNDLE_VCAN_REALTIME=1 "
                                       "runs it anyway)")
        for item in here:
            if item.get_closest_marker("realtime") is not None:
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


def command(session, left: float, right: float, seconds: float, rate_hz: float = 10.0) -> None:
    """Publish wheels/cmd [rad/s] at rate_hz for `seconds`, as control would."""
    key = topics.robot_key("robot", topics.WHEEL_CMD)
    for _ in range(round(seconds * rate_hz)):
        msg = msgs.joint_state(time.time(), list(topics.WHEEL_JOINTS), velocity=[left, right])
        session.put(key, msgs.encode(msg, msgs.JOINT_STATE))
        time.sleep(1 / rate_hz)  # pacing a publisher, not synchronisation


def mean_velocity(states: list) -> tuple[float, float]:
    n = len(states)
    assert n > 0, "no wheel state"
    return sum(s.velocity[0] for s in states) / n, sum(s.velocity[1] for s in states) / n
