"""`trundle replay`: a recorded log republished on Zenoh byte for byte, in order, at the requested pace; selected by
topic and time; its can/rx frames sent onto the Zenoh virtual CAN bus; bad input refused with exit status 2.

Each test opens its Zenoh session (or virtual CAN bus) on a free endpoint before the replay process starts, so the
replay connects to it, and passes --wait-for-subscribers: the replay starts once Zenoh's matching status shows the
test's subscriber, so nothing is published before the test can hear it, with no sleeps.
"""

from __future__ import annotations

import itertools
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import can
import pytest

from tests.support.procs import free_port
from tools.logs.replay import play
from tools.runtime.recorder import McapSink
from trundle import msgs
from trundle.config import ZenohConfig
from trundle.transport import alive_key, open_session

pytestmark = pytest.mark.e2e

T0_NS = 1_700_000_000_000_000_000  # log time of the first message [ns]
ODOM, GOAL, TRUTH = "robot/odom", "robot/planning/goal", "sim/robot/ground_truth"
CAN_RX, CAN_TX = "robot/can/rx", "robot/can/tx"


class Entry(NamedTuple):
    log_ns: int
    key: str
    typename: str
    payload: bytes

    @property
    def t(self) -> float:
        """[s] from the start of the log."""
        return (self.log_ns - T0_NS) / 1e9


def write_log(path: Path, entries: list[Entry]) -> None:
    """Through the recorder's sink, in a file order that is not log time order (as a recorder fed by several threads
    writes): ground truth is written 4 ms after its log time."""
    sink = McapSink(path, {"trundle": {"test": "replay"}})
    for e in sorted(entries, key=lambda e: e.log_ns + (4_000_000 if e.key == TRUTH else 0)):
        sink.write(e.key, e.typename, e.payload, e.log_ns, e.log_ns - 100_000)
    sink.close()


@pytest.fixture(scope="module")
def log2s(tmp_path_factory) -> tuple[Path, list[Entry]]:
    """2 s of odometry at 100 Hz, ground truth at 50 Hz, the planned goal at 5 Hz; log time order."""
    entries = []
    for i in range(200):
        t = T0_NS + i * 10_000_000
        entries.append(Entry(t, ODOM, msgs.ODOMETRY, msgs.encode(
            msgs.odometry(t / 1e9, "odom", "base_link", 0.01 * i, 0.0, 0.001 * i, 1.0, 0.1), msgs.ODOMETRY)))
    for i in range(100):
        t = T0_NS + i * 20_000_000 + 3_000_000
        entries.append(Entry(t, TRUTH, msgs.ODOMETRY, msgs.encode(
            msgs.odometry(t / 1e9, "world", "base_link", 0.01 * i, 0.0, 0.0, 1.0, 0.0), msgs.ODOMETRY)))
    for i in range(10):
        t = T0_NS + i * 200_000_000 + 5_000_000
        entries.append(Entry(t, GOAL, msgs.POSE_STAMPED, msgs.encode(
            msgs.pose_stamped(t / 1e9, "odom", 2.0, 1.0, 0.1 * i), msgs.POSE_STAMPED)))
    entries.sort(key=lambda e: e.log_ns)
    path = tmp_path_factory.mktemp("replay") / "run.mcap"
    write_log(path, entries)
    return path, entries


class Received(NamedTuple):
    time: float  # perf_counter at arrival
    key: str
    encoding: str
    payload: bytes


class Listener:
    """The test's Zenoh session, opened first (it listens on the endpoint), with one subscriber on every key: one
    subscriber, so one callback thread, so arrival order is kept across keys."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(ZenohConfig(endpoint=endpoint))
        self.got: list[Received] = []
        self._lock = threading.Lock()
        self._want = 0
        self._enough = threading.Event()
        self._sub = self.session.declare_subscriber("**", self._on_sample)

    def _on_sample(self, sample) -> None:
        now = time.perf_counter()
        with self._lock:
            self.got.append(Received(now, str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))
            if self._want and len(self.got) >= self._want:
                self._enough.set()

    def wait_for(self, n: int, timeout: float = 20.0) -> list[Received]:
        with self._lock:
            self._want = n
            if len(self.got) >= n:
                self._enough.set()
        self._enough.wait(timeout)
        with self._lock:
            return list(self.got)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def listener(endpoint):
    lst = Listener(endpoint)
    yield lst
    lst.close()


def replay_cmd(path: Path, endpoint: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "trundle", "replay", str(path), "--zenoh", endpoint, "--wait-for-subscribers", "30",
            "--no-progress", *args]


def replay(path: Path, endpoint: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(replay_cmd(path, endpoint, *args), capture_output=True, text=True, timeout=120)


def check_stream(got: list[Received], expected: list[Entry]) -> None:
    """Exactly the expected messages, in log time order, payloads byte-identical, each with its type's encoding."""
    assert len(got) == len(expected)
    assert [g.key for g in got] == [e.key for e in expected]
    assert [g.payload for g in got] == [e.payload for e in expected]
    assert [g.encoding for g in got] == [f"application/cdr;{e.typename}" for e in expected]


def test_replays_every_message_in_order_byte_identical_at_four_times_speed(log2s, endpoint, listener):
    path, entries = log2s
    proc = replay(path, endpoint, "--speed", "4")
    assert proc.returncode == 0, proc.stderr
    got = listener.wait_for(len(entries))
    check_stream(got, entries)
    span = got[-1].time - got[0].time
    log_span = entries[-1].t - entries[0].t  # 1.99 s
    assert 0.3 < span < 1.5, f"{span:.3f} s to replay {log_span:.2f} s of log at 4x"
    assert f"replayed {len(entries)} messages" in proc.stdout
    factor = float(re.search(r"speed factor ([\d.]+)x", proc.stdout).group(1))
    assert 3.0 < factor < 4.5


def test_max_speed_is_much_faster_than_real_time(log2s, endpoint, listener):
    path, entries = log2s
    proc = replay(path, endpoint, "--max-speed")
    assert proc.returncode == 0, proc.stderr
    got = listener.wait_for(len(entries))
    check_stream(got, entries)
    span = got[-1].time - got[0].time
    assert span < 0.4, f"{span:.3f} s at --max-speed for 2 s of log"
    assert "(max speed)" in proc.stdout
    assert " 0 late" in proc.stdout


def test_topics_select_by_glob_with_or_without_leading_slash(log2s, endpoint, listener):
    path, entries = log2s
    proc = replay(path, endpoint, "--max-speed", "--topics", "robot/planning/*", "/sim/*")
    assert proc.returncode == 0, proc.stderr
    expected = [e for e in entries if e.key in (GOAL, TRUTH)]
    assert len(expected) == 110
    check_stream(listener.wait_for(len(expected)), expected)


def test_start_and_end_select_by_time_from_the_start_of_the_log(log2s, endpoint, listener):
    path, entries = log2s
    proc = replay(path, endpoint, "--max-speed", "--start", "0.5", "--end", "1.5")
    assert proc.returncode == 0, proc.stderr
    expected = [e for e in entries if 0.5 <= e.t < 1.5]
    assert sum(e.key == ODOM for e in expected) == 100  # odometry 50..149: start inclusive, end exclusive
    assert expected[0].t == pytest.approx(0.5) and expected[-1].t < 1.5
    check_stream(listener.wait_for(len(expected)), expected)


def test_loop_repeats_until_interrupted_and_exits_cleanly(log2s, endpoint, listener):
    path, entries = log2s
    goals = [e for e in entries if e.key == GOAL]
    proc = subprocess.Popen(replay_cmd(path, endpoint, "--loop", "--speed", "20", "--topics", GOAL),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = listener.wait_for(3 * len(goals) + 5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert len(got) >= 3 * len(goals) + 5
    assert [g.payload for g in got[:35]] == [e.payload for e in goals * 4][:35]
    passes = int(re.search(r"in (\d+) passes", out).group(1))
    assert passes >= 4


def can_entries(batched: bool) -> tuple[list[Entry], list[Any]]:
    """Frames the bridge received (can/rx) and sent (can/tx), interleaved, and an odometry message; received frames
    two to a CanFrameArray as the bridge records them (`batched`), or one can_msgs/Frame each as it used to. Also
    the received frames, in order."""
    out, received, pending = [], [], []
    for i in range(30):
        t = T0_NS + i * 5_000_000
        if i % 3 == 2:  # sent by the bridge: must not go onto the bus
            frame = msgs.can_frame(t / 1e9, 0x00D, bytes([i, 0, 0, 0, 0, 0, 0x80, 0x3F]))
            out.append(Entry(t, CAN_TX, msgs.CAN_FRAME_ARRAY,
                             msgs.encode(msgs.can_frame_array(t / 1e9, "vcan0", [frame]), msgs.CAN_FRAME_ARRAY)))
            continue
        extended = i == 4
        arb = 0x1ABCDE0 + i if extended else ((i % 2) << 5) | (0x09 if i % 4 else 0x01)
        data = bytes((i * 7 + k) % 256 for k in range(8 if i % 5 else 4))
        frame = msgs.can_frame(t / 1e9, arb, data, is_extended=extended)
        received.append(frame)
        if not batched:
            out.append(Entry(t, CAN_RX, msgs.CAN_FRAME, msgs.encode(frame, msgs.CAN_FRAME)))
            continue
        pending.append(frame)
        if len(pending) == 2:
            out.append(Entry(t, CAN_RX, msgs.CAN_FRAME_ARRAY,
                             msgs.encode(msgs.can_frame_array(t / 1e9, "vcan0", pending), msgs.CAN_FRAME_ARRAY)))
            pending = []
    out.append(Entry(T0_NS + 1_000_000, ODOM, msgs.ODOMETRY, msgs.encode(
        msgs.odometry(T0_NS / 1e9, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0), msgs.ODOMETRY)))
    return sorted(out, key=lambda e: e.log_ns), received


@pytest.mark.parametrize("batched", [True, False], ids=["frame arrays", "single frames (older logs)"])
def test_can_sends_the_received_frames_onto_the_virtual_bus_in_order(tmp_path, endpoint, batched):
    entries, expected = can_entries(batched)
    path = tmp_path / "can.mcap"
    write_log(path, entries)
    assert len(expected) == 20
    # first: it listens on the endpoint
    bus = can.Bus(interface="zenoh", channel="vcan0", namespace="robot", endpoint=endpoint)
    try:
        proc = subprocess.Popen(replay_cmd(path, endpoint, "--can", "--set", "can.interface=zenoh",
                                           "--set", "can.channel=vcan0"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        frames: list[can.Message] = []
        deadline = time.monotonic() + 30.0
        while len(frames) < len(expected) and time.monotonic() < deadline:
            frame = bus.recv(timeout=0.5)
            if frame is not None:
                frames.append(frame)
        out, err = proc.communicate(timeout=60)
    finally:
        bus.shutdown()
    assert proc.returncode == 0, err
    assert [f.arbitration_id for f in frames] == [int(x.id) for x in expected]
    assert [bytes(f.data) for f in frames] == [bytes(x.data[: x.dlc]) for x in expected]
    assert [f.is_extended_id for f in frames] == [bool(x.is_extended) for x in expected]
    assert [f.dlc for f in frames] == [int(x.dlc) for x in expected]
    assert any(f.is_extended_id for f in frames) and any(f.dlc == 4 for f in frames)
    # Stamps are the recorded ones moved to the replay clock: spaced exactly as recorded, near the current time.
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(frames)]
    recorded = [msgs.to_seconds(b.header.stamp) - msgs.to_seconds(a.header.stamp)
                for a, b in itertools.pairwise(expected)]
    assert gaps == pytest.approx(recorded, abs=1e-6)
    assert abs(frames[0].timestamp - time.time()) < 60.0
    assert f"replayed {20 // 2 if batched else 20} messages" in out


@pytest.mark.parametrize("content", [None, b"", b"this is not an MCAP file at all", b"\x89MCAP0\r\n" + b"\0" * 40])
def test_a_missing_or_non_mcap_file_exits_2_with_a_message(tmp_path, content):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    proc = subprocess.run([sys.executable, "-m", "trundle", "replay", str(path), "--zenoh",
                           f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert str(path) in proc.stderr
    assert ("no such file" if content is None else "MCAP") in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["--topics", "robot/nothing*"], "empty selection, no topic matches robot/nothing*"),
    (["--start", "5"], "empty selection, no message"),
    (["--start", "1", "--end", "0.5"], "empty selection: --end 0.5 is not after --start 1"),
])
def test_an_empty_selection_exits_2_with_a_message(log2s, args, message):
    path, _entries = log2s
    proc = subprocess.run([sys.executable, "-m", "trundle", "replay", str(path), "--zenoh",
                           f"tcp/127.0.0.1:{free_port()}", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_can_without_can_rx_frames_exits_2(tmp_path, log2s):
    path, _entries = log2s
    proc = subprocess.run([sys.executable, "-m", "trundle", "replay", str(path), "--can", "--zenoh",
                           f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "no /robot/can/rx channel" in proc.stderr


class FakeClock:
    """Time advances only when the replay waits or a send takes time."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class FakeStop:
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock

    def is_set(self) -> bool:
        return False

    def wait(self, timeout: float) -> bool:
        self.clock.now += timeout
        return False


def test_deadlines_are_absolute_and_late_messages_are_counted():
    clock = FakeClock()
    sent: list[float] = []

    def send(cost: float) -> None:
        sent.append(clock.now)
        clock.now += cost  # the send itself takes time: deadlines must not drift by it

    costs = [0.001] * 10
    costs[4] = 0.012  # message 5 (deadline +25 ms) then goes out 7 ms late, message 6 3 ms late, message 7 on time
    items = [(T0_NS + i * 10_000_000, send, cost) for i, cost in enumerate(costs)]
    result = play(items, 2.0, FakeStop(clock), clock=clock)  # speed 2: 10 ms of log every 5 ms
    start = sent[0]
    on_time = [0, 1, 2, 3, 4, 7, 8, 9]
    assert [sent[i] - start for i in on_time] == pytest.approx([0.005 * i for i in on_time], abs=1e-9)
    assert [sent[5] - start, sent[6] - start] == pytest.approx([0.032, 0.033], abs=1e-9)
    assert result.sent == 10
    assert result.late == 2  # later than LATE_TOLERANCE (2 ms) after their deadline: messages 5 and 6
    assert result.log_time == pytest.approx(0.09)
    assert result.wall_time == pytest.approx(0.046)


def test_max_speed_never_waits():
    clock = FakeClock()
    sent: list[float] = []

    def send(_arg: None) -> None:
        sent.append(clock.now)
        clock.now += 0.001

    result = play([(T0_NS + i * 1_000_000_000, send, None) for i in range(5)], None, FakeStop(clock), clock=clock)
    assert [t - sent[0] for t in sent] == pytest.approx([0.0, 0.001, 0.002, 0.003, 0.004])
    assert (result.sent, result.late) == (5, 0)
    assert result.log_time == pytest.approx(4.0)


def test_with_a_bridge_live_what_the_stack_acts_on_is_left_out_unless_allowed(log2s, endpoint, listener):
    path, entries = log2s
    token = listener.session.liveliness().declare_token(alive_key("robot", "bridge"))  # a robot is running here
    try:
        proc = replay(path, endpoint)
        assert proc.returncode == 0, proc.stderr
        assert "a bridge is live" in proc.stderr and "robot/odom" in proc.stderr and "--allow-commands" in proc.stderr
        truth = [e for e in entries if e.key == TRUTH]
        check_stream(listener.wait_for(len(truth)), truth)  # ground truth only: nothing the stack would act on
        listener.got.clear()

        proc = replay(path, endpoint, "--allow-commands")
        assert proc.returncode == 0, proc.stderr
        check_stream(listener.wait_for(len(entries)), entries)
    finally:
        token.undeclare()
