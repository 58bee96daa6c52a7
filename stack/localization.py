"""Localization process: wheel odometry from encoder tick increments, published as nav_msgs/Odometry.

Thin shell over `stack.core.odometry.TickOdometry` (exact integration by default, section 11.7): each ticks message is
integrated on arrival and the odometry goes out at once, with the ticks' stamps; no clock enters the computation.
Details: docs/runtime.md#localization
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from typing import Any

from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D
from stack.core.odometry import Calibration, TickOdometry
from stack.odometry_store import OdometryStore
from trundle import topics
from trundle.component import Component, run_main
from trundle.config import Config
from trundle.fast_cdr import OdometryCdr, Ticks, wheel_ticks
from trundle.log_budget import LogBudget
from trundle.rate import PhaseLock

log = logging.getLogger("localization")

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"


def wheel_indices(names: list[str]) -> tuple[int, int] | None:
    try:
        return names.index(topics.WHEEL_JOINTS[0]), names.index(topics.WHEEL_JOINTS[1])
    except ValueError:
        return None


class LocalizationCore:
    """Odometry from a stream of wheel-tick messages: `on_ticks` integrates one, `output` is the odometry message of
    the state after the last one. Deterministic in the messages alone (their stamps and counts), which is what lets
    `tools.logs.resim` re-run it on a log and get the recorded odometry back bit for bit."""

    def __init__(self, cfg: Config, counters: Any) -> None:
        loc = cfg.localization
        self.cfg = cfg
        self.counters = counters
        self.odometry = TickOdometry(
            DiffDrive(cfg.robot.wheel_radius, cfg.robot.wheel_separation),
            cfg.robot.counts_per_wheel_turn,
            loc.method,
            Pose2D(*(float(v) for v in loc.initial_pose)),
            Calibration(loc.left_radius_scale, loc.right_radius_scale, loc.separation_scale),
        )
        self.phase = PhaseLock(loc.rate_hz)
        self._odometry = OdometryCdr(ODOM_FRAME, BASE_FRAME)
        self._stamp_ns: int | None = None  # of the last ticks integrated: the odometry's stamp, exactly

    def on_ticks(self, ticks: Ticks) -> bytes | None:
        """Integrate one ticks message; the nav_msgs/Odometry payload (CDR) to publish (None when the ticks are
        refused, or not the first of their localization period)."""
        if not self._integrate(ticks):
            return None
        return self.output() if self.phase.due(ticks.stamp_ns) else None

    def _integrate(self, ticks: Ticks) -> bool:
        idx = wheel_indices(ticks.name)
        if idx is None or len(ticks.shadow_count) != len(ticks.name):
            self.counters.inc("bad_ticks")
            log.error("wheel ticks without %s/%s or with mismatched arrays: %s", *topics.WHEEL_JOINTS, ticks.name)
            return False
        robot = self.cfg.robot
        cpt = ticks.counts_per_wheel_turn
        if cpt and any(not math.isclose(c, robot.counts_per_wheel_turn) for c in cpt):
            self.counters.inc("cpr_mismatch")
            log.error("ticks report %s counts per wheel turn, config says %.0f: fix robot.encoder_cpr/gear_ratio",
                      cpt, robot.counts_per_wheel_turn)
        stamp = ticks.stamp
        # raw counts are motor-side; the mount direction makes them positive forward (modular arithmetic stays exact)
        left = robot.left.direction * ticks.shadow_count[idx[0]]
        right = robot.right.direction * ticks.shadow_count[idx[1]]
        if not self.odometry.update(left, right, stamp):
            self.counters.inc("out_of_order")
            log.warning("dropping wheel ticks stamped %.6f, not after %.6f", stamp, self.odometry.stamp)
            return False
        self._stamp_ns = ticks.stamp_ns
        return True

    def output(self) -> bytes | None:
        """nav_msgs/Odometry (CDR) of the current state, stamped with the last ticks integrated; None before any."""
        o = self.odometry
        if o.stamp is None:
            return None
        p, tw = o.pose, o.twist
        return self._odometry.encode(o.stamp, p.x, p.y, p.theta, tw.v, tw.omega, stamp_ns=self._stamp_ns)


def run(cfg: Config, _args: argparse.Namespace) -> int:
    comp = Component("localization", cfg)
    core = LocalizationCore(cfg, comp.counters)
    pub = comp.publisher(topics.ODOM)
    lock = threading.Lock()  # Zenoh may call back on more than one receive thread
    period = 1.0 / cfg.localization.rate_hz
    compute = comp.stage("ticks_to_odom", period)  # ticks in -> odometry out
    age = comp.stage("odom_age")  # the encoder sample instant -> odometry out
    newest: list[bytes | None] = [None]  # the last odometry sent, for queries
    max_future = cfg.localization.max_future_stamp
    logs = LogBudget(log)
    store = resume(core, cfg, comp)

    def on_ticks(ticks: Ticks, arrival: float) -> None:
        ahead = ticks.stamp - arrival
        if max_future > 0 and ahead > max_future:  # the clock only judges; it never enters the integration
            comp.counters.inc("future_ticks")
            logs.log(logging.ERROR, "refusing wheel ticks stamped %.3f s in the future (localization.max_future_stamp "
                     "= %g s): check the clocks of the bus side", ahead, max_future)
            return
        with lock:
            out = core.on_ticks(ticks)
            stamp = core.odometry.stamp
            if store is not None and (state := core.odometry.snapshot()) is not None:
                store.write(state)
        if out is None:
            return
        pub.put_bytes(out)
        newest[0] = out
        now = time.time()
        compute.add(now - arrival, now)
        age.add(now - stamp, now)
        comp.counters.inc("published")

    comp.subscribe(topics.WHEEL_TICKS, on_ticks, timed=True, decode=wheel_ticks)
    comp.answer(topics.ODOM, lambda: newest[0])
    comp.ready()
    log.info("odometry: %s integration, r=%.4f m, d=%.4f m, %.0f counts/wheel turn, published on the first ticks of "
             "each %.1f ms", cfg.localization.method, cfg.robot.wheel_radius, cfg.robot.wheel_separation,
             cfg.robot.counts_per_wheel_turn, 1000 * period)
    try:
        while not comp.stop.wait(1.0):
            comp.diagnostics()
    finally:
        comp.close()
        if store is not None:
            store.close()
    return 0


def resume(core: LocalizationCore, cfg: Config, comp: Component) -> OdometryStore | None:
    """Open localization.state_file; go on from the state in it when it is recent (a restart), else start a new
    frame. None when no file is configured."""
    loc = cfg.localization
    if not loc.state_file:
        return None
    store = OdometryStore(loc.state_file)
    state = store.load()
    if state is None:
        return store
    age = time.time() - state.stamp
    if 0 <= age <= loc.resume_within:
        core.odometry.resume(state)
        comp.counters.inc("resumed")
        log.warning("resuming the odom frame from %s: pose (%.3f m, %.3f m, %.3f rad) of %.2f s ago; the wheels' "
                    "rotation since then comes with the next ticks", loc.state_file, state.x, state.y, state.theta,
                    age)
    else:
        log.info("not resuming from %s: its state is %.1f s old (localization.resume_within = %g s); a new odom "
                 "frame starts at %s", loc.state_file, age, loc.resume_within, loc.initial_pose)
    return store


def main(argv: list[str] | None = None) -> int:
    return run_main("localization", run, argv, __doc__ or "")
