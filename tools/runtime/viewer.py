"""Viewer process: logs the run into a Rerun recording (.rrd), optionally serving the web viewer on 127.0.0.1 only.

Live from the running stack or from a recorded MCAP, through the same `ViewerLog`: a 2D map in frame odom, time series
of wheels, twist, odometry error and overruns, and a text log; one thread drives the Rerun SDK.
Details: docs/tools.md#viewer
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import warnings
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from stack.core.geometry import Pose2D, wrap_angle
from tools.logs.mcap_log import iter_decoded, read_metadata, recorded_config
from trundle import msgs, topics
from trundle.component import Component, run_main, stop_on_signals
from trundle.config import Config
from trundle.transport import Counter, Inbox

DESCRIPTION = """\
Viewer process: logs the run into a Rerun recording (.rrd), optionally serving the web viewer on 127.0.0.1 only.

Live (no FILE) it subscribes to the running stack; file mode (`trundle view FILE.mcap`) feeds a recorded log, in log
order, into an indexed .rrd. Either marks a cleanly closed file with the `trundle_closed` recording property. Time
is the `stamp` timeline, from the message header stamps.

What is logged (entity paths):

* map/... (2D view, in the odometry frame odom): the ground-truth and odometry traces, the current poses as arrows,
  the planned goal and path, the reference trajectory being tracked (map/reference: trace and current pose) and the
  robot's footprint at the ground-truth pose (map/ground_truth/footprint). Ground truth (frame world) is placed in
  odom by the two start poses (emulator.initial_pose, localization.initial_pose).
* plots/... (time series): wheel speeds measured vs commanded per wheel [rad/s], body twist v [m/s] and omega
  [rad/s] commanded vs odometry, the odometry pose error against ground truth (position error norm [m], wrapped
  heading error [rad]), the error the controller acts on (plots/control/error [m], from control/status) and each
  process's loop overruns (plots/overruns/<process>, cumulative, from diagnostics).
* log (text): control state changes, and every diagnostics or motor status entry at WARN or ERROR.

Web viewer (--viewer web): served on 127.0.0.1 only (--web-port, reading from the gRPC server on --grpc-port, which
keeps --web-history of data for a viewer that connects late); the recording goes on if the web viewer exits.
Details: docs/tools.md#viewer
"""

log = logging.getLogger("view")

APP_ID = "trundle"
CLOSED = "trundle_closed"  # recording property sent on a clean close
WEB_HISTORY = "64MiB"  # what the gRPC server keeps for a late web viewer
TIMELINE = "stamp"
LOOPBACK = "127.0.0.1"
LOOP_HZ = 20.0
REFRESH_HZ = 4.0  # rate at which traces are re-logged and time series are sent (as one chunk per series)
REFRESH_EVERY = max(1, round(LOOP_HZ / REFRESH_HZ))  # loop steps between refreshes
TRACE_MIN_STEP = 0.005  # [m] trace points closer than this to the previous kept one are skipped
TRACE_MAX_POINTS = 2000  # beyond this, the step doubles and the trace is downsampled with it
TRACE_TAIL_POINTS = 200  # a trace is logged whole again once its tail (logged at each refresh) has this many points
TRACE_TAIL = "tail"  # child entity of a trace: its points since it was last logged whole
PAIR_MAX_DT = 0.05  # [s] odometry and ground truth further apart in stamp are not compared
PAIR_HORIZON = 2.0  # [s] how long unmatched messages are kept waiting for a partner
# Samples Zenoh keeps per stream until the loop takes them: 10 s of a 100 Hz stream, far beyond any pause of the
# loop. Not more: a ring's slots are allocated at once and first touched as it wraps (`Inbox`); at 10,000 the
# viewer's RSS rose 15 MB over the first three minutes of every run and was still rising after ten.
INBOX_CAPACITY = 1000
ARROW_LENGTH = 0.15  # [m]
NS = 1_000_000_000

# Streams the subscribers feed, in the order they are processed each step.
GROUND_TRUTH = "ground_truth"
ODOM = "odom"
GOAL = "goal"
PATH = "path"
WHEEL_STATE = "wheel_state"
WHEEL_CMD = "wheel_cmd"
CMD_VEL = "cmd_vel"
REFERENCE = "reference"
CONTROL_STATUS = "control_status"
DIAGNOSTICS = "diagnostics"
MOTOR_STATUS = "motor_status"
STREAMS = (GROUND_TRUTH, ODOM, GOAL, PATH, WHEEL_STATE, WHEEL_CMD, CMD_VEL, REFERENCE, CONTROL_STATUS, DIAGNOSTICS,
           MOTOR_STATUS)

# Entity paths.
MAP = "map"
GT_TRACE, GT_POSE = "map/ground_truth/trace", "map/ground_truth/pose"
ODOM_TRACE, ODOM_POSE = "map/odom/trace", "map/odom/pose"
GOAL_ARROW, GOAL_POINT = "map/goal/arrow", "map/goal/point"
PATH_STRIP = "map/path"
WHEEL_SERIES = {(side, kind): f"plots/wheel_speed/{side}/{kind}"
                for side in ("left", "right") for kind in ("measured", "commanded")}
TWIST_SERIES = {(q, src): f"plots/twist/{q}/{src}" for q in ("v", "omega") for src in ("cmd", "odom")}
POS_ERROR, HEADING_ERROR = "plots/pose_error/position", "plots/pose_error/heading"
REF_TRACE, REF_POSE = "map/reference/trace", "map/reference/pose"
FOOTPRINT = "map/ground_truth/footprint"
TRACKING_ERROR = "plots/control/error"
OVERRUNS = "plots/overruns"  # one series per process below it
TEXT_LOG = "log"
FOOTPRINT_LENGTH = 0.40  # [m] drawn body outline, centred on base_link
FOOTPRINT_MARGIN = 0.05  # [m] added to the wheel separation for the outline's width

GREEN, ORANGE, RED, BLUE, GREY = (40, 180, 70), (240, 140, 20), (220, 40, 40), (50, 110, 230), (150, 150, 150)


# ---- pure pieces --------------------------------------------------------------------------------------------------


def downsample_trace(points: np.ndarray, min_step: float) -> np.ndarray:
    """Keep the first point, every point at least `min_step` from the last kept one, and always the last point."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) <= 2:
        return pts.copy()
    keep = [0]
    last = pts[0]
    for i in range(1, len(pts) - 1):
        if math.hypot(pts[i, 0] - last[0], pts[i, 1] - last[1]) >= min_step:
            keep.append(i)
            last = pts[i]
    keep.append(len(pts) - 1)
    return pts[keep]


class Trace:
    """A growing polyline of bounded size, built incrementally (O(1) amortised per point).

    A point is kept when it is at least `min_step` from the last kept one; the newest point always ends the strip, so
    the trace reaches the current pose. When more than `max_points` are kept, `min_step` doubles and the kept points
    are downsampled with it (about every other one goes), so a long run costs at most `max_points` per refresh.
    """

    def __init__(self, min_step: float = TRACE_MIN_STEP, max_points: int = TRACE_MAX_POINTS) -> None:
        if not min_step > 0 or max_points < 2:
            raise ValueError("Trace needs min_step > 0 and max_points >= 2")
        self.min_step = min_step
        self.max_points = max_points
        self._kept: list[tuple[float, float]] = []
        self._latest: tuple[float, float] | None = None
        self.version = 0  # bumped by every add; a logger compares it to what it last logged
        self.rebuilds = 0  # bumped by every downsampling: the kept points before it are no longer the same

    def add(self, x: float, y: float) -> None:
        if not (math.isfinite(x) and math.isfinite(y)):
            return
        self._latest = (x, y)
        self.version += 1
        if not self._kept or math.hypot(x - self._kept[-1][0], y - self._kept[-1][1]) >= self.min_step:
            self._kept.append((x, y))
            while len(self._kept) > self.max_points:
                self.min_step *= 2.0
                self.rebuilds += 1
                self._kept = [(float(px), float(py)) for px, py in downsample_trace(np.asarray(self._kept),
                                                                                   self.min_step)]

    def points(self) -> np.ndarray:
        pts = list(self._kept)
        if self._latest is not None and (not pts or pts[-1] != self._latest):
            pts.append(self._latest)
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    def since(self, kept: int) -> np.ndarray:
        """The polyline from kept point `kept - 1` (the last of an earlier `points()`) to the latest point: what was
        added since, joined to what was drawn then. Valid while `rebuilds` is unchanged."""
        pts = self._kept[max(kept - 1, 0):]
        if self._latest is not None and (not pts or pts[-1] != self._latest):
            pts = [*pts, self._latest]
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    @property
    def kept(self) -> int:
        return len(self._kept)

    def __len__(self) -> int:
        tail = self._latest is not None and (not self._kept or self._kept[-1] != self._latest)
        return len(self._kept) + int(tail)


def nearest_indices(ref_stamps: np.ndarray, query_stamps: np.ndarray) -> np.ndarray:
    """Index into sorted, non-empty `ref_stamps` of the stamp nearest each query stamp (a tie goes to the earlier)."""
    ref = np.asarray(ref_stamps)
    q = np.asarray(query_stamps)
    if ref.size == 0:
        raise ValueError("nearest_indices needs at least one reference stamp")
    right = np.searchsorted(ref, q, side="left").clip(0, ref.size - 1)
    left = (right - 1).clip(0, ref.size - 1)
    # Compare in the stamps' own dtype (int64 ns stays exact); at the ends left == right.
    pick_right = (ref[right] - q) < (q - ref[left])
    return np.where(pick_right, right, left)


def pose_error(estimate: Pose2D, truth: Pose2D) -> tuple[float, float]:
    """Position error norm [m] and heading error estimate - truth wrapped to (-pi, pi] [rad]."""
    return math.hypot(estimate.x - truth.x, estimate.y - truth.y), wrap_angle(estimate.theta - truth.theta)


class NearestPairer:
    """Pairs each query (odometry) with the reference (ground truth) nearest in stamp, as soon as that is known.

    A query is ready once a reference stamped at or after it has arrived (later references can only be farther, as
    long as each stream's stamps increase), or when `pop_ready(final=True)` is called. Pairs further apart than
    `max_dt_ns` are not returned and count as `unpaired`, as do queries that waited longer than `horizon_ns` (no ground
    truth, e.g. on the real robot). References too old to pair with any pending or future query are pruned.
    """

    def __init__(self, max_dt_ns: int, horizon_ns: int) -> None:
        self.max_dt_ns = int(max_dt_ns)
        self.horizon_ns = int(horizon_ns)
        self._ref_t: list[int] = []
        self._ref_v: list[Any] = []
        self._q_t: list[int] = []
        self._q_v: list[Any] = []
        self._last_popped: int | None = None
        self._newest_q: int | None = None
        self.paired = 0
        self.unpaired = 0

    def add_reference(self, t_ns: int, value: Any) -> None:
        i = bisect.bisect_right(self._ref_t, t_ns)
        self._ref_t.insert(i, t_ns)
        self._ref_v.insert(i, value)

    def add_query(self, t_ns: int, value: Any) -> None:
        i = bisect.bisect_right(self._q_t, t_ns)
        self._q_t.insert(i, t_ns)
        self._q_v.insert(i, value)
        self._newest_q = t_ns if self._newest_q is None else max(self._newest_q, t_ns)

    @property
    def pending(self) -> int:
        return len(self._q_t)

    @property
    def references(self) -> int:
        return len(self._ref_t)

    def pop_ready(self, final: bool = False) -> list[tuple[int, Any, Any]]:
        """(query stamp, query value, nearest reference value) for every query whose nearest reference is known."""
        out: list[tuple[int, Any, Any]] = []
        if self._ref_t:
            n_ready = len(self._q_t) if final else bisect.bisect_right(self._q_t, self._ref_t[-1])
            if n_ready:
                ready_t = np.asarray(self._q_t[:n_ready], dtype=np.int64)
                idx = nearest_indices(np.asarray(self._ref_t, dtype=np.int64), ready_t)
                for k, j in enumerate(idx):
                    if abs(self._ref_t[j] - int(ready_t[k])) <= self.max_dt_ns:
                        out.append((int(ready_t[k]), self._q_v[k], self._ref_v[j]))
                    else:
                        self.unpaired += 1
                self._last_popped = int(ready_t[-1])
                del self._q_t[:n_ready], self._q_v[:n_ready]
        elif final:
            self.unpaired += len(self._q_t)
            self._q_t.clear()
            self._q_v.clear()
        # Queries that waited too long for a reference: give up on them.
        if self._q_t and self._newest_q is not None:
            n_stale = bisect.bisect_left(self._q_t, self._newest_q - self.horizon_ns)
            if n_stale:
                self.unpaired += n_stale
                del self._q_t[:n_stale], self._q_v[:n_stale]
        self._prune_references()
        self.paired += len(out)
        return out

    def _prune_references(self) -> None:
        if not self._ref_t:
            return
        floor = self._ref_t[-1] - self.horizon_ns  # bounds memory when no odometry comes
        # Stamps increase per stream, so no pending or future query is older than this anchor; a reference more than
        # max_dt before it can never be paired (and dropping it changes no nearest pick within max_dt).
        anchor = self._q_t[0] if self._q_t else self._last_popped
        if anchor is not None:
            floor = max(floor, anchor - self.max_dt_ns)
        n_old = bisect.bisect_left(self._ref_t, floor)
        if n_old:
            del self._ref_t[:n_old], self._ref_v[:n_old]


def wheel_velocities(joint_state: Any) -> tuple[float, float] | None:
    """(left, right) velocity [rad/s] of a JointState: by joint name when both wheels are named, else positional."""
    vel = list(joint_state.velocity)
    names = list(joint_state.name)
    left_name, right_name = topics.WHEEL_JOINTS
    if len(names) == len(vel) and left_name in names and right_name in names:
        return float(vel[names.index(left_name)]), float(vel[names.index(right_name)])
    if len(vel) >= 2:
        return float(vel[0]), float(vel[1])
    return None


def arrow(pose: Pose2D, length: float = ARROW_LENGTH) -> tuple[list[float], list[float]]:
    """(origin, vector) of an arrow showing `pose`."""
    return [pose.x, pose.y], [length * math.cos(pose.theta), length * math.sin(pose.theta)]


# ---- logging --------------------------------------------------------------------------------------------------------


def blueprint() -> rrb.Blueprint:
    """Map on the left; wheel speeds, twist and odometry error on the right."""
    plots = rrb.Grid(
        rrb.TimeSeriesView(name="left wheel [rad/s]", origin="plots/wheel_speed/left"),
        rrb.TimeSeriesView(name="right wheel [rad/s]", origin="plots/wheel_speed/right"),
        rrb.TimeSeriesView(name="v [m/s]", origin="plots/twist/v"),
        rrb.TimeSeriesView(name="omega [rad/s]", origin="plots/twist/omega"),
        rrb.TimeSeriesView(name="odom position error [m]", origin=POS_ERROR),
        rrb.TimeSeriesView(name="odom heading error [rad]", origin=HEADING_ERROR),
        rrb.TimeSeriesView(name="control error [m]", origin=TRACKING_ERROR),
        rrb.TimeSeriesView(name="loop overruns (cumulative)", origin=OVERRUNS),
        grid_columns=2,
    )
    # Origin "/" so the y-flip transform logged at "map" applies (2D views draw +y downwards).
    world = rrb.Spatial2DView(name="map (odom frame, x right, y up)", origin="/", contents=[f"{MAP}/**"])
    right = rrb.Vertical(plots, rrb.TextLogView(name="errors and state changes", origin=TEXT_LOG), row_shares=[4, 1])
    return rrb.Blueprint(rrb.Horizontal(world, right, column_shares=[3, 2]), collapse_panels=False)


class ViewerLog:
    """Takes decoded messages one at a time (`push`) and logs them to a RecordingStream (`step`), from one thread.

    Each stream has a handler that keeps only what a message contributes: trace points, time-series samples (in
    typed arrays, no Python object per sample), the newest pose, goal and path. The message itself is dropped at
    once, so a backlog after a stall costs no memory here (`Inbox.each` keeps it in Zenoh's queue until then).
    """

    def __init__(self, rec: rr.RecordingStream, counters: Counter, odom_origin: Pose2D | None = None,
                 refresh_every: int = REFRESH_EVERY, wheel_separation: float = 0.30) -> None:
        self.rec = rec
        half_l, half_w = FOOTPRINT_LENGTH / 2, (wheel_separation + FOOTPRINT_MARGIN) / 2
        self.footprint = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w],
                                   [half_l, half_w]])
        self.ref_trace = Trace()
        self._control_state = ""
        self.counters = counters
        # World pose of the odom frame's origin: ground truth (frame world) is shown and compared in odom through it.
        self.odom_origin = odom_origin if odom_origin is not None else Pose2D(0.0, 0.0, 0.0)
        self.refresh_every = max(1, int(refresh_every))
        self.gt_trace = Trace()
        self.odom_trace = Trace()
        self.pairer = NearestPairer(round(PAIR_MAX_DT * NS), round(PAIR_HORIZON * NS))
        self._logged_trace = {GT_TRACE: -1, ODOM_TRACE: -1}
        self._trace_stamp = {GT_TRACE: 0, ODOM_TRACE: 0}
        self._trace_base: dict[str, tuple[int, int]] = {}  # trace path -> (rebuilds, kept points) when logged whole
        self._goal: tuple[float, float, float] | None = None
        self._path: np.ndarray | None = None
        self._series: dict[str, tuple[array[int], array[float]]] = {}  # samples waiting for the next refresh
        self._newest: dict[str, tuple[int, Pose2D]] = {}  # pose entity path -> newest (stamp, pose) since the step
        self._goal_msg: Any = None  # the newest goal and path since the last step: only they are drawn
        self._path_msg: Any = None
        self._steps = 0
        self._handlers: dict[str, Callable[[Any], None]] = {
            GROUND_TRUTH: self._on_ground_truth, ODOM: self._on_odom, GOAL: self._on_goal, PATH: self._on_path,
            WHEEL_STATE: self._on_wheel_state, WHEEL_CMD: self._on_wheel_cmd, CMD_VEL: self._on_cmd_vel,
            REFERENCE: self._on_reference, CONTROL_STATUS: self._on_control_status,
            DIAGNOSTICS: self._on_diagnostics, MOTOR_STATUS: self._on_status_entries}
        assert set(self._handlers) == set(STREAMS)
        self._static()

    def push(self, stream: str, msg: Any) -> None:
        """Take one decoded message of `stream` (one of `STREAMS`)."""
        self._handlers[stream](msg)

    # -- per-stream handlers --

    def _add(self, path: str, t_ns: int, value: float) -> None:
        series = self._series.get(path)
        if series is None:
            series = self._series[path] = (array("q"), array("d"))
        series[0].append(t_ns)
        series[1].append(value)

    def _on_ground_truth(self, m: Any) -> None:
        t = msgs.to_nanoseconds(m.header.stamp)
        pose = Pose2D(*msgs.pose_xytheta(m.pose.pose)).relative_to(self.odom_origin)
        self.gt_trace.add(pose.x, pose.y)
        self._trace_stamp[GT_TRACE] = max(self._trace_stamp[GT_TRACE], t)
        self.pairer.add_reference(t, pose)
        self._newest[GT_POSE] = (t, pose)
        self.counters.inc("ground_truth")

    def _on_odom(self, m: Any) -> None:
        t = msgs.to_nanoseconds(m.header.stamp)
        pose = Pose2D(*msgs.pose_xytheta(m.pose.pose))
        self.odom_trace.add(pose.x, pose.y)
        self._trace_stamp[ODOM_TRACE] = max(self._trace_stamp[ODOM_TRACE], t)
        self.pairer.add_query(t, pose)
        self._add(TWIST_SERIES["v", "odom"], t, float(m.twist.twist.linear.x))
        self._add(TWIST_SERIES["omega", "odom"], t, float(m.twist.twist.angular.z))
        self._newest[ODOM_POSE] = (t, pose)
        self.counters.inc("odom")

    def _on_goal(self, m: Any) -> None:
        self._goal_msg = m

    def _on_path(self, m: Any) -> None:
        self._path_msg = m

    def _on_wheels(self, m: Any, kind: str, bad: str) -> None:
        wheels = wheel_velocities(m)
        if wheels is None:
            self.counters.inc(bad)
            return
        t = msgs.to_nanoseconds(m.header.stamp)
        self._add(WHEEL_SERIES["left", kind], t, wheels[0])
        self._add(WHEEL_SERIES["right", kind], t, wheels[1])

    def _on_wheel_state(self, m: Any) -> None:
        self._on_wheels(m, "measured", "bad_wheel_state")

    def _on_wheel_cmd(self, m: Any) -> None:
        self._on_wheels(m, "commanded", "bad_wheel_cmd")

    def _on_cmd_vel(self, m: Any) -> None:
        t = msgs.to_nanoseconds(m.header.stamp)
        self._add(TWIST_SERIES["v", "cmd"], t, float(m.twist.linear.x))
        self._add(TWIST_SERIES["omega", "cmd"], t, float(m.twist.angular.z))

    def _on_reference(self, m: Any) -> None:
        t = msgs.to_nanoseconds(m.header.stamp)
        pose = Pose2D(*msgs.pose_xytheta(m.pose.pose))
        self.ref_trace.add(pose.x, pose.y)
        self._trace_stamp[REF_TRACE] = max(self._trace_stamp.get(REF_TRACE, 0), t)
        self._newest[REF_POSE] = (t, pose)

    def _on_control_status(self, m: Any) -> None:
        if not m.status:
            return
        t = msgs.to_nanoseconds(m.header.stamp)
        values = msgs.diagnostic_values(m.status[0])
        with contextlib.suppress(KeyError, ValueError):
            self._add(TRACKING_ERROR, t, float(values["error"]))
        state = m.status[0].message
        if state != self._control_state:
            level = "WARN" if state.startswith(("stale", "refused")) else "INFO"
            self._text(t, f"control: {self._control_state or 'start'} -> {state}", level)
            self._control_state = state

    def _on_diagnostics(self, m: Any) -> None:
        t = msgs.to_nanoseconds(m.header.stamp)
        for st in m.status:
            with contextlib.suppress(KeyError, ValueError):
                self._add(f"{OVERRUNS}/{st.name}", t, float(msgs.diagnostic_values(st)["overruns"]))
        self._on_status_entries(m)

    def _on_status_entries(self, m: Any) -> None:
        """Every entry at WARN or above goes to the text log (motor status, and diagnostics)."""
        t = msgs.to_nanoseconds(m.header.stamp)
        for st in m.status:
            if st.level >= msgs.WARN:
                self._text(t, f"{st.name}: {st.message}", "ERROR" if st.level >= msgs.ERROR else "WARN")

    # -- logging --

    def _static(self) -> None:
        rec = self.rec
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        # Rerun's 2D view has +y pointing down (rerun-io/rerun#1387); mirror y so the map reads REP-103 (y left = up).
        rec.log(MAP, rr.Transform3D(mat3x3=[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]), static=True)
        series_style = {
            WHEEL_SERIES["left", "measured"]: ("measured", GREEN),
            WHEEL_SERIES["left", "commanded"]: ("commanded", GREY),
            WHEEL_SERIES["right", "measured"]: ("measured", GREEN),
            WHEEL_SERIES["right", "commanded"]: ("commanded", GREY),
            TWIST_SERIES["v", "cmd"]: ("v command", GREY), TWIST_SERIES["v", "odom"]: ("v odometry", ORANGE),
            TWIST_SERIES["omega", "cmd"]: ("omega command", GREY),
            TWIST_SERIES["omega", "odom"]: ("omega odometry", ORANGE),
            POS_ERROR: ("|position error| [m]", RED), HEADING_ERROR: ("heading error [rad]", BLUE),
            TRACKING_ERROR: ("error the controller acts on [m]", RED),
        }
        for path, (name, color) in series_style.items():
            rec.log(path, rr.SeriesLines(names=name, colors=color, widths=1.5), static=True)

    def _at(self, t_ns: int) -> None:
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(t_ns, "ns"))

    def step(self, final: bool = False) -> None:
        """Log what the handlers kept since the last step: the pose errors now paired, the newest poses, goal and
        path; time series and traces go out every `refresh_every` steps.

        `final` also pairs whatever odometry still waits for ground truth and sends everything kept.
        """
        self._steps += 1
        refresh = final or self._steps % self.refresh_every == 0
        for t, est, truth in self.pairer.pop_ready(final=final):
            pos_err, heading_err = pose_error(est, truth)
            self._add(POS_ERROR, t, pos_err)
            self._add(HEADING_ERROR, t, heading_err)
        if refresh:
            self._send_series()
        if self._goal_msg is not None:
            self._log_goal(self._goal_msg)
            self._goal_msg = None
        if self._path_msg is not None:
            self._log_path(self._path_msg)
            self._path_msg = None
        newest, self._newest = self._newest, {}
        if GT_POSE in newest:
            self._log_pose(GT_POSE, *newest[GT_POSE], GREEN)
            self._log_footprint(*newest[GT_POSE])
        if REF_POSE in newest:
            self._log_pose(REF_POSE, *newest[REF_POSE], BLUE)
        if ODOM_POSE in newest:
            self._log_pose(ODOM_POSE, *newest[ODOM_POSE], ORANGE)
        if refresh:
            self._log_trace(GT_TRACE, self.gt_trace, GREEN)
            self._log_trace(ODOM_TRACE, self.odom_trace, ORANGE)
            self._log_trace(REF_TRACE, self.ref_trace, GREY)

    def _send_series(self) -> None:
        for path, (ts, vs) in self._series.items():
            self.rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, timestamp=np.frombuffer(ts, dtype=np.int64).astype("datetime64[ns]"))],
                columns=rr.Scalars.columns(scalars=np.frombuffer(vs, dtype=np.float64).copy()),
            )
        self._series = {}

    def _log_pose(self, path: str, t_ns: int, pose: Pose2D, color: tuple[int, int, int]) -> None:
        origin, vector = arrow(pose)
        self._at(t_ns)
        self.rec.log(path, rr.Arrows2D(origins=[origin], vectors=[vector], colors=[color], radii=0.01))

    def _text(self, t_ns: int, text: str, level: str) -> None:
        self._at(t_ns)
        self.rec.log(TEXT_LOG, rr.TextLog(text, level=level))
        self.counters.inc("log_lines")

    def _log_footprint(self, t_ns: int, pose: Pose2D) -> None:
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        pts = self.footprint @ np.array([[c, s], [-s, c]]) + np.array([pose.x, pose.y])
        self._at(t_ns)
        self.rec.log(FOOTPRINT, rr.LineStrips2D([pts], colors=[GREEN], radii=0.004))

    def _log_trace(self, path: str, trace: Trace, color: tuple[int, int, int]) -> None:
        """The trace as a base strip (`path`, the whole trace, logged again only after `TRACE_TAIL_POINTS` new
        points or a downsampling) and a tail (`path/tail`, the points since the base, at every refresh).

        Re-logging the whole trace at each refresh wrote up to 2000 points x 3 traces x 4 Hz: most of a live
        run.rrd (11 MB a minute), and the churn that grew the viewer's memory for minutes."""
        if trace.version == self._logged_trace.get(path, -1):
            return
        base = self._trace_base.get(path)
        if base is None or base[0] != trace.rebuilds or trace.kept - base[1] >= TRACE_TAIL_POINTS:
            pts = trace.points()
            if len(pts) < 2:
                return
            self._at(self._trace_stamp[path])
            self.rec.log(path, rr.LineStrips2D([pts], colors=[color], radii=0.005))
            if base is not None:
                self.rec.log(f"{path}/{TRACE_TAIL}", rr.Clear(recursive=False))
            self._trace_base[path] = (trace.rebuilds, trace.kept)
        else:
            tail = trace.since(base[1])
            if len(tail) < 2:
                return
            self._at(self._trace_stamp[path])
            self.rec.log(f"{path}/{TRACE_TAIL}", rr.LineStrips2D([tail], colors=[color], radii=0.005))
        self._logged_trace[path] = trace.version

    def _log_goal(self, m: Any) -> None:
        goal = msgs.pose_xytheta(m.pose)
        if goal == self._goal:
            return
        self._goal = goal
        origin, vector = arrow(Pose2D(*goal), 2 * ARROW_LENGTH)
        self._at(msgs.to_nanoseconds(m.header.stamp))
        self.rec.log(GOAL_ARROW, rr.Arrows2D(origins=[origin], vectors=[vector], colors=[RED], radii=0.012))
        self.rec.log(GOAL_POINT, rr.Points2D([origin], colors=[RED], radii=0.03, labels=["goal"]))
        self.counters.inc("goals")

    def _log_path(self, m: Any) -> None:
        pts = np.asarray([[p.pose.position.x, p.pose.position.y] for p in m.poses], dtype=np.float64).reshape(-1, 2)
        if self._path is not None and np.array_equal(pts, self._path):
            return
        self._path = pts
        self._at(msgs.to_nanoseconds(m.header.stamp))
        if len(pts) >= 2:
            self.rec.log(PATH_STRIP, rr.LineStrips2D([pts], colors=[BLUE], radii=0.004))
        else:
            self.rec.log(PATH_STRIP, rr.Clear(recursive=False))
        self.counters.inc("paths")

    def stats(self) -> dict[str, Any]:
        return {"pose_pairs": self.pairer.paired, "pose_unpaired": self.pairer.unpaired,
                "trace_points_gt": len(self.gt_trace), "trace_points_odom": len(self.odom_trace)}


# ---- recording and web viewer -----------------------------------------------------------------------------------


def open_recording(out: Path, grpc_port: int | None = None, *, index: bool = True,
                   web_history: str = WEB_HISTORY) -> tuple[rr.RecordingStream, str | None]:
    """A stream saved to `out`; with `grpc_port`, also served over gRPC on 127.0.0.1. Returns (stream, gRPC URI).

    `index`: write the RRD footer (the chunk index) on close. Its encoder keeps a row per chunk in memory until then
    (rerun-io/rerun#12623; the live viewer grew 0.1 MB/s by it), so a live recording, which has no end in
    sight, goes without it and its memory stays flat; a finite one (file mode) keeps it. `rerun rrd optimize` adds
    the index to a live file afterwards. `web_history`: how much of the recording the gRPC server keeps for a web
    viewer that connects late (oldest dropped first), the bound on its memory."""
    rec = rr.RecordingStream(APP_ID)
    sinks: list[Any] = [rr.FileSink(str(out), write_footer=index)]
    uri = None
    if grpc_port is not None:
        server = rr.RelayServerSink(bind_ip=LOOPBACK, port=grpc_port, server_memory_limit=web_history)
        uri = server.uri
        sinks.append(server)
    rec.set_sinks(*sinks)
    rec.send_recording_name(out.stem)
    rec.send_blueprint(blueprint(), make_active=True, make_default=True)
    return rec, uri


def close_recording(rec: rr.RecordingStream, out: Path, stats: dict[str, int] | None = None) -> None:
    """Mark the recording closed (the `CLOSED` property, with `stats`), flush the batcher, finalize the file sink
    (the RRD footer, if indexed) and sync the file to disk. A file without the property was cut short."""
    try:
        rec.send_property(CLOSED, rr.AnyValues(**{k: int(v) for k, v in (stats or {}).items()}, closed=True))
        rec.flush(timeout_sec=10.0)
    except Exception as exc:  # a failing gRPC sink must not cost the file
        log.warning("flushing the recording: %s", exc)
    rec.disconnect()  # drops the sinks; a FileSink writes its footer and closes the file
    with open(out, "rb") as f:
        os.fsync(f.fileno())


def closed_stats(path: Path) -> dict[str, int] | None:
    """The stats a cleanly closed recording was marked with (`close_recording`); None for a file cut short."""
    with warnings.catch_warnings():  # a live file has no index by design: read it whole
        warnings.simplefilter("ignore")
        chunks = RrdReader(path).stream()
    for chunk in chunks:
        if str(chunk.entity_path) == f"/__properties/{CLOSED}":
            row = chunk.to_record_batch().to_pylist()[-1]
            return {k: v[0] for k, v in row.items() if not k.startswith("rerun.") and k != "closed"}
    return None


def port_free(port: int, host: str = LOOPBACK) -> bool:
    """Whether a TCP listener could bind host:port now (the Rerun gRPC sink only logs a failure to bind)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def rerun_executable() -> str | None:
    """The `rerun` binary shipped in the rerun-sdk wheel (the rerun_cli package), like `rerun_cli.__main__` finds it."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    try:
        import rerun_cli
    except ImportError:
        return shutil.which("rerun")
    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def web_viewer_command(exe: str, web_port: int, grpc_uri: str) -> list[str]:
    """Serve only the web viewer's HTML/Wasm, bound to loopback, connecting to our gRPC server."""
    return [exe, "--serve-web", "--bind", LOOPBACK, "--web-viewer-port", str(web_port), grpc_uri]


def start_web_viewer(web_port: int, grpc_uri: str) -> subprocess.Popen[bytes]:
    exe = rerun_executable()
    if exe is None:
        raise RuntimeError("the rerun executable (rerun-sdk's rerun_cli) was not found; cannot serve the web viewer")
    proc = subprocess.Popen(web_viewer_command(exe, web_port, grpc_uri), stdin=subprocess.DEVNULL)
    log.info("web viewer: http://%s:%d/?url=%s (pid %d)", LOOPBACK, web_port, quote(grpc_uri, safe=""), proc.pid)
    return proc


def stop_web_viewer(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


# ---- process ------------------------------------------------------------------------------------------------------


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", type=Path, metavar="FILE.mcap",
                        help="a recorded run to view (file mode); without it, subscribe to the running stack (live)")
    parser.add_argument("--live", action="store_true", help="live mode (the default when no FILE is given)")
    parser.add_argument("--out", metavar="FILE.rrd", type=Path,
                        help="path of the Rerun recording to write (live: required; file mode: FILE with .rrd)")
    parser.add_argument("--viewer", choices=["none", "web"], default="none",
                        help="none: only write the .rrd; web: also serve the web viewer on 127.0.0.1")
    parser.add_argument("--web", dest="viewer", action="store_const", const="web", help="the same as --viewer web")
    parser.add_argument("--web-port", type=int, default=9090, help="HTTP port of the web viewer (127.0.0.1)")
    parser.add_argument("--grpc-port", type=int, default=9876, help="gRPC port the web viewer reads from (127.0.0.1)")
    parser.add_argument("--web-history", default=WEB_HISTORY, metavar="SIZE",
                        help="how much recent data the gRPC server keeps for a web viewer that connects late, e.g. "
                        "64MiB or 1GiB (the oldest is dropped first; bounds the viewer's memory in web mode)")


# topic -> viewer stream, subscribed to live and read from the log in file mode
STREAM_TOPICS = {topics.GROUND_TRUTH: GROUND_TRUTH, topics.ODOM: ODOM, topics.PLANNED_GOAL: GOAL, topics.PLAN: PATH,
                topics.WHEEL_STATE: WHEEL_STATE, topics.WHEEL_CMD: WHEEL_CMD, topics.CMD_VEL: CMD_VEL,
                topics.REFERENCE: REFERENCE, topics.CONTROL_STATUS: CONTROL_STATUS, topics.DIAGNOSTICS: DIAGNOSTICS,
                topics.MOTOR_STATUS: MOTOR_STATUS}
FILE_STEP = 2000  # messages fed between two logging steps in file mode


def take(inbox: Inbox, typename: str, stream: str, vlog: ViewerLog, counters: Counter) -> None:
    """Decode what one live stream received since the last call into the ViewerLog, one message at a time (so a
    backlog is never held decoded); bad payloads counted."""
    for msg in inbox.each(typename, counters):
        vlog.push(stream, msg)


def log_file(vlog: ViewerLog, path: Path, namespace: str, stop: threading.Event) -> int:
    """Feed a recorded MCAP through the same logging as live mode, in log order; the number of messages fed."""
    streams = {topics.sim_key(t, namespace) if t in topics.SIM_TOPICS else topics.robot_key(namespace, t): name
               for t, name in STREAM_TOPICS.items()}
    fed = 0
    for key, decoded in iter_decoded(path, streams):
        vlog.push(streams[key], decoded)
        fed += 1
        if fed % FILE_STEP == 0:
            vlog.step()
        if stop.is_set():
            break
    vlog.step(final=True)
    return fed


def odom_origin(emulator_initial: list[float], localization_initial: list[float]) -> Pose2D:
    """World pose of frame odom's origin: world_T_odom = world_T_base(0) (the emulator's start) composed with the
    inverse of odom_T_base(0) (localization.initial_pose). Identity when both start poses agree (the scenarios)."""
    a, b = Pose2D(*emulator_initial), Pose2D(*localization_initial)
    th = a.theta - b.theta
    c, s = math.cos(th), math.sin(th)
    return Pose2D(a.x - (c * b.x - s * b.y), a.y - (s * b.x + c * b.y), wrap_angle(th))


def recorded_odom_origin(path: Path, cfg: Config) -> Pose2D:
    """`odom_origin` of the recorded run, from the log's config metadata (the given config if it has none)."""
    recorded = recorded_config(read_metadata(path), "view", "emu")
    if recorded is not None:
        return odom_origin(recorded["emulator"]["initial_pose"], recorded["localization"]["initial_pose"])
    return odom_origin(cfg.emulator.initial_pose, cfg.localization.initial_pose)


def run_file(cfg: Config, args: argparse.Namespace) -> int:
    path: Path = args.file
    out: Path = args.out or path.with_suffix(".rrd")
    if not path.is_file():
        log.error("%s: no such file", path)
        return 2
    web = args.viewer == "web"
    rec, uri = open_recording(out, args.grpc_port if web else None, web_history=args.web_history)
    stats: dict[str, int] = {}
    stop = threading.Event()
    stop_on_signals(stop, "view")
    web_proc: subprocess.Popen[bytes] | None = None
    try:
        if web and uri is not None:
            web_proc = start_web_viewer(args.web_port, uri)
        vlog = ViewerLog(rec, Counter(), recorded_odom_origin(path, cfg), wheel_separation=cfg.robot.wheel_separation)
        fed = log_file(vlog, path, cfg.robot.namespace, stop)
        stats = {**vlog.stats(), "messages": fed}
        log.info("logged %d messages of %s: %s", fed, path, stats)
        if web_proc is not None:
            log.info("web viewer on http://%s:%d; Ctrl-C to stop", LOOPBACK, args.web_port)
            while not stop.wait(0.5) and web_proc.poll() is None:
                pass
    except Exception as exc:  # a damaged log: say so, keep what was logged
        log.error("%s: cannot read (%s); `trundle log info %s` says more", path, exc, path)
        return 2
    finally:
        close_recording(rec, out, stats)
        if web_proc is not None:
            stop_web_viewer(web_proc)
    log.info("wrote %s (%d bytes)", out, out.stat().st_size)
    return 0


def run(cfg: Config, args: argparse.Namespace) -> int:
    if args.file is not None and args.live:
        log.error("give a FILE or --live, not both")
        return 2
    if args.file is None and args.out is None:
        log.error("live mode needs --out FILE.rrd")
        return 2
    if args.file is not None:
        return run_file(cfg, args)
    out = Path(args.out)
    if not out.parent.is_dir():
        log.error("--out %s: directory %s does not exist", out, out.parent)
        return 2
    for name in ("web_port", "grpc_port"):
        if not 0 < getattr(args, name) < 65536:
            log.error("--%s must be a TCP port (1..65535), got %d", name.replace("_", "-"), getattr(args, name))
            return 2
    web = args.viewer == "web"
    if web:
        for name in ("web_port", "grpc_port"):
            if not port_free(getattr(args, name)):
                log.error("--%s %d: %s:%d is in use", name.replace("_", "-"), getattr(args, name), LOOPBACK,
                          getattr(args, name))
                return 2
    rec, uri = open_recording(out, args.grpc_port if web else None, index=False, web_history=args.web_history)
    stats: dict[str, int] = {}
    web_proc: subprocess.Popen[bytes] | None = None
    comp: Component | None = None
    inboxes: list[tuple[Inbox, str, str]] = []
    try:
        if web and uri is not None:
            web_proc = start_web_viewer(args.web_port, uri)
        comp = Component("view", cfg)
        vlog = ViewerLog(rec, comp.counters, odom_origin(cfg.emulator.initial_pose, cfg.localization.initial_pose),
                         wheel_separation=cfg.robot.wheel_separation)
        # Zenoh queues what arrives until the loop takes it: nothing runs in Python per message on receive
        inboxes = [(Inbox(comp.session, topics.sim_key(t, comp.ns) if t in topics.SIM_TOPICS else comp.key(t),
                          capacity=INBOX_CAPACITY),
                    t.type, stream) for t, stream in STREAM_TOPICS.items()]
        for _inbox, typename, _stream in inboxes:
            msgs.prepare(typename)
        loop = comp.rate(LOOP_HZ)
        comp.ready()
        log.info("recording to %s%s", out, f", web viewer on http://{LOOPBACK}:{args.web_port}" if web else "")
        web_exit: int | None = None
        while not comp.stop.is_set():
            for inbox, typename, stream in inboxes:
                take(inbox, typename, stream, vlog, comp.counters)
            vlog.step()
            if (web_proc is not None and web_exit is None and not comp.stop.is_set()
                    and (web_exit := web_proc.poll()) is not None):
                comp.counters.inc("web_viewer_exited")
                log.error("web viewer process exited with %d; still recording to %s", web_exit, out)
            comp.diagnostics(extra=vlog.stats())
            loop.sleep()
        for inbox, typename, stream in inboxes:
            take(inbox, typename, stream, vlog, comp.counters)
        vlog.step(final=True)
        stats = vlog.stats()
        log.info("stopping: %s", stats)
    finally:
        close_recording(rec, out, stats)
        if web_proc is not None:
            stop_web_viewer(web_proc)
        for inbox, _typename, _stream in inboxes:
            with contextlib.suppress(Exception):
                inbox.undeclare()
        if comp is not None:
            comp.close()
    log.info("wrote %s (%d bytes)", out, out.stat().st_size)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main("view", run, argv, DESCRIPTION, extra_args=add_args)
