"""Column-wise log reading (tools.logs.log_columns) against rosbags' message-by-message decoding of the same payloads.

Every column must equal, row by row, the field rosbags decodes; messages whose layouts differ (string lengths,
sequence lengths, the same size with a different layout) must land in their own groups; what cannot be laid out
must still decode (one by one) or be skipped with a logged error.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.interfaces import Nodetype

from tools.analysis.scenarios import read_run
from tools.logs.log_columns import LayoutError, decode_columns, read_columns
from tools.logs.mcap_log import McapSink
from trundle import msgs, topics


def flatten(store: Any, typename: str, obj: Any, prefix: str = "", out: dict | None = None,
            repeated: bool = False) -> dict[str, Any]:
    """{path: value} of a rosbags message; a path inside a sequence or an array of messages gives a list."""
    out = {} if out is None else out
    for name, (kind, spec) in store.fielddefs[typename][1]:
        value, path = getattr(obj, name), f"{prefix}{name}"
        if kind == Nodetype.NAME:
            flatten(store, spec, value, f"{path}.", out, repeated)
        elif kind == Nodetype.BASE:
            out.setdefault(path, []).append(value) if repeated else out.__setitem__(path, value)
        else:
            sub = spec[0]
            if sub[0] == Nodetype.BASE and sub[1][0] != "string":
                arr = np.asarray(value)
                out.setdefault(path, []).append(arr) if repeated else out.__setitem__(path, arr)
                continue
            if not value and sub[0] != Nodetype.NAME:
                out.setdefault(path, [])  # an empty sequence of strings (the leaves of messages are checked apart)
            for item in value:
                if sub[0] == Nodetype.NAME:
                    flatten(store, sub[1], item, f"{path}.", out, True)
                else:
                    out.setdefault(path, []).append(item)
    return out


def assert_columns_match(typename: str, messages: list[Any]) -> dict[str, np.ndarray]:
    store = msgs.typestore()
    payloads = [msgs.encode(m, typename) for m in messages]
    columns, loose = decode_columns(typename, payloads)
    assert loose == []
    for i, payload in enumerate(payloads):
        expected = flatten(store, typename, msgs.decode(payload, typename))
        assert set(expected) <= set(columns), set(expected) - set(columns)
        for path, value in expected.items():
            got = columns[path][i]
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(got), path
            else:
                np.testing.assert_array_equal(np.asarray(got), np.asarray(value), err_msg=f"{path} of message {i}")
    return columns


def test_odometry_columns_equal_rosbags_with_varying_frame_ids_and_nan():
    ms = [msgs.odometry(1.7e9 + 0.01 * i, "odom" if i % 3 else "map_frame", "base_link" * (1 + i % 2),
                        0.1 * i, -0.2 * i, 0.3 * i, 0.5, -0.1) for i in range(30)]
    ms[5].pose.pose.position.x = float("nan")
    ms[7].twist.covariance[:] = np.arange(36.0)
    columns = assert_columns_match(msgs.ODOMETRY, ms)
    assert columns["pose.covariance"].shape == (30, 36)
    assert columns["header.frame_id"].dtype.kind == "U"


def test_path_columns_stack_poses_and_differing_lengths_give_one_array_per_message():
    same = [msgs.path(10.0 + i, "odom", [(0.1 * k, 0.2 * k + i, 0.01 * k) for k in range(7)],
                      [0.05 * k for k in range(7)]) for i in range(4)]
    columns = assert_columns_match(msgs.PATH, same)
    assert columns["poses.pose.position.x"].shape == (4, 7)
    mixed = [msgs.path(10.0, "odom", [(k, k, 0.0) for k in range(n)]) for n in (3, 0, 5, 3)]
    columns = assert_columns_match(msgs.PATH, mixed)
    col = columns["poses.pose.position.y"]
    assert col.dtype == object and [len(row) for row in col] == [3, 0, 5, 3]


def test_joint_state_frame_wheel_ticks_twist_goal_columns_equal_rosbags():
    names = list(topics.WHEEL_JOINTS)
    assert_columns_match(msgs.JOINT_STATE, [msgs.joint_state(5.0 + i, names, position=[0.1 * i, -0.2 * i],
                                                             velocity=[6.0, 6.5 + i]) for i in range(9)])
    assert_columns_match(msgs.JOINT_STATE, [msgs.joint_state(5.0, names[: n], velocity=[1.0] * n) for n in (0, 1, 2)])
    assert_columns_match(msgs.CAN_FRAME, [msgs.can_frame(3.0 + i, 0x009 + 0x20 * (i % 2), bytes(range(i % 9)),
                                                         is_extended=bool(i % 2)) for i in range(20)])
    assert_columns_match(msgs.WHEEL_TICKS, [msgs.wheel_ticks(2.0, names, [40 * i, -41 * i], [i, 8191 - i],
                                                             [81920.0, 81920.0]) for i in range(6)])
    assert_columns_match(msgs.TWIST_STAMPED,
                         [msgs.twist_stamped(1.0 + i, "base_link", 0.3 * i, -0.1) for i in range(5)])
    assert_columns_match(msgs.POSE_STAMPED, [msgs.pose_stamped(1.0, "odom", 2.0, 1.0, math.pi / 2)])


def test_same_size_but_a_different_layout_is_split_not_misread():
    # frame_id "ab" + child "abcdef" and "abcdef" + child "ab": equal total size, strings at different offsets
    a = msgs.odometry(1.0, "ab", "abcdef", 1.0, 2.0, 0.5, 0.1, 0.2)
    b = msgs.odometry(2.0, "abcdef", "ab", 3.0, 4.0, 0.7, 0.3, 0.4)
    assert len(msgs.encode(a, msgs.ODOMETRY)) == len(msgs.encode(b, msgs.ODOMETRY))
    columns = assert_columns_match(msgs.ODOMETRY, [a, b, a, b])
    assert list(columns["child_frame_id"]) == ["abcdef", "ab", "abcdef", "ab"]


def test_a_sequence_in_a_sequence_is_refused_at_once():
    diag = msgs.diagnostic_array(1.0, [(msgs.OK, "control", "tracking", "posture", {"e_x": 0.1})])
    with pytest.raises(LayoutError, match="sequence inside a sequence"):
        decode_columns(msgs.DIAGNOSTIC_ARRAY, [msgs.encode(diag, msgs.DIAGNOSTIC_ARRAY)])


def test_truncated_payload_is_left_loose_and_the_rest_decode():
    good = [msgs.encode(msgs.twist_stamped(1.0 + i, "base_link", 0.1 * i, 0.0), msgs.TWIST_STAMPED) for i in range(4)]
    payloads = [*good[:2], good[2][:20], good[3]]
    columns, loose = decode_columns(msgs.TWIST_STAMPED, payloads)
    assert loose == [2]
    np.testing.assert_array_equal(columns["twist.linear.x"], [0.0, 0.1, 0.30000000000000004])


def write_log(path: Path, entries: list[tuple[str, str, bytes]]) -> None:
    sink = McapSink(path, {"trundle": {"test": "log_columns"}})
    for i, (key, typename, payload) in enumerate(entries):
        sink.write(key, typename, payload, 1_000 + i, 500 + i)
    sink.close()


def test_read_columns_reads_each_channel_with_times_and_keeps_going_past_bad_records(tmp_path, caplog):
    odom, diag, cmd = "robot/odom", "robot/diagnostics", "robot/cmd_vel"
    entries = []
    for i in range(5):
        entries.append((odom, msgs.ODOMETRY, msgs.encode(msgs.odometry(10.0 + i, "odom", "base_link", i, 0, 0, 0, 0),
                                                         msgs.ODOMETRY)))
        entries.append((diag, msgs.DIAGNOSTIC_ARRAY, msgs.encode(
            msgs.diagnostic_array(10.0 + i, [(msgs.OK, "bridge", "running", "bridge", {"loops": i})]),
            msgs.DIAGNOSTIC_ARRAY)))
    entries.insert(3, (odom, msgs.ODOMETRY, b"\x00\x01\x00\x00garbage"))
    big_endian = msgs.typestore().serialize_cdr(msgs.twist_stamped(3.0, "base_link", 0.25, 0.5), msgs.TWIST_STAMPED,
                                                little_endian=False)
    entries.append((cmd, msgs.TWIST_STAMPED, bytes(big_endian)))
    path = tmp_path / "run.mcap"
    write_log(path, entries)
    with caplog.at_level(logging.ERROR, logger="log"):
        channels = read_columns(path, [odom, diag, cmd, "robot/not_recorded"])
    assert set(channels) == {odom, diag, cmd}
    o = channels[odom]
    assert len(o) == 5 and list(o.columns["pose.pose.position.x"]) == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert list(o.stamp_ns()) == [(10 + i) * 1_000_000_000 for i in range(5)]
    assert o.log_time.tolist() == [e for e, (k, _t, p) in enumerate(entries, 1000) if k == odom and b"garbage" not in p]
    assert "does not decode" in caplog.text and "/robot/odom" in caplog.text
    d = channels[diag]
    assert d.messages is not None and [m.status[0].values[0].value for m in d.messages] == [str(i) for i in range(5)]
    c = channels[cmd]  # big-endian CDR has no layout here, but decodes message by message
    assert c.messages is not None and c.messages[0].twist.angular.z == 0.5


def test_a_run_recorded_by_a_killed_and_a_restarted_recorder_reads_as_one(tmp_path):
    """scenarios.read_run: run.mcap of a recorder killed mid-write (no summary: flushed chunks only) and run.1.mcap
    of its restart read as one channel per key, in the order written, as the launcher's case judge reads them."""
    odom = "robot/odom"

    def payload(i: int) -> bytes:
        return msgs.encode(msgs.odometry(10.0 + i, "odom", "base_link", float(i), 0, 0, 0, 0), msgs.ODOMETRY)

    killed = McapSink(tmp_path / "run.mcap", {"trundle": {"test": "killed"}})
    for i in range(6):
        killed.write(odom, msgs.ODOMETRY, payload(i), 1_000 + i, 500 + i)
    killed.flush()  # the chunks written before the kill ...
    killed.write(odom, msgs.ODOMETRY, payload(99), 2_000, 2_000)  # ... and one still in memory when it died
    (tmp_path / "killed.mcap").write_bytes((tmp_path / "run.mcap").read_bytes())  # the file as the kill left it
    write_log(tmp_path / "run.1.mcap", [(odom, msgs.ODOMETRY, payload(i)) for i in range(8, 11)])
    with pytest.raises(Exception):  # noqa: B017 - what the judge met before: a killed file does not open
        read_columns(tmp_path / "killed.mcap", [odom])
    channels = read_run([tmp_path / "killed.mcap", tmp_path / "run.1.mcap"], [odom, "robot/not_recorded"])
    assert set(channels) == {odom}
    assert list(channels[odom].columns["pose.pose.position.x"]) == [0, 1, 2, 3, 4, 5, 8, 9, 10]
    assert channels[odom].log_time.tolist() == [1000, 1001, 1002, 1003, 1004, 1005, 1000, 1001, 1002]
    killed.close()
