"""`trundle emu`: the process shell around the pure Firmware: CAN bus in and out, ground truth out.

Wakes at each output instant and frame arrival and integrates the fixed 1 ms physics grid up to it, so no step is
dropped and sim time stays locked to wall time; reports output lateness and command age (`trundle.latency`).
Details: docs/emulator.md#node
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import can

from firmware_emu.firmware import Firmware, GridSchedule
from trundle import msgs, topics
from trundle.canbus import open_bus, send_frames
from trundle.component import Component, add_can_args, run_main
from trundle.config import Config
from trundle.fast_cdr import OdometryCdr
from trundle.log_budget import LogBudget
from trundle.odrive import protocol

log = logging.getLogger("emu")

NAME = "emu"
MAX_CATCHUP_STEPS = 5_000  # steps integrated at once at most (5 s at 1 kHz); more only after a suspended process
STEP_EPS = 1e-6  # [steps] tolerance of the step-grid comparisons (float rounding of t / dt)
LOG_BUDGET_PER_S = 20  # event and error log lines per second before suppression

DESCRIPTION = """\
Emulates a two-axis ODrive motor controller (CAN Simple protocol, firmware 0.5.x subset) with its two motors,
encoders and the differential-drive vehicle they move, in real time.

On the CAN bus it answers like the real controller: Heartbeat every odrive.heartbeat_period, Get_Encoder_Estimates and
Get_Encoder_Count every odrive.encoder_period per axis, RTR requests, Set_Axis_State / Set_Controller_Mode /
Set_Input_Vel / Set_Limits / Estop / Clear_Errors / Reboot, and the velocity watchdog (odrive.watchdog_timeout).
Node ids come from robot.left.node_id and robot.right.node_id. The plant's ground truth (nav_msgs/Odometry, frame
world) is published on Zenoh under sim/<namespace>/ground_truth, which the stack never reads."""

EPILOG = """\
bus selection:
  The bus is can.interface / can.channel: the default "zenoh" interface is a virtual CAN bus on loopback through the
  Zenoh rendezvous endpoint (--zenoh), so bridge and emulator find each other with no root and no kernel CAN.
  A real or virtual SocketCAN bus: --set can.interface=socketcan --set can.channel=vcan0

examples:
  trundle emu
  trundle emu --zenoh tcp/127.0.0.1:7450 --duration 5
  trundle emu --set emulator.rate_hz=500 --set odrive.watchdog_timeout=0.5
  trundle emu --set robot.left.direction=-1 --config robot.toml

Stops cleanly on SIGINT/SIGTERM (exit code 0); config errors exit 2, a bus that cannot be opened exits 1."""


def _extra_args(parser: argparse.ArgumentParser) -> None:
    add_can_args(parser)
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("--duration", type=float, default=0.0, metavar="SECONDS",
                        help="stop after this much sim time (default 0: run until SIGINT/SIGTERM)")


def main(argv: list[str] | None = None) -> int:
    return run_main("emu", run, argv, DESCRIPTION, extra_args=_extra_args)


class Emulator:
    """The process state of one emulator: the bus, the firmware, the step count, the frames and ground-truth samples
    integrated but not sent yet, the publishers and the shell's counters."""

    def __init__(self, cfg: Config, comp: Component, bus: can.BusABC, firmware: Firmware) -> None:
        self.cfg = cfg
        self.comp = comp
        self.bus = bus
        self.fw = firmware
        self.dt = 1.0 / cfg.emulator.rate_hz
        self.gt_pub = comp.publisher(topics.GROUND_TRUTH, sim=True)
        self.gt_schedule = GridSchedule(1.0 / cfg.emulator.ground_truth_rate_hz)
        self.logs = LogBudget(log, LOG_BUDGET_PER_S)
        self.steps = 0
        self.wall0 = time.time()
        self.pending: list[can.Message] = []  # frames of outputs integrated, not sent yet
        self.pending_truth: list[bytes] = []
        self.truth_cdr = OdometryCdr("world", "base_link")
        self.due_at = 0.0  # sim time of the newest pending output
        self.output_lateness = comp.stage("output_lateness", cfg.odrive.encoder_period)
        self.command_age = comp.stage("command_age")
        self.outputs = 0
        self.commands = {protocol.arbitration_id(n, protocol.Cmd.SET_INPUT_VEL) for n in firmware.drives}
        self._next_diag = 0.0
        self.counters: dict[str, int] = dict.fromkeys(
            ("dropped_steps", "send_errors", "recv_errors", "error_frames", "ground_truth_sent"), 0)

    @property
    def sim_time(self) -> float:
        return self.steps * self.dt

    def step_at(self, wall: float) -> int:
        """The first step whose instant is at or after wall-clock time `wall`."""
        return math.ceil((wall - self.wall0) / self.dt - STEP_EPS)

    def next_output_step(self) -> int:
        t = min(self.fw.next_output_time(), self.gt_schedule.next_time)
        return max(self.steps + 1, math.ceil(t / self.dt - STEP_EPS))

    # ---- integration -------------------------------------------------------------------------------------------
    def advance_to(self, step: int) -> None:
        """Integrate every step up to `step`, keeping what they output for the next flush."""
        n = step - self.steps
        if n > MAX_CATCHUP_STEPS:  # only after the process was suspended for seconds (a laptop asleep)
            dropped = n - MAX_CATCHUP_STEPS
            self.counters["dropped_steps"] += dropped
            self.steps += dropped
            self.wall0 += dropped * self.dt  # sim time resumes from here; the stamps stay on the wall clock
            self.logs.log(logging.WARNING, "the process was suspended: %d steps (%.1f s) dropped", dropped,
                          dropped * self.dt)
        fw, dt = self.fw, self.dt
        while self.steps < step:
            quiet = min(step, self.next_output_step()) - self.steps - 1  # steps before the next output instant
            if quiet > 0:
                fw.integrate(dt, self.steps, quiet)
                self.steps += quiet
            self.steps += 1
            now = self.steps * dt
            frames = fw.step(dt, now)
            if frames:
                stamp = self.wall0 + now
                self.pending.extend(can.Message(timestamp=stamp, arbitration_id=f.arbitration_id, data=f.data,
                                                is_extended_id=False) for f in frames)
                self.due_at = now
            if self.gt_schedule.due(now):
                self.pending_truth.append(self.ground_truth(now))
                self.due_at = now

    def flush(self) -> None:
        """Send the pending frames (one bus message) and ground-truth samples; note how late they left."""
        if not self.pending and not self.pending_truth:
            return
        frames, self.pending = self.pending, []
        if frames:
            self.send(frames)
        for payload in self.pending_truth:
            self.gt_pub.put_bytes(payload)
            self.counters["ground_truth_sent"] += 1
        self.pending_truth = []
        now = time.time()
        self.output_lateness.add(now - (self.wall0 + self.due_at), now)
        self.outputs += 1

    def ground_truth(self, now: float) -> bytes:
        """sim/<namespace>/ground_truth (nav_msgs/Odometry, CDR) of the plant at sim time `now`."""
        pose, twist = self.fw.plant.pose, self.fw.plant.twist
        return self.truth_cdr.encode(self.wall0 + now, pose.x, pose.y, pose.theta, twist.v, twist.omega)

    # ---- the bus ------------------------------------------------------------------------------------------------
    def send(self, frames: list[can.Message]) -> None:
        try:
            send_frames(self.bus, frames)
        except Exception as exc:  # a full TX queue or a dropped session must not stop the emulator
            self.counters["send_errors"] += 1
            self.logs.log(logging.ERROR, "CAN send of %d frames (0x%03X...) failed: %s", len(frames),
                          frames[0].arbitration_id, exc)

    def handle(self, msg: can.Message, arrival: float) -> None:
        """Apply a received frame at the first step instant at or after its arrival; answer an RTR at once."""
        target = self.step_at(arrival)
        if target > self.steps:
            self.advance_to(target)
            if self.wall0 + self.due_at <= arrival:
                self.flush()  # outputs due before the frame arrived are late already; those of t_k wait for t_k
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            return
        replies = self.fw.handle_frame(msg.arbitration_id, bytes(msg.data), msg.is_remote_frame, self.sim_time,
                                       is_extended=msg.is_extended_id)
        if msg.arbitration_id in self.commands and msg.timestamp:
            self.command_age.add(arrival - msg.timestamp, arrival)
        if replies:
            stamp = self.wall0 + self.sim_time
            self.send([can.Message(timestamp=stamp, arbitration_id=f.arbitration_id, data=f.data,
                                   is_extended_id=False) for f in replies])

    def receive_until(self, deadline: float) -> None:
        """Handle frames as they arrive until wall-clock time `deadline`, then whatever is still queued."""
        while not self.comp.stop.is_set():
            remaining = deadline - time.time()
            try:
                msg = self.bus.recv(timeout=max(0.0, remaining))
            except Exception as exc:
                self.counters["recv_errors"] += 1
                self.logs.log(logging.ERROR, "CAN receive failed: %s", exc)
                self.comp.stop.wait(max(0.0, min(remaining, 0.1)))  # a downed interface fails at once: do not spin
                if remaining <= 0:
                    return
                continue
            if msg is None:
                return
            self.handle(msg, time.time())

    # ---- the process --------------------------------------------------------------------------------------------
    def report(self) -> None:
        for event in self.fw.drain_events():
            self.logs.log(logging.WARNING if event.level == "warning" else logging.INFO, "%s", event.message)

    def diagnostics(self, force: bool = False, message: str = "running") -> None:
        extra = self.fw.status()
        extra.update(self.counters)
        extra["outputs"] = self.outputs
        extra["bus_malformed"] = getattr(self.bus, "malformed", 0)  # payloads the virtual bus could not decode
        faulted = any(d.axis.error for d in self.fw.drives.values())
        level = msgs.WARN if faulted else msgs.OK
        self.comp.diagnostics(extra=extra, level=level, message="axis error" if faulted else message, force=force)

    def warm_up(self) -> None:
        """Do the one-time work (DBC parse, CDR serialiser generation) before the loop, not in its first outputs."""
        protocol.database()
        msgs.encode(msgs.odometry(time.time(), "world", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0), msgs.ODOMETRY)
        msgs.encode(msgs.diagnostic_array(time.time(), [(msgs.OK, NAME, "warm-up", NAME, self.fw.status())]),
                    msgs.DIAGNOSTIC_ARRAY)
        for drive in self.fw.drives.values():
            protocol.encode(drive.node_id, protocol.Cmd.HEARTBEAT, Axis_Error=0, Axis_State=1, Motor_Error_Flag=0,
                            Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)

    def run(self, duration: float) -> None:
        self.warm_up()
        self.wall0 = time.time()
        self.comp.ready()
        while not self.comp.stop.is_set():
            out = self.next_output_step()
            at = self.wall0 + out * self.dt
            self.receive_until(at)
            self.advance_to(out)
            self.flush()
            self.report()
            if time.monotonic() >= self._next_diag:
                self._next_diag = time.monotonic() + 1.0
                self.diagnostics()
            if duration > 0 and self.sim_time >= duration:
                break
        log.info("stopped at sim time %.3f s after %d steps: %d outputs (%d later than an encoder period), "
                 "%d dropped steps, %d send errors, frames rx %d tx %d", self.sim_time, self.steps, self.outputs,
                 self.output_lateness.overruns, self.counters["dropped_steps"], self.counters["send_errors"],
                 self.fw.counters["rx_frames"], self.fw.counters["tx_frames"])


def run(cfg: Config, args: argparse.Namespace) -> int:
    emu = cfg.emulator
    try:
        comp = Component(NAME, cfg)
    except Exception as exc:
        log.error("cannot open the Zenoh session on %s: %s", cfg.zenoh.endpoint, exc)
        return 1
    try:
        bus = open_bus(cfg.can, cfg.zenoh, session=comp.session, namespace=cfg.robot.namespace)
    except Exception as exc:
        log.error("cannot open CAN bus (interface '%s', channel '%s'): %s", cfg.can.interface, cfg.can.channel, exc)
        comp.close()
        return 1
    log.info("CAN interface '%s' channel '%s' (%s); nodes left=%d right=%d", cfg.can.interface, cfg.can.channel,
             getattr(bus, "channel_info", "?"), cfg.robot.left.node_id, cfg.robot.right.node_id)
    log.info("loop %.0f Hz, heartbeat every %g s, encoder frames every %g s, ground truth %.0f Hz on %s, "
             "watchdog %g s", emu.rate_hz, cfg.odrive.heartbeat_period, cfg.odrive.encoder_period,
             emu.ground_truth_rate_hz, topics.sim_key(topics.GROUND_TRUTH, cfg.robot.namespace),
             cfg.odrive.watchdog_timeout)
    emulator = Emulator(cfg, comp, bus, Firmware(cfg))
    try:
        emulator.run(args.duration)
        emulator.diagnostics(force=True, message="stopped")
    finally:
        try:
            bus.shutdown()
        finally:
            comp.close()
    return 0
