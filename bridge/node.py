"""Bridge process: ODrive CAN Simple on the CAN bus <-> ROS 2 messages on Zenoh; the shell around `bridge.core`.

Publishes wheel state, ticks, motor status and the raw frames, forwards `wheels/cmd` as Set_Input_Vel, arms both axes
on start (exiting non-zero if they do not come up) and idles them on stop; owns the bus, Zenoh and the threads.
Details: docs/can-bridge.md#node
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path
from typing import Any

import can

from bridge.core import LEFT, RIGHT, BridgeCore, Decoded, Note, Out
from bridge.frame_log import FrameLog
from trundle import msgs, topics
from trundle.canbus import open_bus, send_frames, wire
from trundle.canbus.wire import WireFrame
from trundle.canbus.zenoh_bus import ZenohBus
from trundle.component import Component, add_can_args, run_main
from trundle.config import Config
from trundle.fast_cdr import JointCommand, JointStateCdr, WheelTicksCdr, joint_command
from trundle.log_budget import LogBudget
from trundle.odrive.protocol import AxisState, error_names, state_name

log = logging.getLogger("bridge")

DRAIN_LIMIT = 10_000  # frames taken off the bus at once at most (over 20 s of both axes at the default rates)
MIRROR_LIMIT = 1500  # frames in one can/rx or can/tx message at most (a saturated 1 Mbit/s bus fills 0.17 s)
LEVELS = {"info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
DIAG_LEVELS = {"ok": msgs.OK, "warn": msgs.WARN, "error": msgs.ERROR}


URGENT = ("stalls", "axis_faults", "bus_faults")  # notes that go out on diagnostics at once (see Bridge.say)


class Bridge:
    def __init__(self, cfg: Config, comp: Component, bus: can.BusABC, frame_log: FrameLog | None = None) -> None:
        self.cfg = cfg
        self.comp = comp
        self.bus = bus
        self.frame_log = frame_log
        self.core = BridgeCore(cfg)
        self.lock = threading.Lock()  # the core: the main thread and the command handler
        self._send_lock = threading.Lock()
        self.channel = cfg.can.channel or cfg.can.interface
        self.pub_state = comp.publisher(topics.WHEEL_STATE)
        self.pub_ticks = comp.publisher(topics.WHEEL_TICKS)
        cpt = cfg.robot.counts_per_wheel_turn
        self.ticks_cdr = WheelTicksCdr(topics.WHEEL_JOINTS, (cpt, cpt))
        self.state_cdr = JointStateCdr(topics.WHEEL_JOINTS)
        self.pub_status = comp.publisher(topics.MOTOR_STATUS)
        self.pub_rx = comp.publisher(topics.CAN_RX)
        self.pub_tx = comp.publisher(topics.CAN_TX)
        period = cfg.odrive.encoder_period
        self.frames_to_ticks = comp.stage("frames_to_ticks", period)  # encoder frames taken off the bus -> ticks out
        self.frame_age = comp.stage("frame_age")  # encoder frames taken off the bus, against their stamp
        self.command_forward = comp.stage("command_forward", 1.0 / cfg.control.rate_hz)  # wheels/cmd in -> on the bus
        self.logs = LogBudget(log)
        self._mirror_lock = threading.Lock()
        self._mirror: dict[str, list[WireFrame]] = {"rx": [], "tx": []}  # frames not mirrored yet
        self._next_mirror = 0.0
        self._next_diag = 0.0

    def say(self, notes: list[Note]) -> None:
        """Log the core's notes; a fault of the robot (a stall, an axis error, a bus fault: said once per fault) also
        goes out on diagnostics at once, from this thread. Left to the main loop's next look at the clock, a stall
        re-armed in the meantime was never reported. Bad frames and commands are only counted: a flood of them must
        not become a flood of diagnostics. Call it outside self.lock."""
        urgent = False
        for note in notes:
            self.logs.log(LEVELS[note.level], "%s", note.message)
            urgent = urgent or note.counter in URGENT or (note.level == "error" and not note.counter)
        if urgent:
            self.diagnostics(force=True)

    # ---- to the bus ----------------------------------------------------------------------------------------------
    def send(self, frames: list[Out]) -> None:
        """Send frames of one instant together; mirror them on can/tx and in the CAN log."""
        if not frames:
            return
        out = [can.Message(timestamp=f.stamp, arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False)
               for f in frames]
        try:
            with self._send_lock:
                send_frames(self.bus, out, timeout=0.01)
        except can.CanError as exc:
            self.comp.counters.inc("send_error")
            with self.lock:
                notes = self.core.link_error(f"send of {len(out)} frames (0x{out[0].arbitration_id:03X}...) failed: "
                                             f"{exc}", time.monotonic(), time.time())
            self.say(notes)  # logged once per fault
            return
        wall = time.time()
        self.comp.counters.inc("tx_frames", len(out))
        self.mirror("tx", [WireFrame(wall, m.arbitration_id, bytes(m.data), m.dlc) for m in out])
        if self.frame_log is not None:
            for m in out:
                m.timestamp = wall
                self.frame_log.write(m, rx=False)

    def on_wheel_cmd(self, msg: JointCommand, arrival: float) -> None:
        """A wheel command, on Zenoh's receive thread: to the bus at once."""
        with self.lock:
            frames, notes = self.core.on_command(msg.name, list(msg.velocity), msg.stamp, time.monotonic())
        self.send(frames)
        if frames:
            self.command_forward.add(time.time() - arrival)
        self.say(notes)

    def tick(self) -> None:
        """What the clock calls for: stale zeros, re-arming, the bus-silence check."""
        with self.lock:
            frames, notes = self.core.due(time.monotonic())
        self.send(frames)
        self.say(notes)

    def deadline(self) -> float:
        """When the clock next calls for something [s, monotonic]: stale zeros, re-arming, a silence check, the
        mirror, the diagnostics."""
        now = time.monotonic()
        with self.lock:
            deadline = min(self.core.next_deadline(now), self._next_diag)
        if self.cfg.bridge.mirror_period > 0:
            deadline = min(deadline, self._next_mirror)
        return deadline

    def enable(self) -> None:
        with self.lock:
            frames = self.core.enable_frames()
        self.send(frames)

    def disable(self) -> None:
        with self.lock:
            frames = self.core.disable_frames()
            self.core.armed = False  # a command still arriving now is forwarded as zeros
        self.send(frames)

    # ---- from the bus --------------------------------------------------------------------------------------------
    def pump(self, timeout: float = 0.05) -> int:
        """Wait up to `timeout` for a frame; handle it and everything queued behind it. Returns how many."""
        first = self.bus.recv(timeout=timeout)
        if first is None:
            return 0
        arrival = time.time()
        batch = [first]
        try:
            while len(batch) < DRAIN_LIMIT:
                more = self.bus.recv(timeout=0.0)
                if more is None:
                    break
                batch.append(more)
        finally:  # a receive failing mid-drain still leaves the frames drained so far to handle
            self.handle(batch, arrival)
        return len(batch)

    def handle(self, batch: list[can.Message], arrival: float) -> None:
        try:
            with self.lock:
                decoded = self.core.on_frames(batch, arrival, time.monotonic())
        except Exception:  # a bug on one batch must not stop the bridge
            self.comp.counters.inc("frame_handler_error")
            log.exception("handling %d frames failed", len(batch))
            return
        self.publish(decoded, arrival)
        if self.frame_log is not None:
            for f in batch:
                self.frame_log.write(f, rx=True)
        self.say(decoded.notes)

    def publish(self, d: Decoded, arrival: float) -> None:
        for t in d.ticks:  # first: odometry, and the whole loop, waits for these
            self.pub_ticks.put_bytes(self.ticks_cdr.encode(t.stamp, t.shadow_count, t.count_in_cpr))
            now = time.time()
            self.frames_to_ticks.add(now - arrival, now)
            self.frame_age.add(arrival - t.stamp, now)
        for w in d.states:
            self.pub_state.put_bytes(self.state_cdr.encode(w.stamp, w.position, w.velocity))
        if d.statuses:  # the heartbeats of one read (both axes, at the default rates) in one message
            statuses = []
            for st in d.statuses:
                closed = st.state == AxisState.CLOSED_LOOP_CONTROL
                level = msgs.ERROR if st.error else (msgs.OK if closed else msgs.WARN)
                statuses.append((level, topics.WHEEL_JOINTS[st.side],
                                 f"{state_name(st.state)}, {error_names(st.error, sep='|')}",
                                 f"odrive node {self.core.nodes[st.side]}",
                                 {"axis_state": st.state, "axis_error": f"0x{st.error:08X}", **st.flags}))
            self.pub_status.put(msgs.diagnostic_array(max(st.stamp for st in d.statuses), statuses))
        if d.mirrored:
            self.mirror("rx", wire.from_messages(d.mirrored, arrival))

    def mirror(self, direction: str, frames: list[Any]) -> None:
        """Queue frames for can/rx or can/tx; they go out every bridge.mirror_period (at once when it is 0)."""
        with self._mirror_lock:
            pending = self._mirror[direction]
            pending.extend(frames)
            full = len(pending) >= MIRROR_LIMIT
        if full or self.cfg.bridge.mirror_period <= 0:
            self.flush_mirror()

    def flush_mirror(self) -> None:
        """Publish the mirrored frames queued so far, one message per direction."""
        with self._mirror_lock:
            pending, self._mirror = self._mirror, {"rx": [], "tx": []}
        for direction, pub in (("rx", self.pub_rx), ("tx", self.pub_tx)):
            frames = pending[direction]
            if frames:
                pub.put_bytes(wire.encode(frames[-1].stamp, self.channel, frames))

    def receive_failed(self, exc: Exception) -> None:
        self.comp.counters.inc("recv_error")
        with self.lock:
            notes = self.core.link_error(f"receive failed: {exc}", time.monotonic(), time.time())
        self.say(notes)  # logged once per fault
        self.comp.stop.wait(0.1)  # a downed interface fails every call at once: do not spin

    def serve(self, until: float | None = None) -> None:
        """Handle the bus and the clock until stopped (or until monotonic time `until`). The bus first: what the
        clock calls for is done only when it is due (on a saturated bus the loop turns once per frame)."""
        deadline = time.monotonic()
        while not self.comp.stop.is_set() and (until is None or time.monotonic() < until):
            wait = max(0.0, min(deadline, until if until is not None else deadline) - time.monotonic())
            try:
                self.pump(timeout=wait)
            except can.CanError as exc:
                self.receive_failed(exc)
            except Exception as exc:  # an interface's bug (OSError, ValueError, ...) is a link fault, not the end
                log.exception("the CAN interface raised %s on receive", type(exc).__name__)
                self.receive_failed(exc)
            now = time.monotonic()
            if now < deadline:
                continue
            self.tick()
            if now >= self._next_mirror:
                self._next_mirror = now + self.cfg.bridge.mirror_period
                self.flush_mirror()
            if now >= self._next_diag:
                self._next_diag = now + 1.0
                self.diagnostics()
            deadline = self.deadline()

    def diagnostics(self, force: bool = False) -> None:
        """The 1 Hz diagnostics; `force`: now, whatever the 1 Hz limit (a fault was just said)."""
        with self.lock:
            level, message = self.core.status()
            extra: dict[str, Any] = {"left_state": self.core.axis_state[LEFT],
                                     "right_state": self.core.axis_state[RIGHT], **self.core.counters}
            if self.core.last_stall:
                extra["stall"] = self.core.last_stall
        extra["bus_malformed"] = getattr(self.bus, "malformed", 0)  # payloads the virtual bus could not decode
        self.comp.diagnostics(extra=extra, level=DIAG_LEVELS[level], message=message, force=force)

    def bring_up(self) -> int:
        """Enable both axes, keep their watchdogs fed with zeros, and wait for CLOSED_LOOP_CONTROL in the heartbeats."""
        cfg = self.cfg
        deadline = time.monotonic() + cfg.bridge.startup_timeout
        next_enable = 0.0
        while not self.comp.stop.is_set():
            now = time.monotonic()
            with self.lock:
                up = self.core.both_closed_loop()
            if up:
                log.info("both axes in CLOSED_LOOP_CONTROL")
                return 0
            if now > deadline:
                core = self.core
                for side in (LEFT, RIGHT):
                    if core.closed_loop(side):
                        continue
                    log.error("%s (node %d) did not reach CLOSED_LOOP_CONTROL: %s, %s", topics.WHEEL_JOINTS[side],
                              core.nodes[side], state_name(core.axis_state[side]),
                              error_names(core.axis_error[side], sep="|"))
                if not core.heartbeat_seen:
                    log.error("no heartbeat at all on %s/%s: is the controller powered and the bus configured "
                              "(can.interface, can.channel, robot.*.node_id)?", cfg.can.interface, cfg.can.channel)
                return 1
            if now >= next_enable:  # re-send: the first frames may precede the controller's bus subscription
                self.enable()
                next_enable = now + 0.5
            self.serve(until=min(next_enable, deadline, now + 0.05))
        return 1


def run(cfg: Config, _args: argparse.Namespace) -> int:
    frame_log = None
    if cfg.bridge.can_log:
        try:
            frame_log = FrameLog(Path(cfg.bridge.can_log), cfg.can.channel or cfg.can.interface)
        except (ValueError, OSError) as exc:
            log.error("bridge.can_log = %r: %s (use a .log, .asc, .blf, .csv or .trc file)", cfg.bridge.can_log, exc)
            return 2
        log.info("writing every raw frame to %s", cfg.bridge.can_log)
    comp = Component("bridge", cfg)
    try:
        bus = open_bus(cfg.can, cfg.zenoh, session=comp.session, namespace=cfg.robot.namespace)
    except can.CanError as exc:
        log.error("%s", exc)
        comp.close()
        if frame_log is not None:
            frame_log.close()
        return 1
    log.info("CAN %s channel %s, axes: left node %d, right node %d; re-arming policy %s", cfg.can.interface,
             cfg.can.channel, cfg.robot.left.node_id, cfg.robot.right.node_id, cfg.bridge.rearm)
    bridge = Bridge(cfg, comp, bus, frame_log)
    comp.subscribe(topics.WHEEL_CMD, bridge.on_wheel_cmd, timed=True, decode=joint_command)
    code = 0
    try:
        comp.await_subscribers()  # before the first frames: the bring-up's go to can/tx, and on into the log
        comp.go_realtime()  # from arming on, the axes' watchdogs need the zeros on time
        code = bridge.bring_up()
        if code == 0:
            comp.ready()
            if isinstance(bus, ZenohBus):  # from now on frames are handled as they arrive (see the docstring)
                bus.set_frames_handler(lambda frames: bridge.handle(frames, time.time()))
            bridge.serve()
    finally:
        bridge.disable()
        comp.stop.set()
        bridge.flush_mirror()
        bus.shutdown()
        if frame_log is not None:
            frame_log.close()
            log.info("%d frames written to %s", frame_log.frames, frame_log.path)
        comp.close()
    return code


def main(argv: list[str] | None = None) -> int:
    return run_main("bridge", run, argv, __doc__ or "", extra_args=add_can_args)
