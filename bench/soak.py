"""`make soak`: one stack driven back and forth between goals for a long time, judged on what a long run exposes.

One `trundle run` for the whole soak, sent a cycle of goals each checked reached; per process memory, open files,
deadline misses, message loss and restarts after a warm-up, judged by `judge` (pure).
Details: docs/benchmarks.md#soak
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import threading
import time
from array import array
from bisect import bisect_left, bisect_right
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from mcap.reader import make_reader

from bench.stack import CLK_TCK, PAGE, STACK, StackRun, cpu_steal, processes, steal_ticks
from stack.core.geometry import Pose2D, wrap_angle
from tools.logs.log_columns import read_columns
from tools.logs.mcap_log import iter_decoded
from tools.runtime.launcher import RESEND_AFTER, recordings
from trundle import msgs, topics
from trundle.canbus import wire
from trundle.config import Config
from trundle.latency import summary, unpack
from trundle.transport import Counter, Newest, Publisher, stats_key, zenoh_config

DESCRIPTION = """\
`make soak`: one stack driven back and forth between goals for a long time, judged on what a long run exposes.

One `trundle run` (the launcher and every component on a private Zenoh endpoint, the viewer too unless --viewer
off) runs for the whole soak; the soak sends it a cycle of goals (ahead, behind and back to the start, each planned
by planning and regulated to by control) and checks each is reached (control reports it arrived, settled, and
ground truth is within 5 cm and 3 degrees of it). At the end it stops the run with SIGINT and reads its recording.
Per process, over the window after a warm-up (at least 2 goals and 20 s of driving), it reports and judges:

- RSS growth from the start of the window to its end: at most 5 %;
- open file descriptors: at most 4 more at the end;
- deadline misses (latency samples above 10 ms, the encoder period): none in a compute stage, and an age's p99
  (sensing to a stage) at most 10 ms;
- message loss: every wheel command control sent is recorded and reached the motor controller, and every 20 ms
  control period holds one recorded command;
- no component restarted or died, and no process of the stack is left once it is stopped.

`python -m bench soak --duration 600` (`make soak SOAK_S=600`) prints one table and writes runs/soak/soak.json (and
the run's logs and summary beside it); it exits 1 if any target fails.
Details: docs/benchmarks.md#soak
"""

DEFAULT_DURATION = 600.0  # [s] of the measuring window
RSS_GROWTH = 0.05  # at most this growth of RSS over the window
FD_SLACK = 4  # at most this many more open file descriptors at the end
MISS_S = 0.010  # [s] a latency sample above this is a deadline miss: the next encoder sample was due
# Ages (the time since sensing, when a stage took its input) are not a stage's own deadline: a single one above MISS_S
# is the host delaying a delivery (it comes with steal time), shown but judged by the p99 (as the busy-core target).
AGE_STAGES = frozenset({"command_age", "frame_age", "odom_age"})
# Without the timing targets (`judge(timing=False)`, the 60 s soak in `make test`: a shared, noisy machine times
# nothing there) a stage's p99 must still be within control's staleness guard, the first to stop the wheels on a late
# input: a stage late that often is the stack's own stall, not a missed 10 ms deadline. Its single worst sample is
# shown, not judged, up to OUTAGE_S: on this VM host the hypervisor pauses every process at once (a fresh clone's
# soak saw 70 ms at the emulator with 43 s of CPU time stolen in 63 s), which no code in the guest can prevent.
# Beyond OUTAGE_S, the motor controllers' watchdog timeout, the robot would have stopped dead: that fails anyway.
STALL_S = Config().control.stale_periods / Config().control.rate_hz  # [s]
OUTAGE_S = Config().odrive.watchdog_timeout  # [s]
ASK_S = 1.0  # [s] between asks for latency samples, one component at a time: each every 4 s, inside a ring's 5 min
SERIES_S = 10.0  # [s] between RSS and fd samples of the series
WARMUP_MIN_S = 20.0  # [s] of driving before the window, at least (docs/benchmarks.md#soak)
WARMUP_GOALS = 2  # goals driven to before the window, at least: the first plans' allocations stay out of it
GOAL_TIMEOUT = 60.0  # [s] for one goal
SETTLE_S = Config().scenario.settle_time  # [s] arrived this long counts as reached, as `trundle run` judges it
REACH_M = 0.05  # [m] ground truth within this of the goal once reached
REACH_RAD = math.radians(3.0)
MATCH_S = 1e-4  # [s] two stamps closer than this are the same encoder instant (they sit on a 1 ms grid)
EDGE_S = 1.0  # [s] sent-side stamps this close to the window's ends are left out (in flight when it was cut)
LOOK_POLL_S = 0.05  # [s] between looks at the observed state while driving to a goal
NS = "robot"
# Goals [x m, y m, theta rad] in the odom frame (= the emulator's world frame at the default initial poses), driven
# to in turn, again and again: ahead turning left, back to the start, ahead turning right, back, straight behind,
# back. Each differs from the one before it, so each is a real move.
GOALS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.5, math.pi / 2), (0.0, 0.0, 0.0), (1.0, -0.5, -math.pi / 2), (0.0, 0.0, 0.0), (-0.8, 0.0, 0.0),
    (0.0, 0.0, 0.0),
)
# `bench.stack.processes` names a process by its trundle command, which is its component's name, except the
# launcher's (`trundle run`): it is the parent of the run, not one of its components.
LOOP_ONLY = ("record", "view")  # components with a clock loop and no latency stage
NAMES = {**{n: n for n in (*STACK, *LOOP_ONLY)}, "run": "launcher"}
CONTROL_PERIOD_NS = round(1e9 / Config().control.rate_hz)
ENCODER_PERIOD_S = Config().odrive.encoder_period


# ---- the figures -----------------------------------------------------------------------------------------------


@dataclass
class StageFigures:
    n: int = 0  # samples taken in the window
    over: int = 0  # of them above MISS_S
    overruns: int = 0  # above the stage's own budget (its counter's growth over the window)
    evicted: int = 0  # samples the component counted but the soak never saw (its ring wrapped between asks)
    p50_ms: float = math.nan
    p99_ms: float = math.nan
    max_ms: float = math.nan


@dataclass
class ProcessFigures:
    name: str
    pid_start: int | None = None
    pid_end: int | None = None
    rss_start: int = 0  # [bytes]
    rss_end: int = 0
    shm_start: int = 0  # [bytes] of the RSS, shared memory (RssShmem)
    shm_end: int = 0
    fds_start: int = 0
    fds_end: int = 0
    cpu_pct: float = math.nan  # [% of one core] over the window
    stages: dict[str, StageFigures] = field(default_factory=dict)  # empty: no latency stage
    loop_missed: int | None = None  # a clock loop's skipped deadlines over the window (recorder, viewer)

    @property
    def rss_growth(self) -> float:
        return (self.rss_end - self.rss_start) / self.rss_start if self.rss_start else math.inf

    @property
    def misses(self) -> int | None:
        """Latency samples above MISS_S in the window; None: the process reports no latency."""
        return sum(s.over for s in self.stages.values()) if self.stages else None


@dataclass
class Loss:
    what: str  # the topic, and which hop
    method: str
    sent: int
    received: int
    judged: bool  # a command topic: must be 0

    @property
    def lost(self) -> int:
        return self.sent - self.received


@dataclass
class GoalResult:
    goal: tuple[float, float, float]
    reached: bool
    seconds: float
    position_error_m: float = math.nan  # ground truth against the goal once reached
    heading_error_rad: float = math.nan
    state: str = ""  # control's state when it gave up


@dataclass
class Figures:
    duration_s: float  # the window, as run
    warmup_s: float
    processes: dict[str, ProcessFigures]
    loss: list[Loss]
    goals: list[GoalResult]  # in the window
    warmup_goals: list[GoalResult] = field(default_factory=list)
    restarts: dict[str, int] = field(default_factory=dict)  # as the launcher's summary counts them
    orphans: list[int] = field(default_factory=list)  # processes of the stack left after it was stopped
    missing: list[str] = field(default_factory=list)  # expected processes that were not there at the start
    misses_seen: list[tuple[str, str, float, float]] = field(default_factory=list)  # (component, stage, at, ms)
    info: dict[str, Any] = field(default_factory=dict)  # what is shown and not judged
    series: list[dict[str, Any]] = field(default_factory=list)  # [RSS, of it shm, fds, CPU ticks] every SERIES_S


def judge(f: Figures, timing: bool = True) -> list[str]:
    """Every target the figures miss, one line each (empty: all met). `timing` False leaves the 10 ms deadline
    targets out (they are speed targets, for `make soak`); every stage's p99 is then held to STALL_S instead, and
    its worst sample to OUTAGE_S."""
    out: list[str] = []
    for name in f.missing:
        out.append(f"{name}: not running at the start of the window")
    for name, p in f.processes.items():
        if p.pid_end is None:
            out.append(f"{name}: gone before the end of the window")
        elif p.pid_start != p.pid_end:
            out.append(f"{name}: a new process at the end (pid {p.pid_start} -> {p.pid_end}): it died and restarted")
        if not p.rss_growth <= RSS_GROWTH:
            out.append(f"{name}: RSS grew {100 * p.rss_growth:.1f} % ({p.rss_start / 2**20:.1f} -> "
                       f"{p.rss_end / 2**20:.1f} MB), more than {100 * RSS_GROWTH:.0f} %")
        if p.fds_end - p.fds_start > FD_SLACK:
            out.append(f"{name}: {p.fds_end - p.fds_start} more open file descriptors ({p.fds_start} -> "
                       f"{p.fds_end}), more than {FD_SLACK}")
        for stage, s in p.stages.items():
            if not timing:
                if not s.p99_ms <= 1000 * STALL_S:
                    out.append(f"{name}: {stage} p99 {s.p99_ms:.1f} ms, beyond control's staleness guard "
                               f"({1000 * STALL_S:.0f} ms): a stall (max {s.max_ms:.1f} ms)")
                if not s.max_ms <= 1000 * OUTAGE_S:
                    out.append(f"{name}: {stage} max {s.max_ms:.1f} ms, beyond the motor controllers' watchdog "
                               f"timeout ({1000 * OUTAGE_S:.0f} ms): an outage")
            elif stage in AGE_STAGES:
                if not s.p99_ms <= 1000 * MISS_S:
                    out.append(f"{name}: {stage} p99 {s.p99_ms:.1f} ms, above {1000 * MISS_S:.0f} ms ({s.over} of "
                               f"{s.n} samples above it, max {s.max_ms:.1f} ms)")
            elif s.over:
                out.append(f"{name}: {s.over} of {s.n} {stage} samples above {1000 * MISS_S:.0f} ms "
                           f"(max {s.max_ms:.1f} ms)")
            if s.evicted:
                out.append(f"{name}: {s.evicted} {stage} samples never seen (the ring wrapped between two asks): "
                           "deadline misses not measured")
            if s.n == 0:
                out.append(f"{name}: no {stage} samples in the window")
    for loss in f.loss:
        if loss.judged and loss.lost:
            out.append(f"{loss.what}: {loss.lost} of {loss.sent} lost ({loss.method})")
    for name, n in f.restarts.items():
        if n:
            out.append(f"{name}: restarted {n} time(s) by the launcher")
    if not f.goals:
        out.append("no goal was driven to in the window")
    for g in f.goals + f.warmup_goals:
        if not g.reached:
            out.append(f"goal {g.goal} not reached within {g.seconds:.0f} s (control '{g.state}')")
        elif not (g.position_error_m <= REACH_M and g.heading_error_rad <= REACH_RAD):
            out.append(f"goal {g.goal} reached by control but ground truth is {100 * g.position_error_m:.1f} cm, "
                       f"{math.degrees(g.heading_error_rad):.1f} deg from it")
    if f.orphans:
        out.append(f"processes left after the stack stopped: {f.orphans}")
    return out


# ---- measuring ---------------------------------------------------------------------------------------------------


@dataclass
class Sample:
    """One process as /proc shows it."""

    pid: int
    rss: int  # [bytes] VmRSS
    shmem: int  # [bytes] RssShmem: pages of shared memory (Zenoh's pools, its own and its peers') it has touched
    fds: int  # open file descriptors
    ticks: int  # CPU time so far [clock ticks]

    def row(self) -> list[int]:
        return [self.rss, self.shmem, self.fds, self.ticks]


def sample(pid: int, ticks: int) -> Sample | None:
    try:
        fds = len(os.listdir(f"/proc/{pid}/fd"))
        status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
        kb = {k: int(status[k].split()[0]) * 1024 for k in ("VmRSS", "RssShmem")}
    except (OSError, KeyError, ValueError):
        return None
    return Sample(pid, kb["VmRSS"], kb["RssShmem"], fds, ticks)


def snapshot(endpoint: str) -> dict[str, Sample]:
    """{component: its Sample} of the stack's processes (the newest pid of a name)."""
    out: dict[str, Sample] = {}
    for pid, p in sorted(processes(endpoint).items()):
        got = sample(pid, p.ticks) if p.name in NAMES else None
        if got is not None:
            out[NAMES[p.name]] = got
    return out


def machine(endpoint: str) -> tuple[int, int, list[int]]:
    """(busy, total) CPU time of the whole computer so far [clock ticks, all CPUs; steal counts as busy], and the
    processes not of this stack running under a real-time policy (another stack's, on a shared computer)."""
    with open("/proc/stat") as f:
        user, nice, system, idle, iowait, irq, softirq, steal = (int(v) for v in f.readline().split()[1:9])
    busy = user + nice + system + irq + softirq + steal
    others = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            policy = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[38])
            if policy in (1, 2) and endpoint.encode() not in Path(f"/proc/{entry}/cmdline").read_bytes() \
                    and Path(f"/proc/{entry}/cmdline").read_bytes():  # kernel threads have no command line
                others.append(int(entry))
        except (OSError, IndexError, ValueError):
            continue
    return busy, busy + idle + iowait, others


def observer_session(endpoint: str) -> Any:
    """A session on the stack's endpoint for the soak's own looks, without shared memory. Zenoh (1.x) puts any
    message above 3 kB to a local peer into a 16 MiB shared-memory pool it creates on first use and touches page by
    page; the latency samples the soak asks for are tens of kB, so with shared memory every component answering
    would grow a pool (+16-28 MB RSS, a /dev/shm fd and, at the first answers, 15-30 ms stalls, measured) for the
    soak alone. Without it on this side, the link to the soak carries them inline."""
    conf = zenoh_config([f"{endpoint.split('/', 1)[0]}/127.0.0.1:0"], [endpoint])
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return zenoh.open(conf)


class StageTally:
    """One stage's samples over the window, as asked for: counted, and the stamps t_k (= time - age) kept."""

    def __init__(self, since: float, keep_stamps: bool) -> None:
        self.cursor = since  # the newest sample time taken
        self.latencies = array("d")
        self.stamps: array[float] | None = array("d") if keep_stamps else None
        self.count0: int | None = None  # the component's count, less the samples taken, at the first answer
        self.count = 0
        self.overruns0: int | None = None
        self.overruns = 0
        self.misses: list[tuple[float, float]] = []

    def take(self, d: dict[str, Any]) -> None:
        new = [(at, lat) for at, lat in unpack(d) if at > self.cursor]
        for at, lat in new:
            self.latencies.append(lat)
            if self.stamps is not None:
                self.stamps.append(at - lat)
            if lat > MISS_S and len(self.misses) < 1000:
                self.misses.append((at, lat))
        if new:
            self.cursor = max(self.cursor, max(at for at, _ in new))
        self.count, self.overruns = int(d["count"]), int(d["overruns"])
        if self.count0 is None:
            self.count0, self.overruns0 = self.count - len(new), self.overruns

    def figures(self) -> StageFigures:
        s = summary(list(self.latencies))
        taken = len(self.latencies)
        return StageFigures(taken, sum(1 for v in self.latencies if v > MISS_S), self.overruns - (self.overruns0 or 0),
                            max(0, self.count - (self.count0 or 0) - taken), 1000 * s["p50"], 1000 * s["p99"],
                            1000 * s["max"])


STAGED = ("emu", "bridge", "localization", "control")  # the components with latency stages
# the stages whose stamps the loss figures match: control's commands as sent, the emulator's frames as received
STAMPED = {("control", "command_age"), ("emu", "command_age")}


class Stats:
    """The latency samples of the components with stages, from `since` on, asked of one component at a time (`ask`).

    A component answers on its Zenoh thread, which also carries everything it sends. When building the answer took
    milliseconds (a pass over the whole ring, then the JSON of each sample) and all four real-time processes were
    asked at once (a wildcard), they were busy together on two cores and the loop's messages came 11-14 ms late at
    every ask (measured). The samples are now packed (`LatencyStats.packed`, about 0.1 ms), and asked one at a time,
    each every `ASK_S` * 4: measured, the emulator's output lateness right after an ask is as away from asks."""

    def __init__(self, session: Any, since: float) -> None:
        self.session = session
        self.since = since
        self.tallies: dict[str, dict[str, StageTally]] = {c: {} for c in STAGED}
        self.asks: list[tuple[float, str]] = []
        self._next = 0

    def ask(self, component: str) -> bool:
        """Take `component`'s samples since the newest taken (False: it did not answer within 10 s)."""
        mine = self.tallies[component]
        since = min((t.cursor for t in mine.values()), default=self.since) - 1.0
        self.asks.append((time.time(), component))
        for reply in self.session.get(f"{stats_key(NS, component)}?since={since}", timeout=10.0):
            if reply.ok is None:
                continue
            for stage, d in json.loads(reply.ok.payload.to_string()).items():
                tally = mine.get(stage)
                if tally is None:
                    tally = mine[stage] = StageTally(self.since, (component, stage) in STAMPED)
                tally.take(d)
            return True
        return False

    def ask_next(self) -> None:
        self.ask(STAGED[self._next % len(STAGED)])
        self._next += 1

    def ask_all(self) -> None:
        for component in STAGED:
            self.ask(component)

    def stamps(self, component: str, stage: str) -> np.ndarray:
        tally = self.tallies.get(component, {}).get(stage)
        return np.sort(np.frombuffer(tally.stamps, dtype=np.float64)) if tally and tally.stamps is not None \
            else np.array([])


def matched(sent: np.ndarray, received: np.ndarray, times: int = 1) -> int:
    """How many `sent` stamps appear at least `times` times among the `received` (sorted), within MATCH_S."""
    if not len(sent):
        return 0
    lo = np.searchsorted(received, sent - MATCH_S, side="left")
    hi = np.searchsorted(received, sent + MATCH_S, side="right")
    return int(np.count_nonzero(hi - lo >= times))


def grid_gaps(stamps: np.ndarray, period: float, lo: float, hi: float) -> tuple[int, int]:
    """(slots expected, slots holding a stamp) of a stream on a grid of `period` [s] (its phase: the first stamp's)
    over [lo, hi]: a stream that stops early, or starts late, misses the slots after or before it."""
    ns = np.sort(np.round(stamps * 1e9).astype(np.int64))
    p, lo_ns, hi_ns = round(period * 1e9), round(lo * 1e9), round(hi * 1e9)
    ns = ns[(ns >= lo_ns) & (ns <= hi_ns)]
    if not len(ns):
        return (hi_ns - lo_ns + p // 2) // p, 0
    first = int(ns[0]) - (int(ns[0]) - lo_ns) // p * p  # the grid's first slot in [lo, hi]
    slots = np.unique((ns - first + p // 2) // p)  # to the nearest slot
    return (hi_ns - first) // p + 1, len(slots)


def periods_held(stamps: np.ndarray, period_ns: int, lo: float, hi: float) -> tuple[int, int]:
    """(periods k*period_ns .. (k+1)*period_ns wholly in [lo, hi], of them those holding a stamp): a phase-locked
    stage computes in each period of message time (`trundle.rate.PhaseLock`)."""
    k_lo, k_hi = math.ceil(lo * 1e9 / period_ns), math.floor(hi * 1e9 / period_ns) - 1
    ks = np.unique(np.round(stamps * 1e9).astype(np.int64) // period_ns)
    return max(0, k_hi - k_lo + 1), int(np.count_nonzero((ks >= k_lo) & (ks <= k_hi)))


# ---- driving -----------------------------------------------------------------------------------------------------


class Driver:
    """Goals sent on the soak's own session; control's state, planning's goal and ground truth watched (Zenoh keeps
    the newest of each until looked at: nothing runs here per message)."""

    def __init__(self, session: Any) -> None:
        counters = Counter()
        self.pub = Publisher(session, topics.robot_key(NS, topics.GOAL_POSE), topics.GOAL_POSE.type, block=True)
        self.status = Newest(session, topics.robot_key(NS, topics.CONTROL_STATUS), topics.CONTROL_STATUS.type,
                             counters)
        self.planned = Newest(session, topics.robot_key(NS, topics.PLANNED_GOAL), topics.PLANNED_GOAL.type, counters)
        self.truth = Newest(session, topics.sim_key(topics.GROUND_TRUTH, NS), topics.GROUND_TRUTH.type, counters)
        self.pause = threading.Event()  # never set: its wait() is the pause between looks

    def control(self) -> tuple[str, int | None]:
        """Control's state and the stamp [ns] of the goal its last tick regulated to (None: none)."""
        msg = self.status.get()
        if msg is None or not msg.status:
            return "", None
        values = msgs.diagnostic_values(msg.status[0])
        stamp = values.get("goal_stamp", "")
        return msg.status[0].message, int(stamp) if stamp else None

    def drive(self, goal: tuple[float, float, float], alive: Callable[[], bool], between: Callable[[], None],
              timeout: float = GOAL_TIMEOUT) -> GoalResult:
        """Send `goal` (again while planning does not serve it) and wait until control has regulated to it for
        SETTLE_S; `between()` is called at every look (the periodic measurements)."""
        msg = msgs.pose_stamped(time.time(), "odom", *goal)
        stamp = msgs.to_nanoseconds(msg.header.stamp)
        start = time.monotonic()
        last_send, arrived_since, state = -math.inf, None, ""
        while alive():
            now = time.monotonic()
            if now - start > timeout:
                return GoalResult(goal, False, now - start, state=state)
            planned = self.planned.get()
            served = planned is not None and abs(msgs.to_nanoseconds(planned.header.stamp) - stamp) < 1000
            if not served and now - last_send > RESEND_AFTER:
                self.pub.put(msg)
                last_send = now
            state, regulated_to = self.control()
            if served and state == "arrived" and regulated_to is not None and abs(regulated_to - stamp) < 1000:
                arrived_since = now if arrived_since is None else arrived_since
                if now - arrived_since >= SETTLE_S:
                    truth = self.truth.get()
                    if truth is None:
                        return GoalResult(goal, True, now - start, state="no ground truth")
                    at = Pose2D(*msgs.pose_xytheta(truth.pose.pose))
                    target = Pose2D(*goal)
                    return GoalResult(goal, True, now - start, at.distance_to(target),
                                      abs(wrap_angle(at.theta - target.theta)), state)
            else:
                arrived_since = None
            between()
            self.pause.wait(LOOK_POLL_S)  # polling the observed state
        return GoalResult(goal, False, time.monotonic() - start, state="the stack stopped")

    def close(self) -> None:
        for h in (self.status, self.planned, self.truth):
            h.undeclare()


# ---- after the run: the recording --------------------------------------------------------------------------------


def diagnostics_at(paths: list[Path], instants: list[float]) -> list[dict[str, dict[str, str]]]:
    """For each wall time of `instants` (inf: the end), every component's newest recorded diagnostic values stamped
    at or before it."""
    out: list[dict[str, dict[str, str]]] = [{} for _ in instants]
    for path in paths:
        for _key, msg in iter_decoded(path, [topics.robot_key(NS, topics.DIAGNOSTICS)]):
            stamp = msgs.to_seconds(msg.header.stamp)
            for seen, instant in zip(out, instants, strict=True):
                if stamp <= instant:
                    seen.update({st.name: msgs.diagnostic_values(st) for st in msg.status})
    return out


def recorded_stamps(paths: list[Path], keys: list[str]) -> dict[str, np.ndarray]:
    """Header stamps [s] of each key over the given recordings, sorted."""
    out: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for path in paths:
        for key, ch in read_columns(path, keys).items():
            if len(ch):
                out[key].append(ch.stamp_ns() * 1e-9)
    return {k: np.sort(np.concatenate(v)) if v else np.array([]) for k, v in out.items()}


def mirrored_frames(paths: list[Path]) -> int:
    """Frames in the recorded robot/can/tx mirror."""
    n = 0
    for path in paths:
        with open(path, "rb") as f:
            for _s, _c, message in make_reader(f).iter_messages(topics=[f"/{topics.robot_key(NS, topics.CAN_TX)}"]):
                n += len(wire.decode(message.data)[2])
    return n


def loss_figures(stats: Stats, paths: list[Path], t0: float, t1: float, diag_end: dict[str, dict[str, str]],
                 info: dict[str, Any]) -> list[Loss]:
    keys = {"cmd": topics.robot_key(NS, topics.WHEEL_CMD), "ticks": topics.robot_key(NS, topics.WHEEL_TICKS),
            "odom": topics.robot_key(NS, topics.ODOM), "truth": topics.sim_key(topics.GROUND_TRUTH, NS),
            "cmd_vel": topics.robot_key(NS, topics.CMD_VEL)}
    rec = recorded_stamps(paths, list(keys.values()))
    sent = stats.stamps("control", "command_age")
    sent = sent[(sent >= t0 + EDGE_S) & (sent <= t1 - EDGE_S)]  # the window's, as control sent them
    at_motors = stats.stamps("emu", "command_age")
    cmd = rec[keys["cmd"]]
    out = [
        Loss(f"{keys['cmd']} control -> recorder", "control's command_age stamps matched to the MCAP's", len(sent),
             matched(sent, cmd), True),
        Loss(f"{keys['cmd']} control -> bridge -> CAN -> firmware_emu",
             "control's command_age stamps matched to both Set_Input_Vel frames of the emulator's command_age",
             len(sent), matched(sent, at_motors, times=2), True),
    ]
    lo, hi = t0 + EDGE_S, t1 - EDGE_S
    out.append(Loss(f"{keys['cmd']} control periods", "20 ms phase-lock periods of the window holding a recorded "
                    "command", *periods_held(cmd, CONTROL_PERIOD_NS, lo, hi), True))
    bridge, emu = diag_end.get("bridge", {}), diag_end.get("emu", {})
    tx, rx = int(bridge.get("tx_frames", 0)), int(emu.get("rx_frames", 0))
    out.append(Loss("CAN bridge -> firmware_emu, whole run", "the bridge's tx_frames against the emulator's rx_frames, "
                    "final diagnostics; bring-up frames sent before the emulator's bus subscription reached the bridge "
                    "are in it (the bridge re-sends them until both axes are up)", tx, rx, False))
    out.append(Loss(f"{topics.robot_key(NS, topics.CAN_TX)} mirror, whole run", "frames recorded against the "
                    "bridge's tx_frames", tx, mirrored_frames(paths), False))
    for name in ("ticks", "odom", "truth"):
        out.append(Loss(f"{keys[name]} grid", f"{1000 * ENCODER_PERIOD_S:.0f} ms slots of the window holding a "
                        "recorded stamp", *grid_gaps(rec[keys[name]], ENCODER_PERIOD_S, lo, hi), False))
    out.append(Loss(f"{keys['cmd_vel']} control periods", "20 ms phase-lock periods of the window holding a recorded "
                    "twist", *periods_held(rec[keys["cmd_vel"]], CONTROL_PERIOD_NS, lo, hi), False))
    info["bridge_commands_total"] = int(bridge.get("commands", 0))
    info["recorded_commands_total"] = len(cmd)
    return out


def bursts(misses: list[tuple[str, str, float, float]], gap: float = 0.1) -> list[dict[str, Any]]:
    """Misses (component, stage, time, ms), sorted by time, grouped into bursts no more than `gap` [s] apart: one
    process late on its own, or the whole loop late at once (a stall of the computer, not of a stage)."""
    out: list[dict[str, Any]] = []
    for component, stage, at, ms in sorted(misses, key=lambda m: m[2]):
        if out and at - out[-1]["end"] <= gap:
            b = out[-1]
        else:
            b = {"t": at, "end": at, "samples": 0, "worst_ms": 0.0, "where": set()}
            out.append(b)
        b["end"], b["samples"], b["worst_ms"] = at, b["samples"] + 1, max(b["worst_ms"], ms)
        b["where"].add(f"{component}.{stage}")
    for b in out:
        b["where"] = sorted(b["where"])
        b["components"] = sorted({w.split(".")[0] for w in b["where"]})
    return out


class StealSampler:
    """The hypervisor's steal (/proc/stat), sampled every `period` on a thread of the soak, so that each burst of
    misses can be set against what the host took from this VM's CPUs around it, and against how often any stretch of
    the same length lost CPU time to it (`steal_baseline`): misses that come with steal far more often than chance
    are the host's pauses, which no code in the guest can prevent; misses without it are the stack's own."""

    def __init__(self, period: float = 0.02) -> None:
        self.period = period
        self.times, self.ticks = array("d"), array("q")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="steal", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while True:
            self.times.append(time.time())
            self.ticks.append(steal_ticks())
            if self._stop.wait(self.period):
                return


def steal_within(times: Sequence[float], ticks: Sequence[int], t0: float, t1: float) -> int:
    """[clock ticks] stolen from the last sample at or before t0 to the first at or after t1 (so a pause between
    two samples is never missed; the stretch grows by up to a sampling period at each end)."""
    if not times:
        return 0
    i = max(bisect_right(times, t0) - 1, 0)
    j = min(bisect_left(times, t1), len(times) - 1)
    return ticks[j] - ticks[i] if j > i else 0


def steal_baseline(times: Sequence[float], ticks: Sequence[int], span: float, lo: float, hi: float) -> float:
    """The fraction of the back-to-back stretches of `span` [s] tiling [lo, hi] that lost any CPU time to steal."""
    n = int((hi - lo) // span) if span > 0 else 0
    if n == 0:
        return math.nan
    return sum(steal_within(times, ticks, lo + k * span, lo + (k + 1) * span) > 0 for k in range(n)) / n


def own_ticks() -> int:
    """CPU time of this process so far [clock ticks]."""
    t = os.times()
    return round((t.user + t.system) * CLK_TCK)


def delta(start: dict[str, dict[str, str]], end: dict[str, dict[str, str]], name: str, key: str) -> int | None:
    if name not in end or key not in end[name]:
        return None
    return int(end[name][key]) - int(start.get(name, {}).get(key, 0))


# ---- the soak ------------------------------------------------------------------------------------------------------


def soak(duration: float, viewer: str = "none", overrides: tuple[str, ...] = (), keep: Path | None = None,
         log: Callable[[str], None] = print) -> Figures:
    """Run the soak; the figures (judge them with `judge`). `keep`: a directory for the run's logs and summary."""
    limit = duration + 3 * GOAL_TIMEOUT * len(GOALS) + 600  # [s] the launcher's own timeout: never reached
    run = StackRun(f"scenario.timeout={limit:.0f}", f"scenario.settle_time={limit:.0f}", *overrides, viewer=viewer)
    with run:
        run.session.close()
        run.session = observer_session(run.endpoint)
        run.stats(time.time())  # the first ask (routes to every queryable set up) is made in the warm-up
        driver = Driver(run.session)
        alive = lambda: run.proc is not None and run.proc.poll() is None  # noqa: E731
        started = time.monotonic()
        warmup: list[GoalResult] = []
        i = 0
        log(f"soak: stack up on {run.endpoint}; warming up (at least {WARMUP_GOALS} goals and {WARMUP_MIN_S:.0f} s)")
        while alive() and (i < WARMUP_GOALS or time.monotonic() - started < WARMUP_MIN_S):
            warmup.append(driver.drive(GOALS[i % len(GOALS)], alive, lambda: None))
            i += 1
        warmup_s = time.monotonic() - started
        steal = StealSampler()
        steal.start()
        t0, steal0, m0, own0 = time.time(), cpu_steal(), machine(run.endpoint), own_ticks()
        first = snapshot(run.endpoint)
        stats = Stats(run.session, t0)
        stats.ask_all()
        series = [{"t": 0.0, "other_rt": m0[2], **{n: x.row() for n, x in first.items()}}]
        log(f"soak: warm-up done after {warmup_s:.0f} s ({len(warmup)} goals); measuring for {duration:.0f} s")
        next_ask, next_series = time.monotonic() + ASK_S, time.monotonic() + SERIES_S
        end = time.monotonic() + duration

        def between() -> None:
            nonlocal next_ask, next_series
            if time.monotonic() >= next_ask:
                next_ask = time.monotonic() + ASK_S
                stats.ask_next()
            if time.monotonic() >= next_series:
                next_series = time.monotonic() + SERIES_S
                series.append({"t": round(time.time() - t0, 1), "other_rt": machine(run.endpoint)[2],
                               **{n: x.row() for n, x in snapshot(run.endpoint).items()}})

        goals: list[GoalResult] = []
        while alive() and time.monotonic() < end:
            g = driver.drive(GOALS[i % len(GOALS)], alive, between)
            goals.append(g)
            i += 1
            log(f"soak: {time.monotonic() - end + duration:5.0f} s  goal {g.goal}: "
                + (f"reached in {g.seconds:.1f} s, {1000 * g.position_error_m:.1f} mm off" if g.reached
                   else f"NOT reached ({g.state})"))
        t1, steal1, m1, own1 = time.time(), cpu_steal(), machine(run.endpoint), own_ticks()  # the window's end
        steal.stop()
        stats.ask_all()
        last = snapshot(run.endpoint)
        series.append({"t": round(t1 - t0, 1), "other_rt": m1[2], **{n: x.row() for n, x in last.items()}})
        driver.close()
        run.stop()
        gone = time.monotonic() + 30
        while processes(run.endpoint) and time.monotonic() < gone:
            driver.pause.wait(0.1)  # polling for the stack's processes to be gone
        orphans = sorted(processes(run.endpoint))
        (run_dir,) = sorted(Path(run.tmp.name).iterdir())
        paths = recordings(run_dir)
        summary_path = run_dir / "summary.json"
        launcher_summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        diag0, diag1, diag_end = diagnostics_at(paths, [t0, t1, math.inf])
        info: dict[str, Any] = {"endpoint": run.endpoint, "t0_wall": t0, "cpu_steal_s": round(steal1 - steal0, 2),
                                "load_average": os.getloadavg(),
                                "launcher_exit": run.proc.returncode if run.proc else None,
                                "asks": len(stats.asks), "recordings": [p.name for p in paths]}
        loss = loss_figures(stats, paths, t0, t1, diag_end, info)
        info["launcher_summary_overruns"] = launcher_summary.get("overruns", {})
        info["control_late"] = {k: delta(diag0, diag1, "control", k) for k in ("late_odometry_ticks", "stale_odometry")}
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            shutil.rmtree(keep / "run", ignore_errors=True)
            shutil.copytree(run_dir, keep / "run", ignore=shutil.ignore_patterns("*.mcap", "*.rrd"))
            (keep / "run" / "logs" / "launcher.log").write_text("".join(run.lines))
    expected = [n for n in NAMES.values() if viewer != "off" or n != "view"]
    procs = process_figures(expected, first, last, stats, (diag0, diag1), t1 - t0)
    misses = sorted((c, s, at, 1000 * lat) for c, stages in stats.tallies.items() for s, t in stages.items()
                    for at, lat in t.misses)
    info["asks_at"] = [(round(t - t0, 2), c) for t, c in stats.asks]
    stack_ticks = sum(b.ticks - first[n].ticks for n, b in last.items() if n in first and b.pid == first[n].pid)
    info["machine"] = machine_figures(m0, m1, stack_ticks, own1 - own0, t1 - t0, series)
    info.update(burst_figures(misses, steal, t0, t1))
    return Figures(t1 - t0, warmup_s, procs, loss, goals, warmup, launcher_summary.get("restarts", {}), orphans,
                   [n for n in expected if n not in first], [(c, s, round(at - t0, 3), ms) for c, s, at, ms in misses],
                   info, series)


def process_figures(expected: list[str], first: dict[str, Any], last: dict[str, Any], stats: Stats,
                    diags: tuple[dict[str, Any], dict[str, Any]], window_s: float) -> dict[str, ProcessFigures]:
    """Per process at both ends of the window: pids, RSS, shared memory, fds, CPU, its stages' latency figures and,
    for the loop-only components, the deadlines their clock loop skipped."""
    procs: dict[str, ProcessFigures] = {}
    for name in expected:
        if name not in first:
            continue
        a, b = first[name], last.get(name)
        p = ProcessFigures(name, a.pid, b.pid if b else None, a.rss, b.rss if b else 0, a.shmem, b.shmem if b else 0,
                           a.fds, b.fds if b else 0)
        if b is not None and b.pid == a.pid:
            p.cpu_pct = 100.0 * (b.ticks - a.ticks) / CLK_TCK / window_s
        p.stages = {stage: t.figures() for stage, t in stats.tallies.get(name, {}).items()}
        if name in LOOP_ONLY:
            p.loop_missed = delta(*diags, name, "missed_deadlines")
        procs[name] = p
    return procs


def machine_figures(m0: tuple[int, int, list[int]], m1: tuple[int, int, list[int]], stack_ticks: int,
                    own_ticks_used: int, window_s: float, series: list[dict[str, Any]]) -> dict[str, Any]:
    """The whole computer over the window: its CPUs, how busy, the stack's share, the rest's and the soak's own."""
    cores = (m1[1] - m0[1]) / CLK_TCK / window_s  # all CPUs' time per second of the window
    return {
        "cpus": round(cores, 2),
        "busy_pct": round(100.0 * (m1[0] - m0[0]) / (m1[1] - m0[1]), 1),  # [% of all CPUs], steal included
        "stack_pct": round(100.0 * stack_ticks / CLK_TCK / window_s, 1),  # [% of one core]
        # [% of one core] the rest of the computer: /proc/stat samples ticks, /proc/<pid>/stat accounts exactly, so
        # near 0 this can come out a few points negative
        "others_pct": round(100.0 * (m1[0] - m0[0] - stack_ticks - own_ticks_used) / CLK_TCK / window_s, 1),
        "soak_pct": round(100.0 * own_ticks_used / CLK_TCK / window_s, 1),
        "other_rt_processes": sorted({pid for row in series for pid in row.get("other_rt", [])}),
    }


def burst_figures(misses: list[tuple[str, str, float, float]], steal: StealSampler, t0: float,
                  t1: float) -> dict[str, Any]:
    """The misses grouped in bursts, each with the steal over its span, and how often any stretch of the median
    burst's length lost CPU time to the hypervisor (the baseline to judge a burst's steal against)."""
    out: dict[str, Any] = {}
    grouped = bursts(misses)
    spans = []
    for b in grouped:  # a burst spans from the start of its worst delay to its last late sample
        began = b["t"] - b["worst_ms"] / 1000
        b["steal_ticks"] = steal_within(steal.times, steal.ticks, began, b["end"])
        spans.append(b["end"] - began)
    spans.sort()
    if spans:
        span = spans[len(spans) // 2]
        out["steal_baseline"] = {"span_s": round(span, 4),
                                 "fraction": steal_baseline(steal.times, steal.ticks, span, t0, t1)}
    out["miss_bursts"] = [{**b, "t": round(b["t"] - t0, 3), "end": round(b["end"] - t0, 3)} for b in grouped]
    return out


# ---- the report ----------------------------------------------------------------------------------------------------


def table(f: Figures, failures: list[str]) -> str:
    mb = 2**20
    lines = [f"soak: {f.duration_s:.0f} s window after {f.warmup_s:.0f} s of warm-up, {len(f.goals)} goals "
             f"({sum(g.reached for g in f.goals)} reached)",
             f"{'process':<13} {'pid':>7} {'CPU':>6} {'RSS start':>9} {'RSS end':>8} {'growth':>7} {'of it shm':>13} "
             f"{'fds':>9} "
             f"{'>10ms':>6} {'samples':>8} {'worst':>8} {'overruns':>8}"]
    for name, p in f.processes.items():
        misses = "n/a" if p.misses is None else str(p.misses)
        n = sum(s.n for s in p.stages.values())
        worst = max((s.max_ms for s in p.stages.values()), default=math.nan)
        overruns = sum(s.overruns for s in p.stages.values()) if p.stages else None
        if p.loop_missed is not None:
            misses, overruns = "n/a", p.loop_missed  # a clock loop's skipped deadlines
        lines.append(f"{name:<13} {p.pid_start or 0:>7} {p.cpu_pct:5.1f}% {p.rss_start / mb:8.1f}M "
                     f"{p.rss_end / mb:7.1f}M "
                     f"{100 * p.rss_growth:6.1f}% {p.shm_start / mb:5.1f}->{p.shm_end / mb:5.1f}M "
                     f"{p.fds_start:>4}->{p.fds_end:<4} {misses:>6} "
                     f"{n if p.stages else '':>8} {'' if math.isnan(worst) else f'{worst:.1f}ms':>8} "
                     f"{'' if overruns is None else overruns:>8}")
    lines.append("per stage (window): n, p50 / p99 / max [ms], samples above 10 ms")
    for name, p in f.processes.items():
        for stage, s in p.stages.items():
            lines.append(f"  {name + '.' + stage:<36} {s.n:>7}  {s.p50_ms:6.2f} / {s.p99_ms:6.2f} / {s.max_ms:7.2f}"
                         f"  {s.over}")
    if f.misses_seen:
        b = f.info.get("miss_bursts", [])
        whole = sum(1 for x in b if len(x["components"]) >= 3)
        lines.append(f"  samples above 10 ms: {len(f.misses_seen)} in {len(b)} bursts, {whole} of them late in three "
                     f"or more processes at once; CPU steal {f.info.get('cpu_steal_s', 0):.2f} s over the window")
        base = f.info.get("steal_baseline")
        if base is not None:
            with_steal = sum(1 for x in b if x.get("steal_ticks", 0) > 0)
            lines.append(f"  bursts that came with steal: {with_steal} of {len(b)}; of all the window's stretches "
                         f"of {1000 * base['span_s']:.0f} ms (a burst's median span), {100 * base['fraction']:.0f} % "
                         f"did")
            judged = [x for x in b if any(w.split(".")[1] not in AGE_STAGES for w in x["where"])]
            if judged:
                lines.append("  bursts with a compute stage late: " + ", ".join(
                    f"{x['t']:.1f} s ({'+'.join(x['components'])}; "
                    f"{1000 * x.get('steal_ticks', 0) / CLK_TCK:.0f} ms of steal)" for x in judged))
    m = f.info.get("machine")
    if m:
        lines.append(f"  the computer: {m['cpus']:.0f} CPUs {m['busy_pct']:.0f} % busy; the stack took "
                     f"{m['stack_pct']:.0f} % of one, the soak {m['soak_pct']:.0f} %, the rest "
                     f"~{max(0.0, m['others_pct']):.0f} %; "
                     f"real-time processes of others seen: {len(m['other_rt_processes'])}")
    lines.append("message loss:")
    for loss in f.loss:
        lines.append(f"  {loss.what:<58} sent {loss.sent:>7}  received {loss.received:>7}  lost {loss.lost:>5}"
                     f"{'' if loss.judged else '  (info)'}")
    lines.append("RESULT: " + ("all targets met" if not failures else f"{len(failures)} target(s) failed"))
    lines += [f"  FAIL {line}" for line in failures]
    return "\n".join(lines)


def to_json(f: Figures, failures: list[str]) -> dict[str, Any]:
    out = asdict(f)
    for name, p in f.processes.items():
        out["processes"][name].update(rss_growth=p.rss_growth, misses=p.misses)
    for i, loss in enumerate(f.loss):
        out["loss"][i]["lost"] = loss.lost
    out["targets"] = {"rss_growth": RSS_GROWTH, "fd_slack": FD_SLACK, "miss_s": MISS_S, "lost": 0,
                      "goal_m": REACH_M, "goal_rad": REACH_RAD}
    out["failures"] = failures
    out["page_size"] = PAGE
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench soak", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION, metavar="S",
                        help=f"seconds of the measuring window, after the warm-up (default {DEFAULT_DURATION:.0f})")
    parser.add_argument("--viewer", choices=["none", "off"], default="none",
                        help="none: the viewer process runs, writing run.rrd (as `make run`); off: no viewer")
    parser.add_argument("--out", default="runs/soak", metavar="DIR",
                        help="soak.json, and the run's logs and summary, go here (default runs/soak)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="passed on to `trundle run`")
    args = parser.parse_args(argv)
    out = Path(args.out)
    figures = soak(args.duration, args.viewer, tuple(args.overrides), keep=out)
    failures = judge(figures)
    print(table(figures, failures))
    out.mkdir(parents=True, exist_ok=True)
    (out / "soak.json").write_text(json.dumps(to_json(figures, failures), indent=1))
    print(f"figures in {out / 'soak.json'}, the run's logs in {out / 'run'}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
