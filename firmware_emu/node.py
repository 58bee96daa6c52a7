"""`trundle emu`: the process shell around the pure Firmware: CAN bus in and out, ground truth out, fixed-rate loop.

Each tick of the FixedRate loop (emulator.rate_hz): drain the bus into Firmware.handle_frame, advance the physics by
as many fixed steps dt = 1 / rate_hz as wall time requires (one, plus one per deadline the loop skipped, at most
MAX_STEPS_PER_TICK; beyond that sim time falls behind and the dropped steps are counted), send every produced frame,
publish ground truth on its sim-time grid, log the firmware's events and publish 1 Hz diagnostics.
Sim time is steps * dt; message stamps are the wall-clock time of the sim step (time.time() at sim time 0 plus sim
time, shifted by any dropped steps so they stay on the wall clock).
"""

from __future__ import annotations

import argparse
import logging
import time
from typing import Any

import can

from firmware_emu.firmware import Firmware, Frame, GridSchedule
from trundle import msgs, topics
from trundle.canbus import open_bus
from trundle.component import Component, add_can_args, run_main
from trundle.config import Config
from trundle.odrive import protocol

log = logging.getLogger("firmware_emu")

NAME = "firmware_emu"
MAX_STEPS_PER_TICK = 50  # catch-up bound after skipped deadlines
MAX_RX_PER_TICK = 500  # frames taken from the bus per tick; the rest wait for the next tick
LOG_BUDGET_PER_S = 20  # event and error log lines per second before suppression
DIAG_EVERY_TICKS = 100

DESCRIPTION = """\
Emulates a two-axis ODrive motor controller (CAN Simple protocol, firmware 0.5.x subset) with its two motors,
encoders and the differential-drive vehicle they move, in real time.

On the CAN bus it answers like the real controller: Heartbeat every odrive.heartbeat_period, Get_Encoder_Estimates and
Get_Encoder_Count every odrive.encoder_period per axis, RTR requests, Set_Axis_State / Set_Controller_Mode /
Set_Input_Vel / Set_Limits / Estop / Clear_Errors / Reboot, and the velocity watchdog (odrive.watchdog_timeout).
Node ids come from robot.left.node_id and robot.right.node_id. The plant's ground truth (nav_msgs/Odometry, frame
world) is published on Zenoh under sim/ground_truth, which the stack never reads."""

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


class LogBudget:
    """At most `budget` log lines per wall-clock second; the rest are counted and summarised."""

    def __init__(self, budget: int = LOG_BUDGET_PER_S) -> None:
        self.budget = budget
        self._window = time.monotonic()
        self._used = 0
        self.suppressed = 0

    def log(self, level: int, message: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._window >= 1.0:
            if self.suppressed:
                log.warning("%d further log messages suppressed in the last second", self.suppressed)
            self._window, self._used, self.suppressed = now, 0, 0
        if self._used < self.budget:
            self._used += 1
            log.log(level, message, *args)
        else:
            self.suppressed += 1


class Shell:
    """The loop state of one emulator process: the bus, the firmware, the publishers and the shell's counters."""

    def __init__(self, cfg: Config, comp: Component, bus: can.BusABC, firmware: Firmware) -> None:
        self.cfg = cfg
        self.comp = comp
        self.bus = bus
        self.fw = firmware
        self.dt = 1.0 / cfg.emulator.rate_hz
        self.gt_pub = comp.publisher(topics.GROUND_TRUTH, sim=True)
        self.gt_schedule = GridSchedule(1.0 / cfg.emulator.ground_truth_rate_hz)
        self.logs = LogBudget()
        self.steps = 0
        self.wall0 = time.time()
        self.counters: dict[str, int] = dict.fromkeys(
            ("catchup_steps", "dropped_steps", "send_errors", "recv_errors", "error_frames", "ground_truth_sent"), 0)

    @property
    def sim_time(self) -> float:
        return self.steps * self.dt

    def receive(self) -> None:
        for _ in range(MAX_RX_PER_TICK):
            try:
                msg = self.bus.recv(timeout=0)
            except Exception as exc:
                self.counters["recv_errors"] += 1
                self.logs.log(logging.ERROR, "CAN receive failed: %s", exc)
                return
            if msg is None:
                return
            if msg.is_error_frame:
                self.counters["error_frames"] += 1
                continue
            self.send(self.fw.handle_frame(msg.arbitration_id, bytes(msg.data), msg.is_remote_frame, self.sim_time,
                                           is_extended=msg.is_extended_id))

    def send(self, frames: list[Frame]) -> None:
        stamp = self.wall0 + self.sim_time  # the simulated instant the frames belong to (see the zenoh bus)
        for frame in frames:
            try:
                self.bus.send(can.Message(timestamp=stamp, arbitration_id=frame.arbitration_id, data=frame.data,
                                          is_extended_id=False))
            except Exception as exc:  # a full TX queue or a dropped session must not stop the emulator
                self.counters["send_errors"] += 1
                self.logs.log(logging.ERROR, "CAN send of 0x%03X failed: %s", frame.arbitration_id, exc)

    def advance(self, skipped: int) -> None:
        n = 1 + skipped
        if n > MAX_STEPS_PER_TICK:
            dropped = n - MAX_STEPS_PER_TICK
            self.counters["dropped_steps"] += dropped
            self.wall0 += dropped * self.dt  # sim time falls behind; keep the stamps on the wall clock
            self.logs.log(logging.WARNING, "loop stalled: %d steps dropped, sim time now lags wall time", dropped)
            n = MAX_STEPS_PER_TICK
        self.counters["catchup_steps"] += n - 1
        for _ in range(n):
            self.steps += 1
            now = self.sim_time
            self.send(self.fw.step(self.dt, now))
            if self.gt_schedule.due(now):
                self.publish_ground_truth(now)

    def publish_ground_truth(self, now: float) -> None:
        pose, twist = self.fw.plant.pose, self.fw.plant.twist
        self.gt_pub.put(msgs.odometry(self.wall0 + now, "world", "base_link", pose.x, pose.y, pose.theta, twist.v,
                                      twist.omega))
        self.counters["ground_truth_sent"] += 1

    def report(self) -> None:
        for event in self.fw.drain_events():
            self.logs.log(logging.WARNING if event.level == "warning" else logging.INFO, "%s", event.message)

    def diagnostics(self, force: bool = False, message: str = "running") -> None:
        extra = self.fw.status()
        extra.update(self.counters)
        faulted = any(d.axis.error for d in self.fw.drives.values())
        level = msgs.WARN if faulted else msgs.OK
        self.comp.diagnostics(extra=extra, level=level, message="axis error" if faulted else message, force=force)

    def warm_up(self) -> None:
        """Do the one-time work (DBC parse, CDR serialiser generation) before the loop, not in its first ticks."""
        protocol.database()
        msgs.encode(msgs.odometry(time.time(), "world", "base_link", 0.0, 0.0, 0.0, 0.0, 0.0), msgs.ODOMETRY)
        msgs.encode(msgs.diagnostic_array(time.time(), [(msgs.OK, NAME, "warm-up", NAME, self.fw.status())]),
                    msgs.DIAGNOSTIC_ARRAY)
        for drive in self.fw.drives.values():
            protocol.encode(drive.node_id, protocol.Cmd.HEARTBEAT, Axis_Error=0, Axis_State=1, Motor_Error_Flag=0,
                            Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)

    def run(self, duration: float) -> None:
        self.warm_up()
        loop = self.comp.rate(self.cfg.emulator.rate_hz)
        self.wall0 = time.time()
        self.comp.ready()
        skipped = 0
        ticks = 0
        while not self.comp.stop.is_set():
            self.receive()
            self.advance(skipped)
            self.report()
            ticks += 1
            if ticks % DIAG_EVERY_TICKS == 0:
                self.diagnostics()
            if duration > 0 and self.sim_time >= duration:
                break
            skipped = loop.sleep()
        log.info("stopped at sim time %.3f s after %d steps: %d loop overruns, %d catch-up steps, %d dropped steps, "
                 "%d send errors, frames rx %d tx %d", self.sim_time, self.steps, loop.overruns,
                 self.counters["catchup_steps"], self.counters["dropped_steps"], self.counters["send_errors"],
                 self.fw.counters["rx_frames"], self.fw.counters["tx_frames"])


def run(cfg: Config, args: argparse.Namespace) -> int:
    emu = cfg.emulator
    try:
        comp = Component(NAME, cfg)
    except Exception as exc:
        log.error("cannot open the Zenoh session on %s: %s", cfg.zenoh.endpoint, exc)
        return 1
    try:
        bus = open_bus(cfg.can, cfg.zenoh)
    except Exception as exc:
        log.error("cannot open CAN bus (interface '%s', channel '%s'): %s", cfg.can.interface, cfg.can.channel, exc)
        comp.close()
        return 1
    log.info("CAN interface '%s' channel '%s' (%s); nodes left=%d right=%d", cfg.can.interface, cfg.can.channel,
             getattr(bus, "channel_info", "?"), cfg.robot.left.node_id, cfg.robot.right.node_id)
    log.info("loop %.0f Hz, heartbeat every %g s, encoder frames every %g s, ground truth %.0f Hz on %s, "
             "watchdog %g s", emu.rate_hz, cfg.odrive.heartbeat_period, cfg.odrive.encoder_period,
             emu.ground_truth_rate_hz, topics.sim_key(topics.GROUND_TRUTH), cfg.odrive.watchdog_timeout)
    shell = Shell(cfg, comp, bus, Firmware(cfg))
    try:
        shell.run(args.duration)
        shell.diagnostics(force=True, message="stopped")
    finally:
        try:
            bus.shutdown()
        finally:
            comp.close()
    return 0
