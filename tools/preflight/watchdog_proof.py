"""`trundle can prove-watchdog`: prove that each wheel's motor controller idles by itself once commands stop.

Run before the stack arms the motors, so that a dead host cannot leave the wheels driving. The judging is
`AxisProof`, a pure state machine over decoded Heartbeats; the rest is the shell that sends the frames.
Details: docs/tools.md#watchdog_proof
"""

from __future__ import annotations

import argparse
import enum
import json
import logging
import signal
import time
from dataclasses import dataclass
from typing import Any

import can

from trundle.canbus import describe, open_bus, send_frames
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import (
    FLAGS,
    RATE_TOLERANCE,
    AxisError,
    AxisState,
    Cmd,
    ControlMode,
    InputMode,
    ProtocolError,
    error_names,
    state_name,
)

DESCRIPTION = """\
`trundle can prove-watchdog`: prove, before the stack arms the motors, that each wheel's motor controller idles
by itself when the host stops commanding it, so that a dead host cannot leave the wheels driving.

    trundle can prove-watchdog [--json] [--can-interface I --can-channel C --bitrate B] [--set ...]

It ARMS THE MOTORS BRIEFLY, AT ZERO VELOCITY (put the robot on a stand, or where a wheel holding still is safe).
For both wheels' nodes (robot.left.node_id, robot.right.node_id):

1. listen for a Heartbeat of each (for at most 5 heartbeat periods): each must be IDLE with no axis error and no
   error flag, else it refuses and sends nothing at all;
2. arm both at zero velocity, as the bridge does: Set_Controller_Mode (VELOCITY_CONTROL, bridge.input_mode),
   Set_Input_Vel 0, Set_Axis_State CLOSED_LOOP_CONTROL;
3. send them nothing more (on an ODrive 0.5.x any CAN Simple message to an axis feeds its watchdog) and wait for a
   Heartbeat showing WATCHDOG_TIMER_EXPIRED, and no other error, in IDLE, stamped at most odrive.watchdog_timeout +
   3 heartbeat periods after the last command (0.5 s at the defaults: 0.2 s and 0.1 s). Heartbeats coming steadily
   slower than configured stretch that deadline as much, up to the preflight's 20 % rate tolerance;
4. send Clear_Errors and wait for a Heartbeat, stamped at most 3 heartbeat periods after it, showing no error, in
   IDLE. The axis is left so: the bridge arms it later, as without the proof. About 0.5 s in all at the defaults.

A wait ends at the first Heartbeat stamped past its deadline or, should Heartbeats stop coming, 0.5 s after it by
the clock.

Exit 0 when both wheels did all of this ("watchdog proven"). Otherwise exit 1 ("refusing to arm"): it names the node
and what to set on it (axis.config.enable_watchdog = True, axis.config.watchdog_timeout = odrive.watchdog_timeout),
and puts every axis it armed and that did not prove itself IDLE (Set_Axis_State 1), confirmed by its next Heartbeat.
Exit 2 when the bus cannot be opened, fails, or the config is bad. `trundle run --no-emulator` runs this after the
listening preflight (`trundle can check`) has passed, and starts nothing that arms the motors unless it passes
(--skip-watchdog-proof leaves it out: unsafe).
Details: docs/tools.md#watchdog_proof
"""

log = logging.getLogger("watchdog-proof")

LISTEN_PERIODS = 5  # heartbeat periods for each wheel's first Heartbeat
MARGIN_PERIODS = 3  # beyond odrive.watchdog_timeout: the expiry, the Heartbeat after it, bus and scheduling slack
CLEAR_PERIODS = 3  # heartbeat periods after Clear_Errors (or Set_Axis_State IDLE) for a Heartbeat showing it done
SCALE_INTERVALS = 5  # heartbeat intervals seen, at least, before their mean may stretch the expiry's deadline
SILENCE_SLACK = 0.5  # [s] by the clock past a deadline with no Heartbeat stamped beyond it: Heartbeats have stopped
STAMP_SLACK = 1.0  # [s] a frame stamped further than this from its arrival is not on the wall clock: arrival is used
RECV_SLICE = 0.1  # [s] longest single bus read


class Phase(enum.Enum):
    LISTEN = "listen"  # waiting for the first Heartbeat
    READY = "ready"  # heard, IDLE with no error: may be armed
    ARMED = "armed"  # armed at zero velocity, then quiet: waiting for the expiry
    EXPIRED = "expired"  # the watchdog idled it: Clear_Errors is due
    CLEARING = "clearing"  # Clear_Errors sent: waiting for a Heartbeat with no error
    PROVEN = "proven"
    REFUSED = "refused"


@dataclass(frozen=True)
class Beat:
    """One decoded Heartbeat and its stamp [s, wall clock]."""

    stamp: float
    state: int
    error: int
    flags: int = 0  # bit i set: FLAGS[i] (motor, encoder, controller error flag)

    @classmethod
    def of(cls, stamp: float, signals: dict[str, Any]) -> Beat:
        flags = sum(1 << i for i, name in enumerate(FLAGS) if int(signals.get(name, 0)))
        return cls(stamp, int(signals["Axis_State"]), int(signals["Axis_Error"]), flags)

    def describe(self) -> str:
        """e.g. "IDLE with axis error WATCHDOG_TIMER_EXPIRED (0x00000800)", "CLOSED_LOOP_CONTROL with no error"."""
        flags = [FLAGS[i].replace("_", " ").lower() for i in range(len(FLAGS)) if self.flags >> i & 1]
        error = f"axis error {error_names(self.error)} (0x{self.error:08X})" if self.error else ""
        what = " and ".join([e for e in (error, *flags) if e]) or "no error"
        return f"{state_name(self.state)} with {what}"


@dataclass(frozen=True)
class Timing:
    """How long each step may take, from the configuration [s]."""

    watchdog_timeout: float
    heartbeat_period: float

    @classmethod
    def of(cls, cfg: Config) -> Timing:
        return cls(cfg.odrive.watchdog_timeout, cfg.odrive.heartbeat_period)

    @property
    def listen(self) -> float:
        return LISTEN_PERIODS * self.heartbeat_period

    @property
    def expiry_due(self) -> float:
        """After the last command, the latest stamp of a Heartbeat that shows the expiry."""
        return self.watchdog_timeout + MARGIN_PERIODS * self.heartbeat_period

    @property
    def settle_due(self) -> float:
        """After Clear_Errors or Set_Axis_State IDLE, the latest stamp of a Heartbeat that shows it done."""
        return CLEAR_PERIODS * self.heartbeat_period


class AxisProof:
    """The watchdog proof of one axis (pure: no bus, no clock; every instant is passed in).

    The shell calls `armed(t)`, `clear_sent(t)` and `idle_sent(t)` with the instant it sent those commands,
    `heartbeat(beat)` for each Heartbeat of this node, and `clock(now)` whenever it wakes; `phase` then says what is
    due (READY: arm it; EXPIRED: send Clear_Errors; `wants_idle`: put it IDLE), `wake_at()` by when the shell must look
    again, `settled` whether this axis is done, `problem` why it was refused.
    """

    def __init__(self, node_id: int, wheel: str, timing: Timing, started: float) -> None:
        self.node_id = node_id
        self.wheel = wheel
        self.timing = timing
        self.started = started
        self.phase = Phase.LISTEN
        self.problem: str | None = None
        self.beats = 0
        self.first: Beat | None = None
        self.last: Beat | None = None
        self.armed_at: float | None = None  # the last arming command left
        self.cleared_at: float | None = None  # Clear_Errors left
        self.closed_seen = False  # a Heartbeat after arming showed CLOSED_LOOP_CONTROL with no error
        self.last_closed: float | None = None  # stamp of the latest such Heartbeat
        self.expiry: tuple[float, float] | None = None  # the expiry came between these [s after the last command]
        self.idle_at: float | None = None  # Set_Axis_State IDLE left (refused after arming)
        self.idle_confirmed: bool | None = None  # a Heartbeat after it showed IDLE (None: not known yet)

    @property
    def who(self) -> str:
        return f"{self.wheel} wheel (node {self.node_id}, robot.{self.wheel}.node_id)"

    # ---- what the shell sent ----------------------------------------------------------------------------------------
    def armed(self, at: float) -> None:
        if self.phase is not Phase.READY:
            raise ValueError(f"node {self.node_id}: armed in phase {self.phase.value}")
        self.phase, self.armed_at = Phase.ARMED, at

    def clear_sent(self, at: float) -> None:
        if self.phase is not Phase.EXPIRED:
            raise ValueError(f"node {self.node_id}: Clear_Errors in phase {self.phase.value}")
        self.phase, self.cleared_at = Phase.CLEARING, at

    def idle_sent(self, at: float) -> None:
        self.idle_at = at

    # ---- what is due ------------------------------------------------------------------------------------------------
    @property
    def wants_idle(self) -> bool:
        """Refused after it was armed, and not put IDLE yet."""
        return self.phase is Phase.REFUSED and self.armed_at is not None and self.idle_at is None

    @property
    def settled(self) -> bool:
        if self.phase is Phase.PROVEN:
            return True
        if self.phase is not Phase.REFUSED:
            return False
        return self.armed_at is None or (self.idle_at is not None and self.idle_confirmed is not None)

    def due(self) -> float | None:
        """The latest stamp of the Heartbeat this axis waits for (None: it waits for none)."""
        if self.phase is Phase.LISTEN:
            return self.started + self.timing.listen
        if self.phase is Phase.ARMED:
            assert self.armed_at is not None
            return self.armed_at + self.expiry_due()
        if self.phase is Phase.CLEARING:
            assert self.cleared_at is not None
            return self.cleared_at + self.timing.settle_due
        if self.phase is Phase.REFUSED and self.idle_at is not None and self.idle_confirmed is None:
            return self.idle_at + self.timing.settle_due
        return None

    def time_scale(self) -> float:
        """How much slower than configured this axis's Heartbeats come, 1 to 1 + RATE_TOLERANCE: its watchdog runs on
        the same clock, so it idles that much later (an emulator behind wall time). Beyond the tolerance the preflight
        refuses the rate, so a wrong heartbeat rate cannot stretch the bound further."""
        if self.first is None or self.last is None or self.beats <= SCALE_INTERVALS:
            return 1.0
        interval = (self.last.stamp - self.first.stamp) / (self.beats - 1)
        return min(max(interval / self.timing.heartbeat_period, 1.0), 1.0 + RATE_TOLERANCE)

    def expiry_due(self) -> float:
        """After the last command, the latest stamp of a Heartbeat showing the expiry, in this axis's time."""
        return self.timing.expiry_due * self.time_scale()

    def wake_at(self) -> float | None:
        """By the clock, when this axis gives up on the Heartbeat it waits for."""
        due = self.due()
        return None if due is None else due + SILENCE_SLACK

    # ---- what the bus brought -----------------------------------------------------------------------------------
    def clock(self, now: float) -> None:
        """No Heartbeat stamped past the deadline came, and now it is SILENCE_SLACK later: Heartbeats stopped."""
        wake = self.wake_at()
        if wake is None or now <= wake:
            return
        since = "" if self.last is None else f" (the last one stamped {now - self.last.stamp:.2f} s ago)"
        if self.phase is Phase.LISTEN:
            self._refuse(f"no heartbeat in {now - self.started:.2f} s; is it powered, on this bus, at this bitrate? "
                         "Nothing was sent")
        elif self.phase is Phase.ARMED:
            self._refuse(f"no heartbeat {now - self._armed():.2f} s after arming{since}: the watchdog is not proven")
        elif self.phase is Phase.CLEARING:
            self._refuse(f"no heartbeat {now - self._cleared():.2f} s after Clear_Errors{since}")
        else:
            self.idle_confirmed = False

    def heartbeat(self, beat: Beat) -> None:
        self.beats += 1
        self.first = self.first or beat
        self.last = beat
        if self.phase is Phase.LISTEN:
            self._first(beat)
        elif self.phase is Phase.ARMED and beat.stamp >= self._armed():
            self._while_armed(beat)
        elif self.phase is Phase.CLEARING and beat.stamp >= self._cleared():
            self._after_clear(beat)
        elif self.phase is Phase.REFUSED and self.idle_at is not None and self.idle_confirmed is None \
                and beat.stamp >= self.idle_at:
            if beat.state == AxisState.IDLE:
                self.idle_confirmed = True
            elif beat.stamp > self.idle_at + self.timing.settle_due:
                self.idle_confirmed = False

    def _first(self, beat: Beat) -> None:
        if beat.error or beat.flags:
            self._refuse(f"in {beat.describe()} before the proof; fix the cause and clear it (Clear_Errors). "
                         "Nothing was sent")
        elif beat.state == AxisState.CLOSED_LOOP_CONTROL:
            self._refuse("already in CLOSED_LOOP_CONTROL before the proof: another host is commanding it, or it was "
                         "left armed with no watchdog to idle it; stop that host or put it IDLE. Nothing was sent")
        elif beat.state != AxisState.IDLE:
            self._refuse(f"in {state_name(beat.state)}; the proof arms from IDLE only. Nothing was sent")
        else:
            self.phase = Phase.READY

    def _while_armed(self, beat: Beat) -> None:
        armed_at, timing, expiry_due = self._armed(), self.timing, self.expiry_due()
        after = beat.stamp - armed_at
        expired = bool(beat.error & AxisError.WATCHDOG_TIMER_EXPIRED)
        if beat.stamp > armed_at + expiry_due:
            if expired:
                self._refuse(f"WATCHDOG_TIMER_EXPIRED only in a heartbeat {after:.2f} s after the last command, "
                             f"later than odrive.watchdog_timeout = {timing.watchdog_timeout:g} s allows (due within "
                             f"{expiry_due:.2f} s): its watchdog_timeout is longer than configured. "
                             + self._what_to_set())
            elif self.closed_seen:
                self._refuse(f"still in {state_name(beat.state)} {after:.2f} s after the last command, with no "
                             f"WATCHDOG_TIMER_EXPIRED (due within {expiry_due:.2f} s): its watchdog is off, so "
                             "a dead host would leave this wheel driving. " + self._what_to_set())
            else:
                self._refuse(f"did not enter CLOSED_LOOP_CONTROL when armed at zero velocity (heartbeat {after:.2f} s "
                             f"after: {beat.describe()}), so its watchdog cannot be proven")
            return
        if expired:
            others = beat.error & ~int(AxisError.WATCHDOG_TIMER_EXPIRED)
            if others or beat.flags:
                self._refuse(f"in {beat.describe()} {after:.2f} s after arming: more than the watchdog's expiry; fix "
                             "the cause and clear it")
            elif beat.state != AxisState.IDLE:
                self._refuse(f"reports WATCHDOG_TIMER_EXPIRED but is in {state_name(beat.state)}, not IDLE")
            else:
                lo = (self.last_closed if self.last_closed is not None else armed_at) - armed_at
                self.expiry, self.phase = (lo, after), Phase.EXPIRED
        elif beat.error or beat.flags:
            self._refuse(f"in {beat.describe()} {after:.2f} s after arming at zero velocity; fix the cause (the "
                         "watchdog is not proven)")
        elif beat.state == AxisState.CLOSED_LOOP_CONTROL:
            self.closed_seen, self.last_closed = True, beat.stamp
        elif self.closed_seen:
            self._refuse(f"went {state_name(beat.state)} {after:.2f} s after the last command with no "
                         "WATCHDOG_TIMER_EXPIRED: something else disarmed it (another host on the bus?); the watchdog "
                         "is not proven")
        # else: IDLE with no error and not armed yet, a heartbeat sampled before the command acted: wait

    def _after_clear(self, beat: Beat) -> None:
        after = beat.stamp - self._cleared()
        if not beat.error and not beat.flags:
            if beat.state == AxisState.IDLE:
                self.phase = Phase.PROVEN
            else:
                self._refuse(f"in {state_name(beat.state)} after Clear_Errors, not IDLE")
        elif beat.stamp > self._cleared() + self.timing.settle_due:
            self._refuse(f"in {beat.describe()} still {after:.2f} s after Clear_Errors")

    def _what_to_set(self) -> str:
        t = self.timing.watchdog_timeout
        return (f"Set on that axis (odrivetool): axis.config.enable_watchdog = True, axis.config.watchdog_timeout = "
                f"{t:g} (odrive.watchdog_timeout), then save_configuration()")

    def _refuse(self, why: str) -> None:
        self.phase, self.problem = Phase.REFUSED, f"{self.who}: {why}"

    def _armed(self) -> float:
        assert self.armed_at is not None
        return self.armed_at

    def _cleared(self) -> float:
        assert self.cleared_at is not None
        return self.cleared_at

    # ---- the outcome --------------------------------------------------------------------------------------------
    def summary(self) -> str:
        if self.phase is Phase.PROVEN:
            assert self.expiry is not None
            lo, hi = self.expiry
            slow = self.time_scale()
            late = f"; its heartbeats {100 * (slow - 1):.0f} % slower than configured" if slow > 1.005 else ""
            return (f"proven: armed at zero velocity, idled by its watchdog {lo:.2f}-{hi:.2f} s after the last "
                    f"command (WATCHDOG_TIMER_EXPIRED), error cleared, IDLE{late}")
        if self.phase is Phase.READY:
            return "heard, IDLE, no error; not armed: the other wheel was refused"
        if self.phase is not Phase.REFUSED:
            return f"unfinished ({self.phase.value})"
        if self.armed_at is None:
            return "REFUSED before arming (nothing sent)"
        if self.idle_at is None:
            return "REFUSED; NOT put IDLE: switch it off"
        if self.idle_confirmed:
            return "REFUSED; put IDLE (Set_Axis_State 1), its heartbeat confirms IDLE"
        return "REFUSED; put IDLE (Set_Axis_State 1), NOT confirmed by a heartbeat: switch it off"

    def to_dict(self) -> dict[str, Any]:
        return {"node_id": self.node_id, "wheel": self.wheel, "phase": self.phase.value, "problem": self.problem,
                "expired_after_s": list(self.expiry) if self.expiry else None, "heartbeats": self.beats,
                "time_scale": self.time_scale(), "put_idle": self.idle_at is not None,
                "idle_confirmed": self.idle_confirmed}


@dataclass
class ProofReport:
    bus: str
    timing: Timing
    axes: list[AxisProof]
    duration: float  # [s] wall time of the proof, from the first listen to the last confirmation

    @property
    def ok(self) -> bool:
        return all(a.phase is Phase.PROVEN for a in self.axes)

    @property
    def problems(self) -> list[str]:
        return [a.problem for a in self.axes if a.problem]


# ---- the shell ------------------------------------------------------------------------------------------------------
def message(node_id: int, cmd: Cmd, **signals: Any) -> can.Message:
    arb, data = protocol.encode(node_id, cmd, **signals)
    return can.Message(timestamp=time.time(), arbitration_id=arb, data=data, is_extended_id=False)


def arm_messages(node_id: int, input_mode: InputMode) -> list[can.Message]:
    """Velocity control as the bridge sets it, a zero velocity, closed loop."""
    return [message(node_id, Cmd.SET_CONTROLLER_MODE, Control_Mode=int(ControlMode.VELOCITY_CONTROL),
                    Input_Mode=int(input_mode)),
            message(node_id, Cmd.SET_INPUT_VEL, Input_Vel=0.0, Input_Torque_FF=0.0),
            message(node_id, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.CLOSED_LOOP_CONTROL))]


def idle_message(node_id: int) -> can.Message:
    return message(node_id, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.IDLE))


def heartbeat_of(msg: can.Message, arrival: float) -> tuple[int, Beat] | None:
    """(node, Beat) of a Heartbeat frame, stamped with its timestamp if that is on the wall clock, else its arrival."""
    if msg.is_error_frame or msg.is_remote_frame:
        return None
    try:
        decoded = protocol.decode(msg.arbitration_id, bytes(msg.data), False, msg.is_extended_id)
    except ProtocolError:
        return None
    if decoded.cmd != Cmd.HEARTBEAT:
        return None
    stamp = msg.timestamp if msg.timestamp and abs(msg.timestamp - arrival) <= STAMP_SLACK else arrival
    return decoded.node_id, Beat.of(stamp, decoded.signals)


def run_proof(bus: can.BusABC, cfg: Config) -> list[AxisProof]:
    """The proof on an open bus; the axes as they ended. On any exception (Ctrl-C, a bus failure) every axis it armed
    is sent Set_Axis_State IDLE before the exception goes on."""
    timing = Timing.of(cfg)
    mode = InputMode[cfg.bridge.input_mode]
    started = time.time()
    axes = [AxisProof(cfg.robot.left.node_id, "left", timing, started),
            AxisProof(cfg.robot.right.node_id, "right", timing, started)]
    by_node = {a.node_id: a for a in axes}
    armed = False
    try:
        while True:
            now = time.time()
            for a in axes:
                a.clock(now)
            if not armed:
                if all(a.phase is Phase.READY for a in axes):
                    for a in axes:
                        send_frames(bus, arm_messages(a.node_id, mode))
                        a.armed(time.time())  # the quiet starts once the last command has left
                    armed = True
                    log.debug("armed nodes %s at zero velocity", ", ".join(str(a.node_id) for a in axes))
                elif any(a.phase is Phase.REFUSED for a in axes) and all(a.phase is not Phase.LISTEN for a in axes):
                    break  # refused before arming: nothing is sent
            for a in axes:
                if a.phase is Phase.EXPIRED:
                    send_frames(bus, [message(a.node_id, Cmd.CLEAR_ERRORS)])
                    a.clear_sent(time.time())
                elif a.wants_idle:
                    send_frames(bus, [idle_message(a.node_id)])
                    a.idle_sent(time.time())
            if armed and all(a.settled for a in axes):
                break
            wakes = [w for a in axes if (w := a.wake_at()) is not None]
            wait = min(wakes) - time.time() if wakes else RECV_SLICE
            msg = bus.recv(timeout=min(max(wait, 0.0), RECV_SLICE))
            if msg is None:
                continue
            beat = heartbeat_of(msg, time.time())
            if beat is not None and beat[0] in by_node:
                by_node[beat[0]].heartbeat(beat[1])
    except BaseException:
        if armed:
            for a in axes:
                if a.phase is not Phase.PROVEN:
                    try:
                        send_frames(bus, [idle_message(a.node_id)])
                    except Exception as exc:  # the bus may be what failed
                        log.error("could not put node %d IDLE: %s; switch it off", a.node_id, exc)
        raise
    return axes


def prove(cfg: Config) -> ProofReport:
    """Open the configured bus and run the proof. Raises can.CanError when the bus cannot be opened or fails."""
    bus = open_bus(cfg.can, cfg.zenoh, namespace=cfg.robot.namespace)
    try:
        where = describe(bus, cfg.can)
        start = time.monotonic()
        axes = run_proof(bus, cfg)
        return ProofReport(where, Timing.of(cfg), axes, time.monotonic() - start)
    finally:
        bus.shutdown()


def print_report(report: ProofReport) -> None:
    t = report.timing
    wheels = " and ".join(f"{a.wheel} (node {a.node_id})" for a in report.axes)
    print(f"CAN bus {report.bus}: watchdog proof of the {wheels} wheels, odrive.watchdog_timeout = "
          f"{t.watchdog_timeout:g} s (its expiry due within {t.expiry_due:.2f} s of the last command)")
    for a in report.axes:
        print(f"  node {a.node_id:>2}  {a.wheel:<6} {a.summary()}")
    if report.ok:
        print(f"watchdog proven in {report.duration:.2f} s: both wheels' controllers idle by themselves "
              f"{t.watchdog_timeout:g} s after the host stops commanding them")
    else:
        print("refusing to arm:")
        for p in report.problems:
            print(f"  - {p}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the outcome as JSON")


def _terminate(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")  # run_proof then puts what it armed IDLE


def run(args: argparse.Namespace, cfg: Config) -> int:
    """The command, once its arguments and config are parsed: 0 proven, 1 refused, 2 bus or config trouble, 130
    interrupted (what it armed is put IDLE)."""
    signal.signal(signal.SIGTERM, _terminate)
    try:
        report = prove(cfg)
    except can.CanError as exc:
        log.error("%s (any axis it armed was sent Set_Axis_State IDLE)", exc)
        return 2
    except KeyboardInterrupt:
        log.error("interrupted: any axis it armed was sent Set_Axis_State IDLE")
        return 130
    if args.json:
        print(json.dumps({"bus": report.bus, "ok": report.ok, "duration_s": round(report.duration, 3),
                          "watchdog_timeout_s": report.timing.watchdog_timeout,
                          "expiry_due_s": report.timing.expiry_due, "problems": report.problems,
                          "axes": [a.to_dict() for a in report.axes]}, indent=2))
    else:
        print_report(report)
    return 0 if report.ok else 1
