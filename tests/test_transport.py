"""Zenoh transport and the Zenoh virtual CAN bus: typed CDR round trips, and malformed input counted, never fatal."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import can
import pytest
import zenoh

from tests.support.procs import free_port
from trundle import msgs, topics
from trundle.canbus import wire
from trundle.config import ZenohConfig
from trundle.transport import (
    Counter,
    EndpointInUseError,
    Inbox,
    Publisher,
    direct,
    open_session,
    subscribe,
    typename_of,
)


def until(event: threading.Event, action, attempts: int = 100) -> bool:
    """Repeat `action` until `event` is set: a fresh peer link needs a moment before the first sample gets through."""
    for _ in range(attempts):
        action()
        if event.wait(0.05):
            return True
    return False


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def test_typed_round_trip_and_malformed_payload(endpoint):
    a = open_session(ZenohConfig(endpoint=endpoint))
    b = open_session(ZenohConfig(endpoint=endpoint))
    try:
        counters, got, seen = Counter(), [], threading.Event()

        def on_msg(msg):
            got.append(msg)
            seen.set()

        sub = subscribe(b, "t/odom", msgs.ODOMETRY, on_msg, counters)
        encodings, enc_seen = [], threading.Event()
        raw = b.declare_subscriber("t/odom", lambda s: (encodings.append(typename_of(s)), enc_seen.set()))
        pub = Publisher(a, "t/odom", msgs.ODOMETRY)
        odom = msgs.odometry(12.5, "odom", "base_link", 1.0, -2.0, 0.5, 0.3, -0.1)
        assert until(seen, lambda: pub.put(odom))
        assert enc_seen.wait(5)
        assert encodings[0] == msgs.ODOMETRY
        assert msgs.pose_xytheta(got[0].pose.pose) == pytest.approx((1.0, -2.0, 0.5))
        assert msgs.to_seconds(got[0].header.stamp) == pytest.approx(12.5)

        seen.clear()
        before = len(got)
        a.put("t/odom", b"\x00\x01garbage", encoding=str(pub._pub.encoding))
        assert until(seen, lambda: pub.put(odom), attempts=40)  # still alive after the garbage
        assert counters.get("bad_payload") >= 1
        assert len(got) > before
        sub.undeclare()
        raw.undeclare()
    finally:
        a.close()
        b.close()


def test_a_flood_of_malformed_payloads_is_counted_whole_and_logged_within_a_budget(endpoint, caplog):
    a = open_session(ZenohConfig(endpoint=endpoint))
    b = open_session(ZenohConfig(endpoint=endpoint))
    try:
        counters, seen = Counter(), threading.Event()
        sub = subscribe(b, "t/flood", msgs.ODOMETRY, lambda _m: seen.set(), counters)
        pub = Publisher(a, "t/flood", msgs.ODOMETRY, block=True)  # none of the flood dropped on the way
        good = msgs.odometry(1.0, "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0)
        assert until(seen, lambda: pub.put(good))
        caplog.clear()
        started = time.monotonic()
        for i in range(2000):
            pub.put_bytes(b"\x00\x01" + bytes([i % 256]) * (i % 50))  # truncated, wrong, oversized
        seen.clear()
        assert until(seen, lambda: pub.put(good))  # delivered in order: every bad one came before
        elapsed = time.monotonic() - started
        assert counters.get("bad_payload") == 2000
        lines = [r for r in caplog.records if "dropping malformed" in r.getMessage()]
        assert len(lines) <= 20 * (int(elapsed) + 2)  # LogBudget: 20 lines a second, the rest summarised
        sub.undeclare()
    finally:
        a.close()
        b.close()


def test_launcher_refuses_a_taken_endpoint(endpoint):
    first = open_session(ZenohConfig(endpoint=endpoint))
    try:
        with pytest.raises(EndpointInUseError, match="already in use"):
            open_session(ZenohConfig(endpoint=endpoint), must_own=True)
    finally:
        first.close()


def test_zenoh_can_bus_between_two_nodes(endpoint):
    a = can.Bus(interface="zenoh", channel="test0", endpoint=endpoint)
    b = can.Bus(interface="zenoh", channel="test0", endpoint=endpoint)
    other = can.Bus(interface="zenoh", channel="test1", endpoint=endpoint)
    try:
        frame = can.Message(arbitration_id=0x02D, data=bytes(range(8)), is_extended_id=False)
        received: list[can.Message] = []
        got = threading.Event()

        def poll() -> None:
            a.send(frame)
            msg = b.recv(timeout=0.05)
            if msg is not None:
                received.append(msg)
                got.set()

        assert until(got, poll)
        assert received[0].arbitration_id == 0x02D and bytes(received[0].data) == bytes(range(8))
        # an unstamped frame is stamped with its send time; a stamped one keeps the sender's instant
        assert abs(received[0].timestamp - time.time()) < 5.0
        while b.recv(timeout=0.2) is not None:  # drain the repeats of the first frame
            pass
        stamped = can.Message(timestamp=1234.5, arbitration_id=0x009, data=bytes(8), is_extended_id=False)
        a.send(stamped)
        got_stamped = b.recv(timeout=5)
        assert got_stamped is not None and got_stamped.arbitration_id == 0x009
        assert got_stamped.timestamp == pytest.approx(1234.5, abs=1e-9)
        assert a.recv(timeout=0.2) is None  # no echo of one's own frames
        assert other.recv(timeout=0.2) is None  # channels are separate segments
        rtr = can.Message(arbitration_id=0x029, is_remote_frame=True, dlc=8, is_extended_id=False)
        a.send(rtr)
        echo = b.recv(timeout=5)
        assert echo is not None and echo.is_remote_frame and echo.dlc == 8

        # garbage on the wire is counted and dropped; the next good frame still arrives
        session = open_session(ZenohConfig(endpoint=endpoint))
        try:
            pace = threading.Event()
            for _ in range(100):
                session.put("vcan/test0/garbage", b"not a frame", encoding=msgs.CDR_ENCODING_PREFIX + msgs.CAN_FRAME)
                if b.malformed or pace.wait(0.05):
                    break
        finally:
            session.close()
        assert b.malformed >= 1
        a.send(frame)
        assert b.recv(timeout=5) is not None
    finally:
        for bus in (a, b, other):
            bus.shutdown()


def test_publishers_and_subscribers_generate_their_types_cdr_code_before_the_first_message(endpoint):
    cache = msgs.typestore().cache
    pub_type, sub_type = "geometry_msgs/msg/AccelStamped", "geometry_msgs/msg/WrenchStamped"  # used nowhere else
    assert pub_type not in cache and sub_type not in cache
    with open_session(ZenohConfig(endpoint=endpoint)) as s:
        Publisher(s, "robot/accel", pub_type)
        subscribe(s, "robot/wrench", sub_type, lambda _msg: None, Counter())
        assert pub_type in cache and sub_type in cache
        assert "geometry_msgs/msg/Accel" in cache  # and the types they nest


def test_the_zenoh_can_bus_generates_the_frame_code_before_the_first_frame(endpoint):
    # a process of its own: this one has long generated can_msgs/msg/Frame
    code = ("import sys; from trundle import msgs; from trundle.canbus.zenoh_bus import ZenohBus; "
            f"bus = ZenohBus('can0', endpoint={endpoint!r}); "
            "print(msgs.CAN_FRAME in msgs.typestore().cache); bus.shutdown()")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "True"


@pytest.mark.timeout(60)
def test_recv_with_a_tiny_timeout_after_draining_returns(endpoint):
    # CPython 3.11's queue.SimpleQueue hangs here: get(timeout) after get_nowait, with a timeout that runs out
    # between its two tries, waits with no timeout at all. An emulator doing that froze until the next frame came.
    bus = can.Bus(interface="zenoh", channel="test0", endpoint=endpoint)
    try:
        frame = can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=False)
        started = time.monotonic()
        for timeout in (1e-7, 1e-6, 2e-6, 1e-5, 1e-4) * 2000:
            bus._rx.put([frame])  # as the Zenoh callback delivers a received message
            assert bus.recv(timeout=0.0) is frame
            assert bus.recv(timeout=timeout) is None
        assert time.monotonic() - started < 30.0
    finally:
        bus.shutdown()


def test_a_frames_handler_takes_what_recv_has_not_yet_then_every_batch_in_order(endpoint):
    bus = can.Bus(interface="zenoh", channel="test0", endpoint=endpoint)
    try:
        frames = [can.Message(arbitration_id=i, data=bytes([i]), is_extended_id=False) for i in range(1, 6)]
        bus._rx.put(frames[:3])  # as the Zenoh callback delivers a received message
        assert bus.recv(timeout=0.0) is frames[0]  # the rest of this batch waits in recv's hand-off
        bus._rx.put(frames[3:4])
        handed: list[list[int]] = []
        bus.set_frames_handler(lambda batch: handed.append([m.arbitration_id for m in batch]))
        assert handed == [[2, 3, 4]]  # nothing lost, nothing reordered on the switch
        assert bus.recv(timeout=0.0) is None
        batch = wire.encode(0.0, "test0", wire.from_messages(frames[4:], 1.0))
        bus._on_sample(SimpleNamespace(key_expr="vcan/test0/peer", payload=SimpleNamespace(to_bytes=lambda: batch)))
        assert handed == [[2, 3, 4], [5]] and bus.recv(timeout=0.0) is None
        bus.set_frames_handler(None)  # back to recv
        bus._on_sample(SimpleNamespace(key_expr="vcan/test0/peer", payload=SimpleNamespace(to_bytes=lambda: batch)))
        got = bus.recv(timeout=0.0)
        assert got is not None and got.arbitration_id == 5 and len(handed) == 2
    finally:
        bus.shutdown()


def wait_matched(*pubs: zenoh.Publisher, timeout: float = 10.0) -> None:
    """Until every publisher's session has been told of a subscriber: a put before that reaches no one."""
    deadline = time.monotonic() + timeout
    while not all(p.matching_status.matching for p in pubs):
        assert time.monotonic() < deadline, "the subscriptions never matched"
        time.sleep(0.01)  # waiting for the subscriptions to reach the publisher's session


def test_an_inbox_nobody_drains_keeps_its_newest_samples_and_never_holds_up_the_session(endpoint):
    """A tool's Inbox that is not drained (a stalled loop) must not block the session's receive thread: the same
    session keeps receiving on its other subscriptions, and the inbox holds the newest `capacity` samples."""
    a = open_session(ZenohConfig(endpoint=endpoint))
    b = open_session(ZenohConfig(endpoint=endpoint))
    try:
        inbox = Inbox(b, "t/inbox", capacity=10)
        got: list[bytes] = []
        done = threading.Event()

        def on_other(sample) -> None:
            got.append(sample.payload.to_bytes())
            if len(got) == 50:
                done.set()

        other = b.declare_subscriber("t/other", direct(on_other))
        pub_inbox = a.declare_publisher("t/inbox", congestion_control=zenoh.CongestionControl.BLOCK)
        pub_other = a.declare_publisher("t/other", congestion_control=zenoh.CongestionControl.BLOCK)
        wait_matched(pub_inbox, pub_other)
        for k in range(500):
            pub_inbox.put(f"{k}".encode())
        for k in range(50):
            pub_other.put(f"{k}".encode())
        assert done.wait(10), f"the session stopped receiving: {len(got)} of 50 on its other subscription"
        assert [s.payload.to_bytes() for s in inbox.drain()] == [f"{k}".encode() for k in range(490, 500)]
        other.undeclare()
        inbox.undeclare()
    finally:
        a.close()
        b.close()


def test_inbox_each_takes_one_sample_from_the_queue_per_message_asked_for(endpoint):
    """`Inbox.each` is lazy: a backlog stays in Zenoh's ring until the consumer asks for the next message, so a
    consumer that keeps only what each message contributes never holds the backlog decoded (the viewer)."""
    a = open_session(ZenohConfig(endpoint=endpoint))
    b = open_session(ZenohConfig(endpoint=endpoint))
    try:
        inbox = Inbox(b, "t/each")
        flagged = threading.Event()
        flag = b.declare_subscriber("t/flag", direct(lambda _sample: flagged.set()))
        pub = a.declare_publisher("t/each", congestion_control=zenoh.CongestionControl.BLOCK)
        pub_flag = a.declare_publisher("t/flag", congestion_control=zenoh.CongestionControl.BLOCK)
        wait_matched(pub, pub_flag)
        sent = [msgs.encode(msgs.twist_stamped(1.0 + k, "base_link", 0.1 * k, 0.0), msgs.TWIST_STAMPED)
                for k in range(5)]
        for payload in [*sent, b"not CDR"]:
            pub.put(payload)
        pub_flag.put(b"")  # one link, in order: once the flag is in, so are the six before it
        assert flagged.wait(10), "the flag never arrived"
        counters = Counter()
        each = inbox.each(msgs.TWIST_STAMPED, counters)
        assert next(each).twist.linear.x == 0.0
        # the other five were left in the queue, undecoded: nothing was counted bad yet
        assert counters.get("bad_payload") == 0
        assert [s.payload.to_bytes() for s in inbox.drain()] == [*sent[1:], b"not CDR"]
        assert list(each) == []
        flag.undeclare()
        inbox.undeclare()
    finally:
        a.close()
        b.close()


def test_a_component_waits_for_its_publishers_subscribers_before_it_is_ready(endpoint, caplog):
    # zenoh.await_subscribers: what a process puts before the mesh has told it of a subscriber reaches no one, so
    # `trundle run` has the stack's processes wait for the recorder's subscriptions before they publish
    from trundle.component import Component
    from trundle.config import load_config

    cfg = load_config(None, [f"zenoh.endpoint={endpoint}", "zenoh.await_subscribers=0.3", "robot.namespace=aw"])
    comp = Component("awaiting", cfg)
    try:
        pub = comp.publisher(topics.ODOM)
        assert not pub.matched
        with caplog.at_level("WARNING"):
            assert comp.await_subscribers() is False  # nobody subscribes to aw/odom: bounded, and said
        assert "no subscriber after 0.3 s for aw/odom" in caplog.text
        assert comp.await_subscribers() is True  # once per process: the wait is spent
    finally:
        comp.close()
    cfg = load_config(None, [f"zenoh.endpoint={endpoint}", "zenoh.await_subscribers=30", "robot.namespace=aw"])
    listener = open_session(ZenohConfig(endpoint=endpoint))
    try:
        sub = listener.declare_subscriber("aw/**", lambda _s: None)  # a recorder's subscription
        comp = Component("awaiting", cfg)
        try:
            pub = comp.publisher(topics.ODOM)
            assert comp.await_subscribers() is True
            assert pub.matched
        finally:
            comp.close()
        sub.undeclare()
    finally:
        listener.close()
