"""tools.runtime.viewer: trace downsampling, nearest-stamp pairing, pose error, and the Rerun logging path to a .rrd
file."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from stack.core.geometry import Pose2D
from tests.support.procs import Lines, free_port, listening_addresses
from tools.runtime import viewer
from trundle import msgs, topics
from trundle.transport import Counter

NS = 1_000_000_000
T0 = 1_700_000_000.0


# ---- trace downsampling -------------------------------------------------------------------------------------------


def test_downsample_keeps_first_last_and_spacing():
    pts = np.column_stack([np.arange(0.0, 1.0005, 0.001), np.zeros(1001)])  # 1 mm steps along x
    out = viewer.downsample_trace(pts, 0.01)
    np.testing.assert_array_equal(out[0], pts[0])
    np.testing.assert_array_equal(out[-1], pts[-1])
    gaps = np.hypot(*np.diff(out[:-1], axis=0).T)
    assert np.all(gaps >= 0.01 - 1e-12)
    assert 95 <= len(out) <= 102  # ~ 1 m / 1 cm, not the 1001 inputs


def test_downsample_measures_from_last_kept_point_not_previous_input():
    # Steps of 0.6 cm: each is below the 1 cm threshold, but every second one is 1.2 cm from the last kept point.
    pts = np.column_stack([np.arange(11) * 0.006, np.zeros(11)])
    out = viewer.downsample_trace(pts, 0.01)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.012, 0.024, 0.036, 0.048, 0.06])


def test_downsample_short_inputs_unchanged():
    assert viewer.downsample_trace(np.zeros((0, 2)), 0.1).shape == (0, 2)
    two = np.array([[0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(viewer.downsample_trace(two, 0.1), two)


def test_trace_skips_small_moves_but_ends_at_latest_point():
    trace = viewer.Trace(min_step=0.1, max_points=100)
    for x in (0.0, 0.05, 0.12, 0.15):
        trace.add(x, 0.0)
    np.testing.assert_allclose(trace.points(), [[0.0, 0.0], [0.12, 0.0], [0.15, 0.0]])
    trace.add(float("nan"), 1.0)  # ignored
    assert trace.version == 4
    np.testing.assert_allclose(trace.points()[-1], [0.15, 0.0])


def test_trace_stays_bounded_on_a_long_run():
    trace = viewer.Trace(min_step=0.01, max_points=200)
    theta = np.linspace(0.0, 20 * math.pi, 20_000)  # 10 laps of a 1 m radius circle, ~63 m
    for th in theta:
        trace.add(math.cos(th), math.sin(th))
    pts = trace.points()
    assert 50 <= len(pts) <= 201
    assert trace.min_step > 0.01  # it had to coarsen
    np.testing.assert_allclose(pts[0], [1.0, 0.0])
    np.testing.assert_allclose(pts[-1], [math.cos(theta[-1]), math.sin(theta[-1])])
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), 1.0)  # only real samples, no invented points


class StripLog:
    """A stand-in RecordingStream for what ViewerLog draws: the newest line strip per entity (latest-at, as the
    viewer shows it), cleared by rr.Clear, and how many points went out in all."""

    def __init__(self) -> None:
        self.strips: dict[str, np.ndarray] = {}
        self.points_sent = 0

    def log(self, path: str, archetype, static: bool = False) -> None:
        if isinstance(archetype, rr.Clear):
            self.strips.pop(path, None)
        elif isinstance(archetype, rr.LineStrips2D):
            pts = archetype.strips.as_arrow_array().flatten().flatten().to_numpy().reshape(-1, 2)
            self.strips[path] = pts
            self.points_sent += len(pts)

    def __getattr__(self, name: str):
        return lambda *args, **kwargs: None  # set_time, send_columns, ...


def test_a_trace_is_drawn_whole_from_a_base_and_a_tail_and_costs_a_fraction_of_re_logging_it():
    # each refresh logs only the tail (the points since the trace was last logged whole); together, base + tail are
    # always exactly the trace, through downsamplings, for a fraction of the points a whole re-log would send
    rec = StripLog()
    vlog = viewer.ViewerLog(rec, Counter(), refresh_every=5)  # type: ignore[arg-type]
    base, tail = viewer.GT_TRACE, f"{viewer.GT_TRACE}/{viewer.TRACE_TAIL}"
    whole_relog = 0
    for k in range(3500):  # 35 s at 100 Hz round a 1 m circle at 1.2 m/s: the trace downsamples twice
        th = 0.012 * k
        vlog.push(viewer.GROUND_TRUTH, msgs.odometry(T0 + 0.01 * k, "world", "base_link", math.cos(th),
                                                     math.sin(th), th + math.pi / 2, 1.2, 1.2))
        if k % 5 == 4:  # a 50 ms loop step; every fifth is a refresh
            vlog.step()
            if vlog._steps % vlog.refresh_every == 0:
                whole_relog += len(vlog.gt_trace)
                drawn = rec.strips[base] if tail not in rec.strips else np.vstack([rec.strips[base][:-1],
                                                                                   rec.strips[tail]])
                expected = vlog.gt_trace.points().astype(np.float32)  # Rerun keeps float32 positions
                # the base ends at the latest point of its time, the tail starts at the last kept one before it
                assert drawn[0].tolist() == expected[0].tolist() and drawn[-1].tolist() == expected[-1].tolist()
                assert {tuple(p) for p in expected.tolist()} <= {tuple(p) for p in drawn.tolist()}
    assert vlog.gt_trace.rebuilds >= 2
    assert rec.points_sent < whole_relog / 4, (rec.points_sent, whole_relog)


# ---- nearest-stamp pairing ----------------------------------------------------------------------------------------


def test_nearest_indices_ties_and_ends():
    ref = np.array([0, 10, 20, 30])
    q = np.array([-5, 4, 5, 6, 29, 100])
    assert viewer.nearest_indices(ref, q).tolist() == [0, 0, 0, 1, 3, 3]


def test_nearest_indices_exact_in_nanoseconds():
    base = 1_700_000_000 * NS
    ref = np.array([base, base + 2], dtype=np.int64)
    # float64 seconds cannot tell these apart; integer nanoseconds can.
    assert viewer.nearest_indices(ref, np.array([base + 1, base + 2], dtype=np.int64)).tolist() == [0, 1]


def test_nearest_indices_needs_references():
    with pytest.raises(ValueError):
        viewer.nearest_indices(np.array([], dtype=np.int64), np.array([1]))


def test_pairer_waits_for_the_later_reference():
    p = viewer.NearestPairer(max_dt_ns=50, horizon_ns=10_000)
    p.add_reference(100, "r100")
    p.add_query(107, "q107")
    assert p.pop_ready() == []  # r100 is nearest so far, but a later reference may be nearer
    assert p.pending == 1
    p.add_reference(110, "r110")
    assert p.pop_ready() == [(107, "q107", "r110")]
    assert (p.paired, p.unpaired, p.pending) == (1, 0, 0)


def test_pairer_rejects_pairs_beyond_max_dt_and_flushes_on_final():
    p = viewer.NearestPairer(max_dt_ns=5, horizon_ns=10_000)
    p.add_reference(100, "r")
    p.add_query(90, "far")  # 10 ns from the only reference
    p.add_query(99, "near")
    p.add_query(102, "after")  # no reference at or after it yet: a later one could be nearer
    assert p.pop_ready() == [(99, "near", "r")]
    assert p.unpaired == 1 and p.pending == 1
    p.add_reference(103, "r103")
    p.add_query(112, "tail")  # waits for a reference >= 112, which never comes
    assert p.pop_ready() == [(102, "after", "r103")]
    assert p.pop_ready(final=True) == []  # 112 is 9 ns from r103: unpaired
    assert (p.paired, p.unpaired, p.pending) == (2, 2, 0)


def test_pairer_memory_is_bounded():
    p = viewer.NearestPairer(max_dt_ns=10, horizon_ns=1_000)
    for t in range(0, 100_000, 10):  # ground truth only (no odometry)
        p.add_reference(t, t)
        p.pop_ready()
    assert p.references <= 1_000 // 10 + 1
    q = viewer.NearestPairer(max_dt_ns=10, horizon_ns=1_000)
    for t in range(0, 100_000, 10):  # odometry only (real robot, no ground truth)
        q.add_query(t, t)
        q.pop_ready()
    assert q.pending <= 1_000 // 10 + 1
    assert q.unpaired >= 9_000


def test_pairer_streaming_matches_batch_pairing():
    rng = np.random.default_rng(1)
    gt = np.cumsum(rng.integers(8, 12, 300)) * 1_000_000  # ~100 Hz, jittery
    odom = np.sort(rng.integers(gt[0], gt[-1], 250))
    p = viewer.NearestPairer(max_dt_ns=20_000_000, horizon_ns=2 * NS)
    got: list[tuple[int, int, int]] = []
    gi = 0
    for t in odom:  # ground truth arrives up to ~3 messages late relative to odometry
        while gi < len(gt) and gt[gi] <= t + 30_000_000:
            p.add_reference(int(gt[gi]), int(gt[gi]))
            gi += 1
        p.add_query(int(t), int(t))
        got += p.pop_ready()
    while gi < len(gt):
        p.add_reference(int(gt[gi]), int(gt[gi]))
        gi += 1
    got += p.pop_ready(final=True)
    expected = gt[viewer.nearest_indices(gt, odom)]
    assert [r for _, _, r in got] == expected.tolist()
    assert [q for q, _, _ in got] == odom.tolist()


# ---- pose error ---------------------------------------------------------------------------------------------------


def test_pose_error_norm_and_wrapped_heading():
    pos, heading = viewer.pose_error(Pose2D(4.0, 6.0, 3.1), Pose2D(1.0, 2.0, -3.1))
    assert pos == pytest.approx(5.0)
    assert heading == pytest.approx(6.2 - 2 * math.pi)  # -0.083, not +6.2
    assert viewer.pose_error(Pose2D(0, 0, -3.0), Pose2D(0, 0, 3.0))[1] == pytest.approx(2 * math.pi - 6.0)


def test_wheel_velocities_by_name_then_position():
    left, right = topics.WHEEL_JOINTS
    swapped = msgs.joint_state(T0, [right, left], velocity=[2.0, 1.0])
    assert viewer.wheel_velocities(swapped) == (1.0, 2.0)
    assert viewer.wheel_velocities(msgs.joint_state(T0, [], velocity=[3.0, 4.0])) == (3.0, 4.0)
    assert viewer.wheel_velocities(msgs.joint_state(T0, [left], velocity=[3.0])) is None


def test_stamp_in_nanoseconds_is_exact():
    assert msgs.to_nanoseconds(msgs.stamp(1.5)) == 1_500_000_000
    t = msgs.msg_class("builtin_interfaces/msg/Time")(sec=1_700_000_000, nanosec=999_999_999)
    assert msgs.to_nanoseconds(t) == 1_700_000_000_999_999_999


# ---- process shell ------------------------------------------------------------------------------------------------


def test_web_viewer_command_binds_loopback():
    cmd = viewer.web_viewer_command("rerun", 9090, "rerun+http://127.0.0.1:9876/proxy")
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert "0.0.0.0" not in " ".join(cmd)


def test_port_free_detects_a_listener():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert not viewer.port_free(s.getsockname()[1])


def test_main_rejects_missing_output_directory(tmp_path):
    assert viewer.main(["--out", str(tmp_path / "missing" / "run.rrd")]) == 2


# ---- logging path -------------------------------------------------------------------------------------------------


def _scalars(store, entity: str) -> tuple[np.ndarray, np.ndarray]:
    stamps, values = [], []
    for chunk in store.stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        stamps += rb.column(names.index(viewer.TIMELINE)).cast(pa.int64()).to_pylist()
        values += [v[0] for v in rb.column(names.index("Scalars:scalars")).to_pylist()]
    order = np.argsort(stamps)
    return np.asarray(stamps)[order], np.asarray(values)[order]


def test_logging_path_writes_a_complete_rrd(tmp_path: Path):
    out = tmp_path / "run.rrd"
    rec, uri = viewer.open_recording(out)
    assert uri is None
    counters = Counter()
    origin = Pose2D(1.0, 2.0, math.pi / 2)  # odom frame origin in world
    vlog = viewer.ViewerLog(rec, counters, origin, refresh_every=3)
    left, right = topics.WHEEL_JOINTS
    n = 40
    for k in range(n):
        t = T0 + 0.01 * k
        x_odom = 0.01 * k
        # Ground truth in world: the odom point (x, 0) is (1, 2 + x) in world, heading pi/2 + 0.
        vlog.push(viewer.GROUND_TRUTH, msgs.odometry(t, "world", "base_link", 1.0, 2.0 + x_odom, math.pi / 2, 1, 0))
        # Odometry 3 ms later, 0.02 m ahead and 0.1 rad off.
        vlog.push(viewer.ODOM, msgs.odometry(t + 0.003, "odom", "base_link", x_odom + 0.02, 0.0, 0.1, 1.0, 0.0))
        vlog.push(viewer.WHEEL_STATE, msgs.joint_state(t, [left, right], position=[0, 0], velocity=[20.0, 21.0]))
        vlog.push(viewer.WHEEL_CMD, msgs.joint_state(t, [left, right], velocity=[20.5, 21.5]))
        vlog.push(viewer.CMD_VEL, msgs.twist_stamped(t, "base_link", 1.0, 0.2))
        if k % 10 == 0:
            vlog.push(viewer.GOAL, msgs.pose_stamped(t, "odom", 2.0, 1.0, math.pi / 2))
            vlog.push(viewer.PATH, msgs.path(t, "odom", [(0, 0, 0), (1, 0.5, 0.5), (2, 1, math.pi / 2)]))
        if k % 7 == 6:
            vlog.step()
    vlog.step(final=True)
    viewer.close_recording(rec, out)

    assert out.is_file() and out.stat().st_size > 0
    snap = counters.snapshot()
    assert snap["ground_truth"] == n and snap["odom"] == n
    assert snap["goals"] == 1 and snap["paths"] == 1  # republished but unchanged: logged once
    assert vlog.pairer.paired == n and vlog.pairer.unpaired == 0

    reader = RrdReader(out)
    assert len(reader.recordings()) == 1
    assert reader.recordings()[0].application_id == viewer.APP_ID
    assert len(reader.blueprints()) == 1
    store = reader.store()  # needs the footer: fails on a truncated or unfinalized file
    paths = set(store.schema().entity_paths())
    expected = {viewer.GT_TRACE, viewer.GT_POSE, viewer.ODOM_TRACE, viewer.ODOM_POSE, viewer.GOAL_ARROW,
                viewer.GOAL_POINT, viewer.PATH_STRIP, viewer.POS_ERROR, viewer.HEADING_ERROR,
                *viewer.WHEEL_SERIES.values(), *viewer.TWIST_SERIES.values()}
    assert {"/" + p for p in expected} <= paths
    assert all(p.startswith(("/map", "/plots")) for p in paths)
    timelines = {t for chunk in store.stream() for t in chunk.timeline_names}
    assert timelines == {viewer.TIMELINE}  # header stamps only, no wall-clock log_time/log_tick

    stamps, pos_err = _scalars(store, "/" + viewer.POS_ERROR)
    assert len(pos_err) == n
    np.testing.assert_allclose(pos_err, 0.02, atol=1e-9)  # ground truth shown in odom through the origin
    assert stamps[0] == msgs.to_nanoseconds(msgs.stamp(T0 + 0.003))
    _, heading_err = _scalars(store, "/" + viewer.HEADING_ERROR)
    np.testing.assert_allclose(heading_err, 0.1, atol=1e-9)
    _, left_cmd = _scalars(store, "/" + viewer.WHEEL_SERIES["left", "commanded"])
    np.testing.assert_allclose(left_cmd, 20.5)
    _, right_meas = _scalars(store, "/" + viewer.WHEEL_SERIES["right", "measured"])
    np.testing.assert_allclose(right_meas, 21.0)
    assert len(right_meas) == n


def test_a_live_recording_has_no_index_yet_reads_whole_and_is_marked_closed(tmp_path: Path):
    """Live mode writes no chunk index (its memory would grow a row per chunk, rerun-io/rerun#12623): the file is
    read whole, and only a clean close marks it; the mark carries the logging stats."""
    out, cut = tmp_path / "run.rrd", tmp_path / "cut.rrd"
    rec, _ = viewer.open_recording(out, index=False)
    vlog = viewer.ViewerLog(rec, Counter(), refresh_every=2)
    for k in range(20):
        vlog.push(viewer.GROUND_TRUTH, msgs.odometry(T0 + 0.01 * k, "world", "base_link", 0.01 * k, 0, 0, 1, 0))
        vlog.push(viewer.ODOM, msgs.odometry(T0 + 0.01 * k, "odom", "base_link", 0.01 * k, 0, 0, 1, 0))
    vlog.step(final=True)
    viewer.close_recording(rec, out, vlog.stats())
    with pytest.warns(Warning, match="no footer"):
        reader = RrdReader(out)
    with pytest.raises(RuntimeError, match="no footer"):
        reader.store()  # no index: the lazy store refuses
    store = reader.stream().collect()
    _, pos_err = _scalars(store, "/" + viewer.POS_ERROR)
    assert len(pos_err) == 20
    assert viewer.closed_stats(out) == vlog.stats() and vlog.stats()["pose_pairs"] == 20

    rec, _ = viewer.open_recording(cut, index=False)  # flushed but never closed: a killed viewer's file
    rec.log(viewer.GT_POSE, rr.Points2D([[0.0, 0.0]]))
    rec.flush(timeout_sec=10.0)
    assert "/" + viewer.GT_POSE in set(RrdReader(cut).stream().collect().schema().entity_paths())
    assert viewer.closed_stats(cut) is None
    rec.disconnect()


# ---- file mode ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("emu, loc", [((0, 0, 0), (0, 0, 0)), ((1.0, 2.0, 0.5), (1.0, 2.0, 0.5)),
                                      ((1.0, 2.0, math.pi / 2), (0, 0, 0)), ((0.3, -1.0, 2.0), (1.0, 0.5, -1.0))])
def test_odom_origin_maps_the_start_pose_given_to_odometry_onto_the_emulators(emu, loc):
    origin = viewer.odom_origin(list(emu), list(loc))
    # the robot's start, expressed in odom (loc), put into world through the origin, is the emulator's start
    c, s = math.cos(origin.theta), math.sin(origin.theta)
    world = (origin.x + c * loc[0] - s * loc[1], origin.y + s * loc[0] + c * loc[1], origin.theta + loc[2])
    assert world[0] == pytest.approx(emu[0], abs=1e-12) and world[1] == pytest.approx(emu[1], abs=1e-12)
    assert math.remainder(world[2] - emu[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_file_mode_logs_a_recorded_mcap_like_live_mode(tmp_path: Path):
    from tools.logs.mcap_log import McapSink

    log = tmp_path / "run.mcap"
    sink = McapSink(log, {"config": {"config": '{"emulator": {"initial_pose": [1.0, 2.0, 1.5707963267948966]},'
                                               ' "localization": {"initial_pose": [0.0, 0.0, 0.0]}}'}})
    n = 300
    for k in range(n):
        t = T0 + 0.01 * k
        ns_ = round(t * NS)
        gt = msgs.odometry(t, "world", "base_link", 1.0, 2.0 + 0.01 * k, math.pi / 2, 1, 0)
        od = msgs.odometry(t, "odom", "base_link", 0.01 * k + 0.02, 0.0, 0.0, 1.0, 0.0)
        sink.write("sim/robot/ground_truth", msgs.ODOMETRY, msgs.encode(gt, msgs.ODOMETRY), ns_, ns_)
        sink.write("robot/odom", msgs.ODOMETRY, msgs.encode(od, msgs.ODOMETRY), ns_ + 1, ns_ + 1)
    sink.close()
    out = tmp_path / "view.rrd"
    assert viewer.main([str(log), "--out", str(out)]) == 0
    store = RrdReader(out).store()
    _, pos_err = _scalars(store, "/" + viewer.POS_ERROR)
    assert len(pos_err) == n  # every odometry sample paired with its ground truth
    np.testing.assert_allclose(pos_err, 0.02, atol=1e-9)  # ground truth put into odom through the recorded origin


def test_file_mode_refuses_a_missing_file_and_live_needs_an_output(tmp_path):
    assert viewer.main([str(tmp_path / "none.mcap")]) == 2
    assert viewer.main(["--live"]) == 2


def test_reference_footprint_control_error_overruns_and_the_text_log_are_logged(tmp_path: Path):
    out = tmp_path / "run.rrd"
    rec, _ = viewer.open_recording(out)
    counters = Counter()
    vlog = viewer.ViewerLog(rec, counters, refresh_every=2)
    states = ["waiting_for_trajectory", "tracking", "tracking", "stale_odometry", "tracking"]
    for k, state in enumerate(states):
        t = T0 + 0.02 * k
        vlog.push(viewer.GROUND_TRUTH, msgs.odometry(t, "world", "base_link", 0.1 * k, 0.0, 0.0, 1, 0))
        vlog.push(viewer.REFERENCE, msgs.odometry(t, "odom", "base_link", 0.1 * k + 0.05, 0.0, 0.0, 1, 0))
        vlog.push(viewer.CONTROL_STATUS, msgs.diagnostic_array(t, [(msgs.OK, "control", state, "nonlinear",
                                                                    {"error": f"{0.05 * (5 - k):.6f}"})]))
        vlog.push(viewer.DIAGNOSTICS, msgs.diagnostic_array(t, [(msgs.OK, "bridge", "running", "bridge",
                                                                 {"overruns": k})]))
        vlog.step()
    vlog.push(viewer.MOTOR_STATUS, msgs.diagnostic_array(T0 + 1, [(msgs.ERROR, "left_wheel_joint",
                                                                   "WATCHDOG_TIMER_EXPIRED", "0", {})]))
    vlog.push(viewer.DIAGNOSTICS, msgs.diagnostic_array(T0 + 1, [(msgs.WARN, "control", "stopped", "control", {})]))
    vlog.step(final=True)
    viewer.close_recording(rec, out)
    # state changes: start->waiting, ->tracking, ->stale, ->tracking; plus one motor error and one warning
    assert counters.snapshot()["log_lines"] == 4 + 2
    store = RrdReader(out).store()
    paths = set(store.schema().entity_paths())
    assert {"/" + p for p in (viewer.REF_POSE, viewer.REF_TRACE, viewer.FOOTPRINT, viewer.TRACKING_ERROR,
                              viewer.OVERRUNS + "/bridge", viewer.TEXT_LOG)} <= paths
    _, err = _scalars(store, "/" + viewer.TRACKING_ERROR)
    np.testing.assert_allclose(err, [0.25, 0.2, 0.15, 0.1, 0.05])
    _, overruns = _scalars(store, "/" + viewer.OVERRUNS + "/bridge")
    np.testing.assert_allclose(overruns, [0, 1, 2, 3, 4])


def test_live_web_mode_serves_on_loopback_only_and_stops_cleanly(tmp_path: Path):
    """`trundle view --web` live, as a process: the gRPC relay (RelayServerSink, its history bounded) and the
    bundled web viewer both listen on 127.0.0.1 alone, the page is served, and SIGTERM leaves a cleanly closed file."""
    out, web, grpc = tmp_path / "live.rrd", free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "view", "--out", str(out), "--web", "--web-port",
                             str(web), "--grpc-port", str(grpc), "--web-history", "16MiB", "--zenoh",
                             f"tcp/127.0.0.1:{free_port()}"], text=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        lines = Lines(proc)
        lines.wait_for(f"web viewer on http://127.0.0.1:{web}", 60.0)
        deadline, page = time.monotonic() + 30.0, b""
        while time.monotonic() < deadline and not page:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2.0) as r:
                    page = r.read()
            except OSError:
                time.sleep(0.3)  # the web server is still starting: ask again
        assert b"<html" in page.lower()
        assert listening_addresses(web) == {"0100007F"} and listening_addresses(grpc) == {"0100007F"}
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert viewer.closed_stats(out) is not None

