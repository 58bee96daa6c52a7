"""End to end: `trundle run` launches the real processes on the default (Zenoh loopback) CAN bus.

Asserts the emulated robot's ground truth ends within 5 cm and 3 degrees of the goal, odometry agrees with ground
truth within 2 cm all along the run, the MCAP file holds every topic with messages that decode through the mcap
library's ROS 2 decoder, and no process of the run is left behind.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.support.logs import read_mcap
from tests.support.procs import free_port, processes_mentioning
from tools.runtime import viewer
from trundle import topics

pytestmark = pytest.mark.e2e


def yaw(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


@pytest.fixture(scope="module")
def run_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run(
        [sys.executable, "-m", "trundle", "run", "--zenoh", endpoint, "--out-dir", str(out)],
        capture_output=True, text=True, timeout=180,
    )
    run_dirs = sorted(out.iterdir())
    return proc, endpoint, run_dirs


def test_run_succeeds_and_leaves_files(run_result):
    proc, endpoint, run_dirs = run_result
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    assert len(run_dirs) == 1
    for name in ("run.mcap", "run.rrd", "summary.json", "config.json"):
        assert (run_dirs[0] / name).stat().st_size > 0, name
    assert "trundle run summary" in proc.stdout
    assert "odometry live" in proc.stderr  # the goal went out once the measurement path had no backlog
    assert processes_mentioning(endpoint) == []
    # no axis dropped out, not even while the stack was starting (the bridge feeds the armed axes' watchdogs from
    # the moment it arms them, whatever the other processes starting beside it are doing)
    summary = json.loads((run_dirs[0] / "summary.json").read_text())
    assert summary["stalls"] == {}, summary["stalls"]
    assert "watchdog expired" not in (run_dirs[0] / "logs" / "emu.log").read_text()
    # the viewer stopped cleanly, having paired odometry with ground truth all along
    closed = viewer.closed_stats(run_dirs[0] / "run.rrd")
    assert closed is not None and closed["pose_pairs"] > 100, closed
    assert "write_footer" not in (run_dirs[0] / "logs" / "view.log").read_text()  # the expected warning silenced


@pytest.fixture(scope="module")
def recorded(run_result):
    _, _, run_dirs = run_result
    return read_mcap(run_dirs[0] / "run.mcap")


def test_mcap_holds_every_topic_decoded(recorded):
    expected = {f"/robot/{t.key}" for t in topics.ROBOT_TOPICS} | {f"/sim/robot/{t.key}" for t in topics.SIM_TOPICS}
    expected.discard(f"/robot/{topics.REFERENCE_PATH.key}")  # a goal run sends none; the scenario runs do
    expected.discard(f"/robot/{topics.REFERENCE.key}")  # the default regulator tracks no trajectory; trackers do
    missing = expected - set(recorded)
    assert not missing, f"topics missing from the MCAP file: {sorted(missing)}"
    for topic in expected:
        assert len(recorded[topic]) > 0
    # decoded payloads are real messages with stamps, not opaque bytes
    assert len(recorded["/robot/can/rx"][0][1].frames) > 0 and recorded["/robot/can/rx"][0][1].frames[0].dlc <= 8
    assert len(recorded["/robot/wheels/ticks"][-1][1].shadow_count) == 2
    assert len(recorded["/robot/odom"]) > 500  # 100 Hz over a run of several seconds


def test_ground_truth_ends_at_the_goal(run_result, recorded):
    _, _, run_dirs = run_result
    goal = json.loads((run_dirs[0] / "config.json").read_text())["scenario"]["goal"]
    final = recorded["/sim/robot/ground_truth"][-1][1].pose.pose
    err = math.hypot(final.position.x - goal[0], final.position.y - goal[1])
    heading = abs(math.remainder(yaw(final.orientation) - goal[2], 2 * math.pi))
    assert err < 0.05, f"final position error {err:.4f} m"
    assert heading < math.radians(3.0), f"final heading error {math.degrees(heading):.2f} deg"


def test_odometry_agrees_with_ground_truth(recorded):
    def series(topic):
        rows = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.pose.pose.position.x, m.pose.pose.position.y)
                for _, m in recorded[topic]]
        return np.array(rows)

    truth, odom = series("/sim/robot/ground_truth"), series("/robot/odom")
    idx = np.clip(np.searchsorted(truth[:, 0], odom[:, 0]), 1, len(truth) - 1)
    # nearest ground-truth sample in stamp for every odometry message
    nearer = np.where(np.abs(truth[idx - 1, 0] - odom[:, 0]) < np.abs(truth[idx, 0] - odom[:, 0]), idx - 1, idx)
    gap = np.abs(truth[nearer, 0] - odom[:, 0])
    err = np.hypot(truth[nearer, 1] - odom[:, 1], truth[nearer, 2] - odom[:, 2])
    assert np.max(gap) < 0.02
    assert np.max(err) < 0.02, f"odometry vs ground truth up to {np.max(err):.4f} m"


def test_mirrored_left_motor_is_a_config_change(tmp_path):
    # A left motor mounted mirrored: the emulator's plant, the bridge's commands and odometry must all agree, on a
    # goal that turns both ways on the way (the default run, with the viewer, is test_run_succeeds_and_leaves_files).
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run(
        [sys.executable, "-m", "trundle", "run", "--zenoh", endpoint, "--out-dir", str(tmp_path),
         "--goal", "0.8,0.4,-0.5", "--viewer", "off", "--set", "robot.left.direction=-1"],
        capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(next(tmp_path.iterdir()).joinpath("summary.json").read_text())
    assert summary["goal_position_error_m"] < 0.05
    assert summary["odom_vs_truth_position_m"] < 0.02


def test_mcap_metadata_records_revision_host_and_every_components_config(run_result):
    _, _, run_dirs = run_result
    with open(run_dirs[0] / "run.mcap", "rb") as f:
        metadata = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert metadata["trundle"]["git_revision"] and metadata["trundle"]["host"] and metadata["trundle"]["start_time"]
    launched = json.loads((run_dirs[0] / "config.json").read_text())
    for name in ("emu", "bridge", "localization", "planning", "control", "view", "record"):
        assert json.loads(metadata[f"config/{name}"]["config"]) == launched, name  # what each process ran with


def test_rerun_opens_the_mcap_every_channel_decoded_semantically(run_result, tmp_path):
    """`rerun mcap convert` (the Rerun CLI bundled with rerun-sdk) turns every channel into entities through its ROS 2
    decoders alone (the raw fallback is disabled), and the .rrd it writes verifies."""
    _, _, run_dirs = run_result
    rerun_cli = Path(sys.executable).parent / "rerun"
    rrd = tmp_path / "converted.rrd"
    proc = subprocess.run([str(rerun_cli), "mcap", "convert", str(run_dirs[0] / "run.mcap"), "-o", str(rrd),
                           "-d", "ros2msg", "-d", "ros2_reflection", "--disable-raw-fallback"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(run_dirs[0] / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    for channel in summary.channels.values():
        assert f"    {channel.topic}," in proc.stderr + proc.stdout, channel.topic
    verify = subprocess.run([str(rerun_cli), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0 and "verified without error" in verify.stdout + verify.stderr
