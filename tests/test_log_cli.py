"""`trundle log`: info's counts, rates, gaps and flags on logs of known timing; recovery of a killed recording (the
recorder's own writer copied mid-run, and a real recorder process SIGKILLed); non-MCAP input exits 2, no traceback."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from tests.support.procs import free_port
from tools.logs import log_cli
from tools.logs.mcap_log import FLUSH_PERIOD, McapSink
from trundle import cli, msgs
from trundle.config import ZenohConfig, load_config
from trundle.rate import FixedRate
from trundle.transport import Publisher, alive_key, open_session

T0 = 1_700_000_000 * 10**9  # [ns] log time of the first message
MS = 10**6
ODOM_KEY, GOAL_KEY, WHEELS_KEY, GOAL_POSE_KEY = "robot/odom", "robot/planning/goal", "robot/wheels/state", \
    "robot/goal_pose"
CMD_KEY = "robot/cmd_vel"


def metadata() -> dict[str, dict[str, str]]:
    return {"trundle": {"git_revision": "0123abcd", "host": "testhost", "start_time": "2023-11-14T22:13:20+0000",
                        "topics": json.dumps(["robot/**", "sim/**"])},
            "config": {"config": load_config(None, []).to_json()}}


def stamp_ns(msg) -> int:
    return msgs.to_nanoseconds(msg.header.stamp)


def write_odom(sink: McapSink, log_time: int) -> int:
    """An odometry message received at `log_time` [ns]; returns its header stamp [ns]."""
    msg = msgs.odometry(log_time / 1e9, "odom", "base_link", 0.1, 0.2, 0.3, 0.4, 0.5)
    sink.write(ODOM_KEY, msgs.ODOMETRY, msgs.encode(msg, msgs.ODOMETRY), log_time, log_time - MS)
    return stamp_ns(msg)


def write_goal(sink: McapSink, log_time: int) -> int:
    msg = msgs.pose_stamped(log_time / 1e9, "odom", 1.0, 2.0, 0.0)
    sink.write(GOAL_KEY, msgs.POSE_STAMPED, msgs.encode(msg, msgs.POSE_STAMPED), log_time, log_time)
    return stamp_ns(msg)


def flush(sink: McapSink) -> None:
    sink.flush()


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = log_cli.main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def stamps_ns(path: Path, topic: str) -> list[int]:
    """Header stamps [ns] of `topic`, decoded through mcap_ros2 from the file's own schemas."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [stamp_ns(m.decoded_message) for m in reader.iter_decoded_messages(topics=[topic])]


# ---- info ---------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def timed_log(tmp_path_factory) -> Path:
    """3 s: odometry at exactly 100 Hz with no message in [1.0, 1.5) s; planning/goal at 5 Hz (healthy);
    wheels/state at 50 Hz under its 100 Hz key; goal_pose (on demand, no nominal rate) twice, 2 s apart; cmd_vel at
    its nominal 50 Hz, but only from 2.0 s on (a late starter, healthy)."""
    path = tmp_path_factory.mktemp("info") / "run.mcap"
    sink = McapSink(path, metadata())
    joints = ["left_wheel_joint", "right_wheel_joint"]
    for k in range(300):  # 0 .. 2.99 s
        t = T0 + k * 10 * MS
        if not 100 <= k < 150:
            write_odom(sink, t)
        if k % 2 == 0:
            msg = msgs.joint_state(t / 1e9, joints, [0.0, 0.0], [1.0, 1.0])
            sink.write(WHEELS_KEY, msgs.JOINT_STATE, msgs.encode(msg, msgs.JOINT_STATE), t, t)
        if k % 20 == 0:
            write_goal(sink, t)
        if k >= 200 and k % 2 == 0:
            msg = msgs.twist_stamped(t / 1e9, "base_link", 0.1, 0.0)
            sink.write(CMD_KEY, msgs.TWIST_STAMPED, msgs.encode(msg, msgs.TWIST_STAMPED), t, t)
        if k in (50, 250):
            msg = msgs.pose_stamped(t / 1e9, "odom", 1.0, 0.0, 0.0)
            sink.write(GOAL_POSE_KEY, msgs.POSE_STAMPED, msgs.encode(msg, msgs.POSE_STAMPED), t, t)
    sink.close()
    return path


def test_info_json_counts_rates_gaps_and_flags(timed_log, capsys):
    code, out, err = run_cli(capsys, "info", str(timed_log), "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["summary"] is True
    assert info["duration_s"] == pytest.approx(2.99, abs=1e-9)
    assert info["start_ns"] == T0 and info["end_ns"] == T0 + 2990 * MS
    assert info["start_utc"] == "2023-11-14T22:13:20.000Z"
    assert info["message_count"] == 250 + 150 + 15 + 2 + 50
    assert info["size_bytes"] == timed_log.stat().st_size
    by_topic = {t["topic"]: t for t in info["topics"]}
    assert set(by_topic) == {f"/{k}" for k in (ODOM_KEY, GOAL_KEY, WHEELS_KEY, GOAL_POSE_KEY, CMD_KEY)}

    odom = by_topic["/robot/odom"]
    assert odom["type"] == msgs.ODOMETRY
    assert odom["count"] == 250
    assert odom["nominal_hz"] == 100.0
    assert odom["rate_hz"] == pytest.approx(249 / 2.99, rel=1e-9)  # 250 messages over their own 0 .. 2.99 s
    assert odom["max_gap_s"] == pytest.approx(0.51, abs=1e-9)  # last message before the hole at 0.99 s, next 1.50 s
    assert odom["max_gap_at_s"] == pytest.approx(0.99, abs=1e-9)
    assert odom["long_gaps"] == 1
    assert {f["kind"] for f in odom["flags"]} == {"gap", "rate"}  # 83 Hz is also below 90 Hz

    wheels = by_topic["/robot/wheels/state"]
    assert wheels["count"] == 150 and wheels["nominal_hz"] == 100.0
    assert wheels["rate_hz"] == pytest.approx(50.0, rel=1e-9)
    assert wheels["max_gap_s"] == pytest.approx(0.02, abs=1e-9)
    assert [f["kind"] for f in wheels["flags"]] == ["rate"]  # slow, but 0.02 s is within 5 periods (0.05 s)

    goal = by_topic["/robot/planning/goal"]
    assert goal["type"] == msgs.POSE_STAMPED and goal["count"] == 15 and goal["nominal_hz"] == 1.0
    assert goal["rate_hz"] == pytest.approx(5.0, rel=1e-9)
    assert goal["max_gap_s"] == pytest.approx(0.2, abs=1e-9)
    assert goal["flags"] == []

    on_demand = by_topic["/robot/goal_pose"]
    assert on_demand["nominal_hz"] is None and on_demand["count"] == 2
    assert on_demand["max_gap_s"] == pytest.approx(2.0, abs=1e-9) and on_demand["max_gap_at_s"] == pytest.approx(0.5)
    assert on_demand["flags"] == []  # a 2 s gap, but nothing is said about a topic without a nominal rate

    late = by_topic["/robot/cmd_vel"]  # 50 Hz over its own 2.0 .. 2.98 s: healthy, though 17 Hz over the whole log
    assert late["count"] == 50 and late["rate_hz"] == pytest.approx(50.0, rel=1e-9) and late["flags"] == []

    assert sorted((f["topic"], f["kind"]) for f in info["flags"]) == [
        ("/robot/odom", "gap"), ("/robot/odom", "rate"), ("/robot/wheels/state", "rate")]
    assert info["metadata"]["trundle"]["git_revision"] == "0123abcd"
    assert info["metadata"]["trundle"]["host"] == "testhost"
    assert info["config"]["robot"]["namespace"] == "robot"  # the whole config with --json
    assert info["config"]["control"]["controller"] == load_config(None, []).control.controller


def test_info_text_prints_topics_flags_and_one_line_config(timed_log, capsys):
    code, out, _ = run_cli(capsys, "info", str(timed_log))
    assert code == 0
    flags = [line for line in out.splitlines() if line.startswith("FLAG")]
    assert len(flags) == 3
    assert any(line.startswith("FLAG /robot/odom:") and "0.510 s at +0.990 s" in line for line in flags)
    assert any(line.startswith("FLAG /robot/wheels/state:") and "below 90%" in line for line in flags)
    assert not any("planning/goal" in line or "goal_pose" in line for line in flags)
    assert "2023-11-14T22:13:20.000Z" in out and "2.990 s" in out
    config_lines = [line for line in out.splitlines() if line.startswith("metadata  config:")]
    assert len(config_lines) == 1 and "robot.namespace=robot" in config_lines[0]
    assert "git_revision=0123abcd" in out and "host=testhost" in out
    assert '"emulator"' not in out  # the config is summarised, not dumped


def test_trundle_log_is_this_module_and_help_names_units_and_flags(timed_log, capsys):
    assert cli.main(["log", "info", str(timed_log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["message_count"] == 467
    with pytest.raises(SystemExit) as exc:
        log_cli.main(["info", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "Hz" in text and "90 %" in text and "5 nominal periods" in text


# ---- recovery of the recorder's writer, copied mid-run ------------------------------------------------------------


@pytest.fixture(scope="module")
def killed_log(tmp_path_factory) -> dict:
    """The file as a SIGKILL would leave it: copied from disk while McapSink is still open.

    Phase 1 (100 odometry, 10 goals) and phase 2 (50, 5) are each followed by a flush; phase 3 (30 odometry) is not.
    """
    d = tmp_path_factory.mktemp("kill")
    path = d / "run.mcap"
    sink = McapSink(path, metadata())
    k = 0
    sizes, written = [], {ODOM_KEY: [], GOAL_KEY: []}
    for n_odom, n_goal, flushed in ((100, 10, True), (50, 5, True), (30, 0, False)):
        for i in range(n_odom):
            t = T0 + k * 10 * MS
            stamp = write_odom(sink, t)
            if flushed:
                written[ODOM_KEY].append(stamp)
            if i < n_goal:
                stamp = write_goal(sink, t)
                if flushed:
                    written[GOAL_KEY].append(stamp)
            k += 1
        if flushed:
            flush(sink)
            sizes.append(path.stat().st_size)
    killed = d / "killed.mcap"
    shutil.copyfile(path, killed)  # bytes as they are on disk; the writer is never finished
    sink.close()
    return {"dir": d, "killed": killed, "sizes": sizes, "written": written, "complete": path}


def test_recover_keeps_exactly_the_flushed_messages(killed_log, capsys):
    killed, written = killed_log["killed"], killed_log["written"]
    assert killed.stat().st_size == killed_log["sizes"][-1]  # the unflushed phase never reached the disk
    code, out, err = run_cli(capsys, "recover", str(killed))
    assert code == 0, err
    out_path = killed.with_name("killed.recovered.mcap")
    assert out_path.exists() and not out_path.with_name(out_path.name + ".part").exists()
    assert stamps_ns(out_path, "/" + ODOM_KEY) == written[ODOM_KEY]  # 150, decoded, in order
    assert stamps_ns(out_path, "/" + GOAL_KEY) == written[GOAL_KEY]  # 15
    assert "recovered 165 messages on 2 topics" in out
    assert f"last recovered log time: {log_cli.utc(T0 + 149 * 10 * MS)}" in out
    with open(out_path, "rb") as f:  # a finished file: summary, statistics, metadata
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 165
        assert {m.name: m.metadata for m in reader.iter_metadata()} == metadata()
        assert reader.get_header().profile == "ros2"
    code, out, _ = run_cli(capsys, "info", str(out_path), "--json")
    assert code == 0
    counts = {t["topic"]: t["count"] for t in json.loads(out)["topics"]}
    assert counts == {"/robot/odom": 150, "/robot/planning/goal": 15}


def test_info_on_the_unfinished_file_exits_2_with_the_recover_hint(killed_log, capsys):
    code, out, err = run_cli(capsys, "info", str(killed_log["killed"]))
    assert code == 2 and out == ""
    assert "truncated" in err and "trundle log recover" in err and "Traceback" not in err


@pytest.mark.parametrize("damage", ["cut_in_last_chunk", "cut_in_chunk_header", "corrupt_last_chunk", "zero_tail",
                                    "complete_file"])
def test_recover_stops_cleanly_at_the_first_bad_record(killed_log, damage, capsys):
    data = bytearray(killed_log["killed"].read_bytes())
    first_flush = killed_log["sizes"][0]  # phase 2's chunk starts here
    expect = {ODOM_KEY: 150, GOAL_KEY: 15}
    stop = killed_log["sizes"][-1]  # [bytes] where recovery stops
    if damage == "cut_in_last_chunk":
        del data[first_flush + 200:]
        expect, stop = {ODOM_KEY: 100, GOAL_KEY: 10}, first_flush
    elif damage == "cut_in_chunk_header":  # inside the 9-byte opcode and length
        del data[first_flush + 5:]
        expect, stop = {ODOM_KEY: 100, GOAL_KEY: 10}, first_flush
    elif damage == "corrupt_last_chunk":
        data[first_flush + 200:first_flush + 210] = bytes(10)
        expect, stop = {ODOM_KEY: 100, GOAL_KEY: 10}, first_flush
    elif damage == "zero_tail":  # a crash can leave allocated but unwritten blocks
        data += bytes(4096)
    else:
        data = bytearray(killed_log["complete"].read_bytes())
        expect, stop = {ODOM_KEY: 180, GOAL_KEY: 15}, None  # the data end: before the summary, after the last chunk
    src = killed_log["dir"] / f"{damage}.mcap"
    src.write_bytes(bytes(data))
    out_path = killed_log["dir"] / f"{damage}.out.mcap"
    code, out, err = run_cli(capsys, "recover", str(src), "--out", str(out_path))
    assert code == 0, err
    assert {k: len(stamps_ns(out_path, "/" + k)) for k in expect} == expect  # whole chunks only, none in part
    reason = {"cut_in_last_chunk": "incomplete chunk record, the file ends inside it (mcap.exceptions.EndOfFile)",
              "cut_in_chunk_header": "incomplete chunk record, the file ends inside it (struct.error",
              "corrupt_last_chunk": "corrupt chunk record (",  # a CRC or zstd error, whichever the damage trips first
              "zero_tail": "opcode 0 (zeros", "complete_file": "data_end reached"}[damage]
    stopped = next(line for line in out.splitlines() if line.startswith("stopped at byte"))
    assert reason in stopped
    if stop is not None:
        assert stopped.startswith(f"stopped at byte {stop} of {len(data)} ({len(data) - stop} bytes not recovered): ")


# ---- a real recorder process, SIGKILLed ----------------------------------------------------------------------------


def wait_listening(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        threading.Event().wait(0.05)
    pytest.fail(f"the recorder did not listen on port {port}")


def test_recover_after_sigkill_of_a_real_recorder(tmp_path, capsys):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_mcap = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "record", "--zenoh", endpoint, "--out", str(run_mcap)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    session = None
    try:
        wait_listening(port, proc)  # the recorder owns the endpoint; this test connects to it
        session = open_session(ZenohConfig(endpoint=endpoint), rendezvous=False)
        ready = threading.Event()
        token_sub = session.liveliness().declare_subscriber(alive_key("robot", "record"), lambda _s: ready.set(),
                                                            history=True)
        assert ready.wait(30), "the recorder did not announce itself"
        probe = session.declare_publisher(ODOM_KEY)
        deadline = time.monotonic() + 10
        while not probe.matching_status.matching:  # its subscriber is known here: the first sample is not lost
            assert time.monotonic() < deadline, "the recorder's subscriber never matched"
            threading.Event().wait(0.02)
        probe.undeclare()

        odom_pub = Publisher(session, ODOM_KEY, msgs.ODOMETRY)
        goal_pub = Publisher(session, GOAL_KEY, msgs.POSE_STAMPED)
        published: dict[str, list[tuple[int, float]]] = {ODOM_KEY: [], GOAL_KEY: []}  # (stamp [ns], wall time [s])

        def put(pub: Publisher, msg, key: str) -> None:
            wall = time.time()
            pub.put(msg)
            published[key].append((stamp_ns(msg), wall))

        loop = FixedRate(100.0)
        for _ in range(300):  # 3 s of odometry at 100 Hz
            put(odom_pub, msgs.odometry(time.time(), "odom", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0), ODOM_KEY)
            loop.sleep()
        last_odom = published[ODOM_KEY][-1][1]

        # Keep a 5 Hz topic going until the kill, and watch the file: it grows only when the recorder flushes.
        # Kill once FLUSH_PERIOD + 0.5 s have passed since the last odometry and two flushes happened after it.
        growths, size, deadline = 0, None, time.monotonic() + 20
        loop = FixedRate(5.0)
        while not (growths >= 2 and time.time() >= last_odom + FLUSH_PERIOD + 0.5):
            assert time.monotonic() < deadline, f"the recorder stopped flushing ({growths} flushes seen)"
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            put(goal_pub, msgs.pose_stamped(time.time(), "odom", 1.0, 0.0, 0.0), GOAL_KEY)
            now_size = run_mcap.stat().st_size if run_mcap.exists() else 0
            if time.time() > last_odom + 0.1:
                growths += size is not None and now_size > size
                size = now_size
            loop.sleep()
        killed_at = time.time()
        proc.kill()  # SIGKILL: no finish(), no summary, no footer
        proc.wait(timeout=10)
        token_sub.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        if session is not None:
            session.close()

    code, _, err = run_cli(capsys, "info", str(run_mcap))
    assert code == 2 and "trundle log recover" in err
    recovered = tmp_path / "recovered.mcap"
    code, out, err = run_cli(capsys, "recover", str(run_mcap), "--out", str(recovered))
    assert code == 0, err
    for key, sent in published.items():
        got = set(stamps_ns(recovered, "/" + key))  # decodes through mcap_ros2's DecoderFactory
        old_enough = {stamp for stamp, wall in sent if wall < killed_at - (FLUSH_PERIOD + 0.5)}
        assert old_enough, key
        assert old_enough <= got, f"{key}: {len(old_enough - got)} messages older than 1.5 s lost by the kill"
        assert got <= {stamp for stamp, _ in sent}
    assert len(set(stamps_ns(recovered, "/" + ODOM_KEY))) == 300
    with open(recovered, "rb") as f:  # every recovered message decodes, the recorder's own diagnostics too
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert {m.channel.topic for m in decoded} >= {"/" + ODOM_KEY, "/" + GOAL_KEY}
    assert "last recovered log time" in out


# ---- not an MCAP file -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("content", [b"hello, this is not a log\n" * 10, b"", b"\x89MCA"])
@pytest.mark.parametrize("command", ["info", "recover"])
def test_not_an_mcap_file_exits_2_with_a_message(tmp_path, capsys, content, command):
    path = tmp_path / "notes.mcap"
    path.write_bytes(content)
    code, out, err = run_cli(capsys, command, str(path))
    assert code == 2
    assert "Traceback" not in out + err
    expected = "not an MCAP file" if len(content) > 8 else ("empty file" if not content else "truncated")
    assert expected in err
    assert not (tmp_path / "notes.recovered.mcap").exists()


def test_missing_file_exits_2(tmp_path, capsys):
    for command in ("info", "recover"):
        code, _, err = run_cli(capsys, command, str(tmp_path / "absent.mcap"))
        assert code == 2 and "cannot read" in err
