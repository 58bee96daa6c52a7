"""The recorder as a process: a clean stop (SIGINT) writes every message it was sent, with both times per message."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from tests.support.procs import free_port
from trundle import msgs
from trundle.config import ZenohConfig
from trundle.transport import Counter, Publisher, alive_key, config_key, open_session, subscribe

pytestmark = pytest.mark.e2e
N = 500


def test_a_clean_stop_loses_nothing_and_keeps_publish_and_receive_times(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "run.mcap"
    session = open_session(ZenohConfig(endpoint=endpoint))
    ready, counted = threading.Event(), threading.Event()
    token_sub = session.liveliness().declare_subscriber(alive_key("robot", "record"), lambda _s: ready.set(),
                                                        history=True)
    recorded = [0]

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name == "record":
                recorded[0] = int(msgs.diagnostic_values(st).get("messages", 0))
                if recorded[0] >= N:
                    counted.set()

    diag_sub = subscribe(session, "robot/diagnostics", msgs.DIAGNOSTIC_ARRAY, on_diag, Counter())
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "record", "--zenoh", endpoint, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ready.wait(60), "the recorder did not announce itself"
        odom = Publisher(session, "robot/odom", msgs.ODOMETRY, block=True)
        truth = Publisher(session, "sim/robot/ground_truth", msgs.ODOMETRY, block=True)
        sent_at = time.time()
        for i in range(N):
            odom.put(msgs.odometry(1000.0 + i * 0.01, "odom", "base_link", i * 0.001, 0.0, 0.0, 0.1, 0.0))
            if i % 10 == 0:
                truth.put(msgs.odometry(1000.0 + i * 0.01, "world", "base_link", i * 0.001, 0.0, 0.0, 0.1, 0.0))
        # the recorder's own count (its 1 Hz diagnostics, which it also records) says everything arrived
        assert counted.wait(60), f"the recorder counted {recorded[0]} messages"
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
        token_sub.undeclare()
        diag_sub.undeclare()
        session.close()
    assert code == 0, proc.stdout.read() if proc.stdout else ""
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        counts = {reader.get_summary().channels[cid].topic: n
                  for cid, n in reader.get_summary().statistics.channel_message_counts.items()}
        f.seek(0)
        stamps, times = [], []
        for _s, _c, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/robot/odom"]):
            stamps.append(msgs.to_nanoseconds(decoded.header.stamp))
            times.append((message.publish_time, message.log_time))
        f.seek(0)
        metadata = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert counts["/robot/odom"] == N and counts["/sim/robot/ground_truth"] == N // 10
    assert stamps == sorted(stamps) and len(set(stamps)) == N  # each once, in order
    # publish time is the publisher's Zenoh timestamp, log time the recorder's receive time: both real, ordered
    assert all(sent_at - 5 < pub / 1e9 < log / 1e9 + 0.001 for pub, log in times)
    assert json.loads(metadata["config/record"]["config"])["zenoh"]["endpoint"] == endpoint


def test_a_component_slow_to_answer_for_its_config_does_not_hold_up_the_writing(tmp_path):
    """The recorder asks each component that announces itself for its config (metadata `config/<name>`). A component
    that takes its time to answer must not stall the writing: while the test holds the recorder's query open, the
    recorder's main loop keeps counting messages (its diagnostics) and keeps flushing chunks to the file. The answer
    that finally comes, within the query timeout, is still recorded."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "run.mcap"
    session = open_session(ZenohConfig(endpoint=endpoint))
    ready = threading.Event()
    token_sub = session.liveliness().declare_subscriber(alive_key("robot", "record"), lambda _s: ready.set(),
                                                        history=True)
    counts: list[tuple[float, int]] = []  # (arrival, the recorder's message count)

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name == "record":
                counts.append((time.monotonic(), int(msgs.diagnostic_values(st).get("messages", 0))))

    diag_sub = subscribe(session, "robot/diagnostics", msgs.DIAGNOSTIC_ARRAY, on_diag, Counter())
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "record", "--zenoh", endpoint, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    queryable = session.declare_queryable(config_key("robot", "ghost"))  # answered by hand, below
    token = None
    try:
        assert ready.wait(60), "the recorder did not announce itself"
        odom = Publisher(session, "robot/odom", msgs.ODOMETRY, block=True)
        token = session.liveliness().declare_token(alive_key("robot", "ghost"))
        deadline = time.monotonic() + 10.0
        query = None
        while query is None:
            assert time.monotonic() < deadline, "the recorder never asked the new component for its config"
            odom.put(msgs.odometry(time.time(), "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
            query = queryable.try_recv()
            time.sleep(0.01)  # a 100 Hz stream
        held_at, size_at = time.monotonic(), out.stat().st_size
        count_at = max((n for _t, n in counts), default=0)
        # hold the query open (the recorder waits for it up to 2 s) until the recorder shows it wrote on meanwhile
        while not (any(t > held_at and n > count_at for t, n in counts) and out.stat().st_size > size_at):
            assert time.monotonic() - held_at < 1.8, (
                f"the recorder stopped writing while a config query was pending: counts {counts[-3:]} after "
                f"{count_at}, file {out.stat().st_size} bytes after {size_at}")
            odom.put(msgs.odometry(time.time(), "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0))
            time.sleep(0.01)
        query.reply(query.key_expr, json.dumps({"ghost": "slow but there"}))
        query.drop()
    finally:
        if token is not None:
            token.undeclare()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
        queryable.undeclare()
        token_sub.undeclare()
        diag_sub.undeclare()
        session.close()
    assert code == 0, proc.stdout.read() if proc.stdout else ""
    with open(out, "rb") as f:
        metadata = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert json.loads(metadata["config/ghost"]["config"]) == {"ghost": "slow but there"}


def test_gaps_are_found_per_topic_by_its_rate_and_counted():
    from tools.runtime.recorder import GapTracker

    gaps = GapTracker("robot")
    ms = 1_000_000
    for i in range(100):  # odometry at 100 Hz, then 3 s of nothing (a link down), then on
        assert gaps.seen("robot/odom", i * 10 * ms) is None
    gap = gaps.seen("robot/odom", 990 * ms + 3000 * ms)
    assert gap is not None and abs(gap.seconds - 3.0) < 1e-9 and gap.lost == 299
    assert gaps.seen("robot/odom", 4000 * ms) is None
    assert gaps.seen("robot/goal_pose", 0) is None and gaps.seen("robot/goal_pose", 60_000 * ms) is None  # no rate
    assert gaps.seen("robot/cmd_vel", 0) is None and gaps.seen("robot/cmd_vel", 150 * ms) is None  # jitter at 50 Hz
    assert gaps.per_topic() == {"robot/odom": {"gaps": 1, "total_s": 3.0, "longest_s": 3.0, "lost": 299}}
