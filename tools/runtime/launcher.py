"""`trundle run`: launch every component as its own process, drive a scenario, stop cleanly, print a summary.

Owns a run's processes: start order and readiness, the goal or case, respawns, the stop in reverse data-flow order,
and, before anything arms real motor controllers, the CAN preflight and the watchdog proof.
Details: docs/tools.md#launcher
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import zenoh
from mcap.reader import make_reader

from stack.control import controller_from
from stack.core.cases import CASES, Case, simulate_case
from stack.core.controllers import ControllerError
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, wrap_angle
from tools.analysis import scenarios
from tools.logs.log_columns import read_columns
from trundle import msgs, topics
from trundle.component import (
    add_can_args,
    add_common_args,
    can_overrides,
    config_from_args,
    glue_negative_lists,
    setup_logging,
    stop_on_signals,
)
from trundle.config import LAUNCHED, REALTIME_LOOP, Config, ConfigError
from trundle.transport import (
    ALIVE_PREFIX,
    Counter,
    EndpointInUseError,
    Inbox,
    Newest,
    Publisher,
    direct,
    open_session,
)

DESCRIPTION = """\
Launch every component as its own process, drive a scenario, stop cleanly, print a summary.

Starts the recorder and viewer, then emulator, bridge, localization, planning and control; waits until all of them
are ready and odometry is live, sends the goal, waits until control reports the goal reached (or the scenario times
out), then stops the components with SIGINT (SIGKILL after a grace period). Ctrl-C and SIGTERM stop the same way. A
component that dies mid-run is restarted (launcher.respawn), each restart logged and counted in the summary. The run
directory (under --out-dir, named by the start time) holds run.mcap, run.rrd (unless --viewer off), config.json,
summary.json and logs/, one file per component.

Against real motor controllers: `trundle run --no-emulator --can-interface socketcan --can-channel can0` starts no
emulator and first runs the CAN preflight (`trundle can check`: both wheels' nodes heard at the configured rates,
with no error), then the watchdog proof (`trundle can prove-watchdog`: each axis armed at zero velocity must be
idled by its own watchdog once commands stop; --skip-watchdog-proof leaves it out, unsafe); if anything is off it
says what and starts nothing that would arm the motors (exit 1). An axis that drops out is not re-armed by itself
then (bridge.rearm = never unless you --set it). There is no ground truth then: the summary reports odometry and
control's own verdict. --can-log FORMAT also writes the raw frames as a candump log, ASC or BLF in the run
directory. --viewer off runs no viewer process (a headless robot computer), --ready-timeout gives slow machines
longer to start.

Deployment roles (--role, the shipped profiles trundle/profiles/ROLE.toml): --role robot starts the emulator (with
--no-emulator none: the real controllers are checked as above), the bridge, localization and control, joins the
router of zenoh.connect and serves until stopped, sending no goal; --role base starts planning, the recorder and the
viewer as clients of that router, waits for the robot's loop to be heard through it, sends the goal and ends when it
is reached. --role all (the default) runs everything here.

With --scenario NAME one of the chapter's cases (listed below) runs instead: every process gets the case's
configuration (your own --set still wins), the launcher sends the case's goal or reference path, runs for the case's
duration in message time, and judges the recorded run against the pure simulation of the same case (summary.json,
key "scenario").

Exit 0 when the goal is reached (--role robot: when it served until stopped), 1 when it is not or the preflight
refuses, 2 for a bad config or a Zenoh endpoint in use, 130 when stopped by Ctrl-C or SIGTERM.
Details: docs/tools.md#launcher
"""

log = logging.getLogger("launcher")

READY_TIMEOUT = 30.0  # [s] default for every component to announce itself
CAN_LOG_SUFFIX = {"candump": ".log", "asc": ".asc", "blf": ".blf"}
RESEND_AFTER = 3.0  # [s] before a goal or reference path that planning does not serve is sent again
LIVE_SLACK = 0.03  # [s] odometry within an encoder and a localization period plus this of now counts as live
LIVE_FOR = 0.5  # [s] it must stay live this long before the goal or reference goes out
LIVE_TIMEOUT = 15.0  # [s] beyond this the run starts anyway, with a warning
STOP_GRACE = 5.0  # [s] between SIGINT and SIGKILL
AWAIT_RECORDER_S = 3.0  # [s] zenoh.await_subscribers of the run's processes when it records (unless --set)


def _set_pdeathsig() -> None:
    # Linux: the child gets SIGTERM if the launcher dies, whatever the cause.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "wb") as out:
            self.proc = subprocess.Popen(self.argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         preexec_fn=_set_pdeathsig, start_new_session=True)
        log.info("started %-13s pid %d (log %s)", self.name, self.proc.pid, self.log_path)

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class Watch:
    """What the launcher watches on Zenoh, looked at when it polls (a few times a second): readiness (liveliness),
    control's state and the odometry stamp it acted on (control/status), planning's goal and path, every process's
    diagnostics, and odometry while waiting for it to be live. Zenoh keeps the newest sample of each (the diagnostics:
    all of them) until then, so nothing runs in Python per message. The summary's poses come from the log afterwards.
    """

    def __init__(self, session: Any, ns: str, counters: Counter) -> None:
        self.lock = threading.Lock()
        self.alive: set[str] = set()
        prefix = f"{ns}/{ALIVE_PREFIX}/"

        def on_alive(sample: Any) -> None:
            name = str(sample.key_expr)[len(prefix):]
            with self.lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.alive.add(name)
                else:
                    self.alive.discard(name)

        def newest(topic: topics.Topic) -> Newest:
            return Newest(session, topics.robot_key(ns, topic), topic.type, counters)

        self._alive = session.liveliness().declare_subscriber(f"{prefix}*", direct(on_alive), history=True)
        self.status, self.goal, self.path = newest(topics.CONTROL_STATUS), newest(topics.PLANNED_GOAL), \
            newest(topics.PLAN)
        self.odom: Newest | None = newest(topics.ODOM)
        self._diag_inbox = Inbox(session, topics.robot_key(ns, topics.DIAGNOSTICS), capacity=1000)
        self._counters = counters
        self._diagnostics: dict[str, dict[str, str]] = {}

    def ready(self, wanted: set[str]) -> set[str]:
        """The components of `wanted` not alive yet."""
        with self.lock:
            return wanted - self.alive

    def control(self) -> tuple[str, float | None]:
        """Control's state, and the stamp [s] of the odometry its last tick acted on (None if it had none)."""
        msg = self.status.get()
        if msg is None or not msg.status:
            return "", None
        used = msgs.diagnostic_values(msg.status[0]).get("odom_stamp", "")
        return msg.status[0].message, int(used) / 1e9 if used else None

    def odometry(self) -> tuple[float, Pose2D] | None:
        msg = self.odom.get() if self.odom is not None else None
        return None if msg is None else (msgs.to_seconds(msg.header.stamp), Pose2D(*msgs.pose_xytheta(msg.pose.pose)))

    def stop_odometry(self) -> None:
        """Odometry is only watched until it is live."""
        if self.odom is not None:
            self.odom.undeclare()
            self.odom = None

    def diagnostics(self) -> dict[str, dict[str, str]]:
        """The newest diagnostic values of every process that sent any."""
        for msg in self._diag_inbox.messages(msgs.DIAGNOSTIC_ARRAY, self._counters):
            for st in msg.status:
                self._diagnostics[st.name] = msgs.diagnostic_values(st)
        return dict(self._diagnostics)

    def close(self) -> None:
        for h in (self._alive, self.status, self.goal, self.path, self.odom, self._diag_inbox):
            if h is not None:
                with contextlib.suppress(Exception):
                    h.undeclare()


def component_argv(name: str, args: argparse.Namespace, cfg: Config, run_dir: Path, attempt: int = 0) -> list[str]:
    """`trundle <name>` with the run's config; name may be a command and its subcommand ("can check"). A restarted
    recorder or viewer (`attempt` > 0) writes a file of its own, so that nothing the first one wrote is lost."""
    argv = [sys.executable, "-m", "trundle", *name.split(), "--zenoh", cfg.zenoh.endpoint, "--log-level",
            args.log_level, "--role", getattr(args, "role", "all")]
    if args.config:
        argv += ["--config", args.config]
    for o in args.overrides:
        argv += ["--set", o]
    suffix = f".{attempt}" if attempt else ""
    if name == "record":
        argv += ["--out", str(run_dir / f"run{suffix}.mcap")]
    elif name == "view":
        argv += ["--out", str(run_dir / f"run{suffix}.rrd"), "--viewer", args.viewer]
    return argv


def new_run_dir(base: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(100):
        run_dir = base / (stamp if i == 0 else f"{stamp}-{i}")
        try:
            run_dir.mkdir(parents=True)
            return run_dir
        except FileExistsError:
            continue
    raise RuntimeError(f"cannot create a run directory under {base}")


class Launcher:
    def __init__(self, cfg: Config, args: argparse.Namespace) -> None:
        self.cfg = cfg
        self.args = args
        self.ns = cfg.robot.namespace
        self.stop = threading.Event()
        self.watch: Watch | None = None
        self.counters = Counter()
        self.run_dir = new_run_dir(Path(args.out_dir))
        if args.can_log:
            cfg.bridge.can_log = str(self.run_dir / f"can{CAN_LOG_SUFFIX[args.can_log]}")
            args.overrides.append(f"bridge.can_log={json.dumps(cfg.bridge.can_log)}")
        if not cfg.localization.state_file:  # a restarted localization goes on in the same odom frame
            cfg.localization.state_file = str(self.run_dir / "odometry.state")
            args.overrides.append(f"localization.state_file={json.dumps(cfg.localization.state_file)}")
        user_set = any(o.split("=", 1)[0].strip() == "zenoh.await_subscribers" for o in args.overrides)
        if "record" in cfg.launcher.components and not cfg.zenoh.await_subscribers and not user_set:
            # the recorder is up before the stack starts: each process waits for its subscriptions before it
            # publishes, so that the log holds every stream from its first message
            cfg.zenoh.await_subscribers = AWAIT_RECORDER_S
            args.overrides.insert(0, f"zenoh.await_subscribers={AWAIT_RECORDER_S:g}")
        (self.run_dir / "config.json").write_text(cfg.to_json())
        names = [n for n in LAUNCHED if n in cfg.launcher.components]
        if args.no_emulator and "emu" in names:
            names.remove("emu")
        if args.viewer == "off" and "view" in names:
            names.remove("view")
        self.children = {n: Child(n, component_argv(n, args, cfg, self.run_dir), self.run_dir / "logs" / f"{n}.log")
                         for n in names}
        self.session: Any = None
        self._handles: list[Any] = []
        self.restarts: dict[str, int] = {}  # per component, this run
        self.shutdown_s: dict[str, float] = {}  # how long each took to stop once asked [s]
        self._restart_at: dict[str, float] = {}  # monotonic time a dead component is due to be started again

    # ---- zenoh -----------------------------------------------------------------------------------------------------
    def open(self) -> None:
        self.session = open_session(self.cfg.zenoh, must_own=True, component="launcher", namespace=self.ns)
        self.watch = Watch(self.session, self.ns, self.counters)
        self.goal_pub = Publisher(self.session, topics.robot_key(self.ns, topics.GOAL_POSE), topics.GOAL_POSE.type,
                                  block=True)
        self.reference_pub = Publisher(self.session, topics.robot_key(self.ns, topics.REFERENCE_PATH),
                                       topics.REFERENCE_PATH.type, block=True)

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()
        if self.session is not None:
            self.session.close()

    # ---- processes -------------------------------------------------------------------------------------------------
    def start_and_wait(self, names: list[str]) -> bool:
        for n in names:
            self.children[n].start()
        deadline = time.monotonic() + self.args.ready_timeout
        wanted = set(names)  # a component's liveliness name is its `trundle` command
        assert self.watch is not None
        while not self.stop.is_set():
            missing = self.watch.ready(wanted)
            if not missing:
                return True
            for n in names:
                child = self.children[n]
                if not child.running():
                    code = child.proc.returncode if child.proc else None
                    log.error("%s exited with code %s before it was ready; its log ends:\n%s", n, code, child.tail())
                    return False
            if time.monotonic() > deadline:
                log.error("not ready after %.0f s: %s (see %s; a slow machine may need --ready-timeout)",
                          self.args.ready_timeout, ", ".join(sorted(missing)), self.run_dir / "logs")
                return False
            time.sleep(0.05)  # polling the readiness set; nothing here depends on this being exact
        return False

    def tend(self) -> str | None:
        """Restart the components that died and may be (launcher.respawn), after a backoff that doubles with each
        restart; the name of one that died and may not be (the run then fails), else None."""
        policy, now = self.cfg.launcher, time.monotonic()
        for n, child in self.children.items():
            if child.proc is None or child.running():
                continue
            done = self.restarts.get(n, 0)
            due = self._restart_at.get(n)
            if due is None:
                if n not in policy.respawn or done >= policy.max_respawns:
                    return n
                delay = min(policy.respawn_max_delay, policy.respawn_delay * 2.0**done)
                self._restart_at[n] = now + delay
                self.counters.inc("deaths")
                log.error("%s died (exit %s): restarting it in %.1f s (restart %d of at most %d); its log ends:\n%s",
                          n, child.proc.returncode, delay, done + 1, policy.max_respawns, child.tail())
            elif now >= due:
                del self._restart_at[n]
                self.restarts[n] = done + 1
                self.children[n] = Child(n, component_argv(n, self.args, self.cfg, self.run_dir, done + 1),
                                         self.run_dir / "logs" / f"{n}.{done + 1}.log")
                self.children[n].start()
                log.warning("%s restarted (restart %d)", n, done + 1)
        return None

    def stop_all(self) -> None:
        order = ["control", "planning", "localization", "bridge", "emu", "view", "record"]
        for n in order:
            child = self.children.get(n)
            if child is None or not child.running():
                continue
            assert child.proc is not None
            asked = time.monotonic()
            child.proc.send_signal(signal.SIGINT)
            try:
                child.proc.wait(timeout=STOP_GRACE)
                self.shutdown_s[n] = round(time.monotonic() - asked, 3)
            except subprocess.TimeoutExpired:
                log.error("%s did not stop within %.0f s after SIGINT: killing it", n, STOP_GRACE)
                child.proc.kill()
                child.proc.wait()
            if child.proc.returncode not in (0, -signal.SIGINT):
                log.warning("%s exited with code %s; its log ends:\n%s", n, child.proc.returncode, child.tail())

    def preflight(self) -> bool:
        """`trundle can check` on the configured bus, then `trundle can prove-watchdog` (unless
        --skip-watchdog-proof); False (and why) if the motors must not be armed."""
        log.info("CAN preflight on %s/%s before arming the motors", self.cfg.can.interface, self.cfg.can.channel)
        done = self._can_tool("can check", "preflight", "can-check.log")
        if done is None or done.returncode != 0:
            if done is not None:
                log.error("CAN preflight failed (exit %d): not starting the bridge, nothing is armed%s",
                          done.returncode, f"\n{done.stderr.strip()}" if done.stderr.strip() else "")
            return False
        if self.args.skip_watchdog_proof:
            log.warning("watchdog proof SKIPPED (--skip-watchdog-proof): nothing shows that the motor controllers' "
                        "watchdogs are on; if one is off, a dead host leaves its wheel driving")
            return True
        log.info("watchdog proof: arming both axes at zero velocity until their watchdogs idle them")
        done = self._can_tool("can prove-watchdog", "watchdog proof", "watchdog-proof.log")
        if done is None or done.returncode != 0:
            if done is not None:
                log.error("watchdog proof failed (exit %d): not starting the bridge; the axes it armed were put IDLE"
                          "%s", done.returncode, f"\n{done.stderr.strip()}" if done.stderr.strip() else "")
            return False
        log.info("watchdog proof passed: both axes idle by themselves %g s after commands stop",
                 self.cfg.odrive.watchdog_timeout)
        return True

    def _can_tool(self, command: str, label: str, log_name: str) -> subprocess.CompletedProcess[str] | None:
        """Run `trundle <command>` on the run's config, its output to logs/<log_name> and, line by line, to this
        log; None (logged) if it did not finish within 60 s."""
        argv = component_argv(command, self.args, self.cfg, self.run_dir)
        try:
            done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        except subprocess.TimeoutExpired:
            log.error("the %s did not finish within 60 s: not arming", label)
            return None
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "logs" / log_name).write_text(done.stdout + done.stderr)
        for line in done.stdout.splitlines():
            log.info("%s: %s", label, line)
        return done

    # ---- scenario --------------------------------------------------------------------------------------------------
    def wait_until_live(self) -> bool:
        """Wait until odometry is live: stamped within live_latency() of now for LIVE_FOR in a row.

        Odometry is stamped with the instant the emulator sampled the encoders, so its age is the latency of the whole
        measurement path (bus, bridge, localization). Right after start-up the processes still work off backlogs of
        several hundred milliseconds; a goal or reference sent then would start from a stale pose and the loop would
        run on late data until the backlog clears. False if it never settles within LIVE_TIMEOUT (the run goes on).
        """
        assert self.watch is not None
        start = time.monotonic()
        live_since: float | None = None
        while not self.stop.is_set():
            now = time.monotonic()
            odom = self.watch.odometry()
            age = time.time() - odom[0] if odom is not None else math.inf
            if age <= self.live_latency():
                live_since = live_since if live_since is not None else now
                if now - live_since >= LIVE_FOR:
                    log.info("odometry live (%.0f ms old) after %.1f s", 1000 * age, now - start)
                    return True
            else:
                live_since = None
            if now - start > LIVE_TIMEOUT:
                log.warning("odometry still %.0f ms old after %.0f s: starting anyway", 1000 * age, LIVE_TIMEOUT)
                return False
            time.sleep(0.02)  # polling the observed odometry
        return False

    def live_latency(self) -> float:
        """[s] the age of odometry with no backlog: one encoder period, one localization period, and slack (50 ms
        at the default rates)."""
        return self.cfg.odrive.encoder_period + 1.0 / self.cfg.localization.rate_hz + LIVE_SLACK

    def serve(self) -> bool:
        """Tend the components until stopped (SIGINT/SIGTERM): a robot whose goals come from a base station. False
        if one died and may not be restarted."""
        log.info("serving until stopped (Ctrl-C): goals and plans come from the base station, through %s",
                 ", ".join(self.cfg.zenoh.connect) or self.cfg.zenoh.endpoint)
        self.supervise(lambda _now: False, math.inf, lambda: "")
        return self.stop.is_set()

    def wait_for_loop(self) -> bool:
        """Wait for the real-time loop's components that another computer runs (a base station's launcher: the
        robot's bridge, localization and control, through the router), at most --ready-timeout."""
        remote = {n for n in REALTIME_LOOP if n not in self.children}
        if not remote:
            return True
        log.info("waiting for the robot's %s through %s", ", ".join(sorted(remote)), ", ".join(self.cfg.zenoh.connect))
        deadline = time.monotonic() + self.args.ready_timeout
        assert self.watch is not None
        while not self.stop.is_set():
            missing = self.watch.ready(remote)
            if not missing:
                log.info("the robot's %s are live", ", ".join(sorted(remote)))
                return True
            if time.monotonic() > deadline:
                log.error("the robot's %s not heard within %.0f s: is `trundle run --role robot` running, and does it "
                          "reach the router (zenoh.connect)?", ", ".join(sorted(missing)), self.args.ready_timeout)
                return False
            time.sleep(0.05)  # polling the readiness set
        return False

    def supervise(self, step: Callable[[float], bool], timeout: float, timed_out: Callable[[], str]) -> bool:
        """Call step(seconds since start) every poll until it says done (True); False if a component dies, the
        timeout passes (logging timed_out()) or the launcher is stopped."""
        start = time.monotonic()
        while not self.stop.is_set():
            elapsed = time.monotonic() - start
            if step(elapsed):
                return True
            if self.watch is not None:
                self.watch.diagnostics()  # drained every poll: the summary's figures are the newest, the ring small
            dead = self.tend()
            if dead is not None:
                log.error("%s died during the run%s; its log ends:\n%s", dead,
                          "" if dead not in self.cfg.launcher.respawn else
                          f" after {self.restarts.get(dead, 0)} restarts", self.children[dead].tail())
                return False
            if elapsed > timeout:
                log.error("%s", timed_out())
                return False
            time.sleep(0.05)  # polling the observed state
        return False

    def drive(self, goal: Pose2D) -> bool:
        """Send the goal until planning serves it, then wait for control to report it reached and settled."""
        sc = self.cfg.scenario
        last_send = -math.inf
        arrived_since: float | None = None

        watch = self.watch
        assert watch is not None

        def step(now: float) -> bool:
            nonlocal last_send, arrived_since
            planned = watch.goal.get()
            state, _used = watch.control()
            if planned is None and now - last_send > 1.0:
                self.goal_pub.put(msgs.pose_stamped(time.time(), "odom", *goal))
                log.info("goal sent: x=%.3f m, y=%.3f m, theta=%.3f rad", *goal)
                last_send = now
            if state != "arrived":
                arrived_since = None
                return False
            arrived_since = arrived_since if arrived_since is not None else now
            if now - arrived_since < sc.settle_time:
                return False
            log.info("goal reached after %.1f s", now)
            return True

        return self.supervise(step, sc.timeout, lambda: f"goal not reached within scenario.timeout={sc.timeout:.0f} s "
                                                        f"(control state '{watch.control()[0]}')")

    def drive_case(self, case: Case) -> bool:
        """Send the case's goal or reference path once planning serves nothing, then run for its duration."""
        drive = DiffDrive(self.cfg.robot.wheel_radius, self.cfg.robot.wheel_separation)
        duration = case.run_duration(drive)
        last_send = -math.inf

        watch = self.watch
        assert watch is not None

        def step(now: float) -> bool:
            nonlocal last_send
            planned, path = watch.goal.get(), watch.path.get()
            path_stamp = msgs.to_seconds(path.header.stamp) if path is not None else None
            odom_stamp = watch.control()[1]  # the odometry control acted on: the run's message time
            served = planned is not None and (case.kind == "regulate" or path_stamp is not None)
            if not served and now - last_send > RESEND_AFTER:
                if case.kind == "track":
                    self.reference_pub.put(scenarios.reference_path(case, time.time(), drive))
                    log.info("reference path sent: %s, %.1f s", case.reference_name, duration)
                else:
                    assert case.goal is not None
                    self.goal_pub.put(msgs.pose_stamped(time.time(), "odom", *case.goal))
                    log.info("goal sent: x=%.3f m, y=%.3f m, theta=%.3f rad", *case.goal)
                last_send = now
            if not served or odom_stamp is None:
                return False
            t0 = msgs.to_seconds(planned.header.stamp) if case.kind == "regulate" else path_stamp
            assert t0 is not None
            if odom_stamp - t0 < duration:
                return False
            log.info("case %s ran for %.1f s of message time", case.name, odom_stamp - t0)
            return True

        limit = duration + self.cfg.scenario.timeout
        return self.supervise(step, limit, lambda: f"case {case.name} did not run its {duration:.1f} s within "
                                                   f"{limit:.0f} s (control state '{watch.control()[0]}')")

    def judge(self, case: Case) -> dict[str, Any]:
        """The recorded run of `case` against its pure simulation (call after the recorder has stopped)."""
        drive = DiffDrive(self.cfg.robot.wheel_radius, self.cfg.robot.wheel_separation)
        closed = scenarios.load_run(recordings(self.run_dir) or [self.run_dir / "run.mcap"], case, drive, self.ns)
        if closed is None:
            return {"name": case.name, "error": "the log holds no start of the case or no ground truth after it"}
        pure = simulate_case(case, drive)
        return {"name": case.name, "figure": case.figure, "closed_loop": closed.metrics()._asdict(),
                "pure_simulation": pure.metrics()._asdict(), **scenarios.comparison(closed, pure)}

    def summary(self, goal: Pose2D, reached: bool) -> dict[str, Any]:
        """The run's summary from the log (call after the recorder has stopped) and the processes' last diagnostics."""
        diags = self.watch.diagnostics() if self.watch is not None else {}
        result: dict[str, Any] = {"run_dir": str(self.run_dir), "goal": list(goal), "reached": reached}
        files = recordings(self.run_dir)
        last = files[-1] if files else self.run_dir / "run.mcap"  # where the run ends: a restarted recorder's file
        truth, odom = final_poses(last, self.ns)
        if truth is not None:
            final = truth.pose(-1)
            result["final_ground_truth"] = list(final)
            result["goal_position_error_m"] = final.distance_to(goal)
            result["goal_heading_error_rad"] = abs(wrap_angle(final.theta - goal.theta))
        if truth is not None and odom is not None:
            stamp, pose = odom.stamps[-1], odom.pose(-1)
            nearest = truth.pose(int(np.argmin(np.abs(truth.stamps - stamp))))
            result["odom_vs_truth_position_m"] = pose.distance_to(nearest)
            result["odom_vs_truth_heading_rad"] = abs(wrap_angle(pose.theta - nearest.theta))
        result["overruns"] = {name: int(v.get("overruns", 0)) for name, v in sorted(diags.items())}
        p99 = {name: {k[: -len(".p99_ms")]: float(x) for k, x in v.items() if k.endswith(".p99_ms")}
               for name, v in sorted(diags.items())}
        result["latency_ms"] = {name: stages for name, stages in p99.items() if stages}
        stalls = {name: {"stalls": int(v.get("stalls", 0)), "last": v.get("stall", "")}
                  for name, v in sorted(diags.items()) if int(v.get("stalls", 0))}
        result["stalls"] = stalls
        control = diags.get("control", {})
        result["late_inputs"] = {k: int(control.get(k, 0)) for k in LATE_INPUTS if int(control.get(k, 0))}
        result["message_counts"] = mcap_counts(last)
        result["restarts"] = dict(self.restarts)
        result["shutdown_s"] = dict(self.shutdown_s)
        result["recordings"] = [p.name for p in files]
        (self.run_dir / "summary.json").write_text(json.dumps(result, indent=2))
        return result


# control's counters of ticks that commanded zero because an input was late, as the summary names them
LATE_INPUTS = {"stale_odometry": "no odometry for control.stale_periods periods",
               "late_odometry_ticks": "odometry older than control.max_odometry_age"}


class Poses(NamedTuple):
    stamps: np.ndarray  # [s]
    xyt: np.ndarray  # (n, 3): x [m], y [m], theta [rad]

    def pose(self, i: int) -> Pose2D:
        return Pose2D(*(float(v) for v in self.xyt[i]))


def final_poses(path: Path, namespace: str) -> tuple[Poses | None, Poses | None]:
    """Ground truth and odometry as recorded (None for a key the log does not hold, or an unreadable log)."""
    keys = {"truth": topics.sim_key(topics.GROUND_TRUTH, namespace), "odom": topics.robot_key(namespace, topics.ODOM)}
    try:
        read = read_columns(path, keys.values())
    except Exception as exc:
        log.error("cannot read %s: %s", path, exc)
        return None, None
    out: list[Poses | None] = []
    for key in keys.values():
        ch = read.get(key)
        if ch is None or not len(ch):
            out.append(None)
            continue
        c = ch.columns
        yaw = msgs.yaw_from_xyzw(*(c[f"pose.pose.orientation.{q}"] for q in "xyzw"))
        out.append(Poses(ch.stamp(), np.column_stack([c["pose.pose.position.x"], c["pose.pose.position.y"], yaw])))
    return out[0], out[1]


def recordings(run_dir: Path) -> list[Path]:
    """The run's MCAP files in the order they were written: run.mcap, then run.1.mcap, ... of restarted recorders."""
    found = {0 if p.name == "run.mcap" else int(p.suffixes[0][1:]): p for p in run_dir.glob("run*.mcap")
             if p.name == "run.mcap" or (len(p.suffixes) == 2 and p.suffixes[0][1:].isdigit())}
    return [found[k] for k in sorted(found)]


def mcap_counts(path: Path) -> dict[str, int]:
    """Messages per topic from the MCAP summary (what the file really holds)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception as exc:
        log.error("cannot read %s: %s", path, exc)
        return {}
    if summary is None or summary.statistics is None:
        return {}
    counts = summary.statistics.channel_message_counts
    return dict(sorted((summary.channels[cid].topic, n) for cid, n in counts.items()))


def print_summary(result: dict[str, Any]) -> None:
    print("\n=== trundle run summary ===")
    print(f"run directory : {result['run_dir']}")
    case = result.get("scenario")
    tracking = bool(case) and CASES[case["name"]].kind == "track"  # no goal: judged against the reference below
    if "served" in result:
        print(f"served until stopped, goals from the base station ({'clean' if result['served'] else 'FAILED'})")
    elif not tracking:
        print(f"goal          : x={result['goal'][0]:.3f} m  y={result['goal'][1]:.3f} m  "
              f"theta={result['goal'][2]:.3f} rad  ({'reached' if result['reached'] else 'NOT reached'})")
    if "goal_position_error_m" in result and not tracking:
        print(f"final pose error vs ground truth: {1000 * result['goal_position_error_m']:.2f} mm, "
              f"{math.degrees(result['goal_heading_error_rad']):.2f} deg")
    if "odom_vs_truth_position_m" in result:
        print(f"odometry vs ground truth       : {1000 * result['odom_vs_truth_position_m']:.3f} mm, "
              f"{math.degrees(result['odom_vs_truth_heading_rad']):.3f} deg")
    if case and "closed_loop" in case:
        closed, pure = case["closed_loop"], case["pure_simulation"]
        print(f"scenario {case['name']} (Fig. {case['figure']}), {case['t_end_s']:.1f} s:")
        print(f"  {'':16} {'final err':>10} {'peak err':>10} {'t(<5 cm)':>9} {'peak |v|':>9} {'peak |w|':>9}")
        for label, m in (("closed loop", closed), ("pure simulation", pure)):
            print(f"  {label:16} {100 * m['final_error']:8.2f}cm {100 * m['peak_error']:8.1f}cm "
                  f"{m['time_to_5cm']:8.2f}s {m['peak_v']:7.2f}m/s {m['peak_w']:5.2f}rad/s")
        print(f"  closed loop ends {100 * case['final_vs_pure_m']:.2f} cm, "
              f"{math.degrees(case['final_vs_pure_heading_rad']):.2f} deg from the pure simulation")
    elif case:
        print(f"scenario {case['name']}: {case['error']}")
    files = result.get("recordings", ["run.mcap"])
    print(f"messages per topic (in {files[-1] if files else 'run.mcap'}):")
    for topic, n in result["message_counts"].items():
        print(f"  {topic:<28} {n:>7}")
    print("loop overruns per process:")
    for name, n in result["overruns"].items():
        print(f"  {name:<28} {n:>7}")
    if result.get("latency_ms"):
        print("latency per stage, p99 over the last second [ms]:")
        for name, stages in result["latency_ms"].items():
            print(f"  {name:<16} " + "  ".join(f"{stage} {ms:.2f}" for stage, ms in stages.items()))
    for name, n in result.get("restarts", {}).items():
        print(f"RESTARTED: {name} died and was restarted {n} time(s) (see logs/{name}.*.log)")
    if len(files) > 1:
        print(f"the recorder was restarted: the run is in {', '.join(files)}, the summary from {files[-1]}; a file "
              "whose recorder was killed is read back with `trundle log recover FILE`")
    for name, stall in result.get("stalls", {}).items():
        print(f"STALL: {name} held both wheels at zero {stall['stalls']} time(s), last: {stall['last']}")
    if result.get("late_inputs"):
        print("LATE INPUTS: control commanded zero on " + ", ".join(
            f"{LATE_INPUTS[k]} ({n} {'tick' if k == 'late_odometry_ticks' else 'episode'}{'s' if n != 1 else ''})"
            for k, n in result["late_inputs"].items()))


def run(cfg: Config, args: argparse.Namespace) -> int:
    case = CASES[args.scenario] if args.scenario else None
    goal = case.goal if case is not None and case.goal is not None else Pose2D(*cfg.scenario.goal)
    if case is not None and case.kind == "track":
        ref = case.build_reference(DiffDrive(cfg.robot.wheel_radius, cfg.robot.wheel_separation))
        assert ref is not None
        goal = ref.sample(case.run_duration()).pose  # where the reference is at the end of the case
    launcher = Launcher(cfg, args)

    stop_on_signals(launcher.stop, "launcher")
    try:
        launcher.open()
    except EndpointInUseError as exc:
        log.error("%s", exc)
        return 2
    reached = served = False
    try:
        first = [n for n in ("record", "view") if n in launcher.children]
        stack = [n for n in ("emu", "bridge", "localization", "planning", "control") if n in launcher.children]
        arming = args.no_emulator and "bridge" in launcher.children
        ok = launcher.start_and_wait(first) and (not arming or launcher.preflight()) and \
            launcher.start_and_wait(stack)
        if ok:
            pids = ", ".join(f"{n}={c.proc.pid}" for n, c in launcher.children.items() if c.proc)
            log.info("all components ready (%s)", pids)
            if not cfg.launcher.drive:
                served = launcher.serve()
            elif launcher.wait_for_loop():
                launcher.wait_until_live()
                assert launcher.watch is not None
                launcher.watch.stop_odometry()
                reached = launcher.drive_case(case) if case is not None else launcher.drive(goal)
    finally:
        launcher.stop_all()
        result = launcher.summary(goal, reached)
        if not cfg.launcher.drive:
            result["served"] = served
            (launcher.run_dir / "summary.json").write_text(json.dumps(result, indent=2))
        if case is not None:
            result["scenario"] = launcher.judge(case)
            (launcher.run_dir / "summary.json").write_text(json.dumps(result, indent=2))
        launcher.close()
    print_summary(result)
    if not cfg.launcher.drive:
        return 0 if served else 1  # stopped by SIGINT/SIGTERM is how serving ends
    if launcher.stop.is_set():
        return 130  # stopped by SIGINT/SIGTERM, the shell convention
    return 0 if reached else 1


def scenario_help() -> str:
    lines = ["scenarios (the chapter's simulation cases, `trundle report` runs them all):"]
    lines += [f"  {c.name:<24} Fig. {c.figure:<6} {c.title}" for c in CASES.values()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="trundle run", description=DESCRIPTION, epilog=scenario_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    parser.add_argument("--out-dir", default="runs", help="parent directory of the run directory (default: runs)")
    parser.add_argument("--viewer", choices=["none", "web", "off"], default="none",
                        help="none: write run.rrd only; web: also serve the Rerun web viewer on 127.0.0.1; off: no "
                        "viewer process, no run.rrd")
    parser.add_argument("--no-emulator", action="store_true",
                        help="real motor controllers: start no emulator, run the CAN preflight and the watchdog proof "
                        "first (see above)")
    parser.add_argument("--skip-watchdog-proof", action="store_true",
                        help="UNSAFE: with --no-emulator, do not prove before arming that each controller's watchdog "
                        "idles its axis when commands stop (`trundle can prove-watchdog`); a controller whose watchdog "
                        "is off keeps driving its wheel if this host dies")
    parser.add_argument("--can-log", choices=sorted(CAN_LOG_SUFFIX), help="also write the raw frames to can.log "
                        "(candump), can.asc or can.blf in the run directory")
    parser.add_argument("--ready-timeout", type=float, default=READY_TIMEOUT, metavar="S",
                        help=f"seconds for the components to start (default {READY_TIMEOUT:.0f})")
    add_can_args(parser)
    parser.add_argument("--goal", metavar="X,Y,THETA", help="goal pose [m, m, rad] (default: scenario.goal)")
    parser.add_argument("--scenario", metavar="NAME", choices=sorted(CASES),
                        help="run one of the chapter's cases (listed below) instead of a goal")
    args = parser.parse_args(glue_negative_lists(argv))
    setup_logging(args.log_level, "launcher")
    args.overrides.extend(can_overrides(args))  # every child gets the bus too
    args.can_interface = args.can_channel = args.bitrate = None
    if args.no_emulator:
        # A real robot whose axis dropped out (a watchdog trip) is looked at before it moves again; the user's own
        # --set bridge.rearm=watchdog still wins.
        args.overrides.insert(0, "bridge.rearm=never")
    if args.goal and args.scenario:
        parser.error("--goal and --scenario exclude each other: a scenario brings its own goal or reference")
    if args.scenario and args.role != "all":
        parser.error("--scenario configures every process for its case (control's gains, the emulator's start): run "
                     "it where they all run, --role all")
    if args.goal and args.role == "robot":
        parser.error("--role robot sends no goal: send it from the base, trundle run --role base --goal X,Y,THETA")
    if args.goal:
        try:
            x, y, th = (float(v) for v in args.goal.split(","))
        except ValueError:
            parser.error(f"--goal expects X,Y,THETA in m, m, rad, got '{args.goal}'")
        args.overrides.append(f"scenario.goal=[{x}, {y}, {th}]")
    try:
        cfg = config_from_args(args)
        if args.scenario:
            # the case's setup first, so the user's own --set still wins
            args.overrides = scenarios.overrides(CASES[args.scenario], cfg) + list(args.overrides)
            cfg = config_from_args(args)
        controller_from(cfg.control)  # refuse bad gains here, not after the whole stack has started
    except (ConfigError, ControllerError) as exc:
        log.error("%s", exc)
        return 2
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    return run(cfg, args)
