"""`trundle can check`: preflight of the motor controllers on the configured CAN bus, before anything arms them.

Listens, never sends, and judges (`judge()`, pure) what the stack needs: both wheels' nodes heard at the configured
rates, with no error, in a state the bridge can arm from; `trundle can prove-watchdog` is watchdog_proof.py.
Details: docs/tools.md#can_check
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import asdict, dataclass, field

import can

from trundle.canbus import describe, open_bus
from trundle.component import add_can_args, add_common_args, parse_config
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import (
    FLAGS,
    RATE_TOLERANCE,
    AxisState,
    Cmd,
    ProtocolError,
    error_names,
    state_name,
)

DESCRIPTION = """\
`trundle can check`: preflight of the motor controllers on the configured CAN bus, before anything arms them.

    trundle can check [--duration S] [--json] [--can-interface I --can-channel C --bitrate B] [--set ...]
    trundle can prove-watchdog [--json] [...]   (arms the motors briefly at zero velocity)

Listens (never sends) for --duration seconds (default 2 s, at least 10 heartbeat periods) and lists every CAN
Simple node heard: its axis state and axis error from the last Heartbeat, the motor/encoder/controller error flags,
and the rates of Heartbeat and Get_Encoder_Estimates, in the frames' own time. Then it checks what the stack needs:

- both wheels' nodes (robot.left.node_id, robot.right.node_id) are heard;
- each sends Heartbeats at 1 / odrive.heartbeat_period and Get_Encoder_Estimates at 1 / odrive.encoder_period, within
  +-20 % (a controller configured otherwise makes odometry and the watchdog handling wrong);
- neither reports an axis error or an error flag, and neither is in a state the bridge cannot arm from (IDLE, or
  already CLOSED_LOOP_CONTROL, are the ones it can).

Exit 0 when all hold ("ready to arm"), 1 with the list of what is off ("refusing to arm"), 2 when the bus cannot be
opened or the config is bad. `trundle run --no-emulator` runs this first and starts nothing that arms the motors
unless it passes. Other nodes on the bus are listed, not judged.

Listening cannot tell whether a controller's watchdog is on; `trundle can prove-watchdog` (run next by
`trundle run --no-emulator`) finds out by arming each axis at zero velocity and waiting for the watchdog to idle it.
Details: docs/tools.md#can_check
"""

log = logging.getLogger("can-check")

ARMABLE = (AxisState.IDLE, AxisState.CLOSED_LOOP_CONTROL)


@dataclass
class Node:
    """What one node sent during the listening window."""

    node_id: int
    heartbeats: int = 0
    encoder_estimates: int = 0
    encoder_counts: int = 0
    axis_state: int | None = None
    axis_error: int = 0
    flags: dict[str, int] = field(default_factory=dict)
    # (first, last) frame timestamp [s] per counter above: the rate is measured in the frames' own time
    spans: dict[str, tuple[float, float]] = field(default_factory=dict)

    def add(self, decoded: protocol.Decoded, stamp: float) -> None:
        s = decoded.signals
        if decoded.cmd == Cmd.HEARTBEAT:
            what = "heartbeats"
            self.axis_state, self.axis_error = int(s["Axis_State"]), int(s["Axis_Error"])
            self.flags = {name: int(s[name]) for name in FLAGS if name in s}
        elif decoded.cmd == Cmd.GET_ENCODER_ESTIMATES:
            what = "encoder_estimates"
        elif decoded.cmd == Cmd.GET_ENCODER_COUNT:
            what = "encoder_counts"
        else:
            return
        setattr(self, what, getattr(self, what) + 1)
        first, _last = self.spans.get(what, (stamp, stamp))
        self.spans[what] = (first, stamp)

    def rate(self, what: str, duration: float) -> float:
        """Frames per second of counter `what`: (n - 1) over the span of their timestamps, so that frames delivered
        in a burst (the listener, or the bus, held up for a moment) count at the rate they were sent; n over the
        listening window when there are too few, or no timestamps."""
        n = getattr(self, what)
        first, last = self.spans.get(what, (0.0, 0.0))
        if n >= 3 and last > first:
            return (n - 1) / (last - first)
        return n / duration


@dataclass
class Report:
    duration: float
    bus: str
    nodes: dict[int, Node]
    problems: list[str]
    frames: int = 0
    undecodable: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def judge(nodes: dict[int, Node], cfg: Config, duration: float) -> list[str]:
    """What is off for the stack to arm these controllers (empty: ready)."""
    problems = []
    expected = {"heartbeats": (cfg.odrive.heartbeat_period, "odrive.heartbeat_period"),
                "encoder_estimates": (cfg.odrive.encoder_period, "odrive.encoder_period")}
    for wheel, node_id in (("left", cfg.robot.left.node_id), ("right", cfg.robot.right.node_id)):
        node = nodes.get(node_id)
        who = f"{wheel} wheel (node {node_id}, robot.{wheel}.node_id)"
        if node is None or node.heartbeats == 0:
            problems.append(f"{who}: no heartbeat heard in {duration:g} s; is it powered, on this bus, at this "
                            "bitrate, with axis.config.can.node_id set to it?")
            continue
        for what, (period, key) in expected.items():
            rate, hz = node.rate(what, duration), 1.0 / period
            if abs(rate - hz) > RATE_TOLERANCE * hz:
                problems.append(f"{who}: {what.replace('_', ' ')} at {rate:.1f} Hz, configured {hz:g} Hz ({key} = "
                                f"{period:g} s); set the controller's CAN message rate to match")
        if node.axis_error:
            problems.append(f"{who}: axis error {error_names(node.axis_error)} (0x{node.axis_error:08X}); fix the cause"
                            ", then clear it (Clear_Errors) before arming")
        for flag, value in node.flags.items():
            if value:
                problems.append(f"{who}: {flag.replace('_', ' ').lower()} set (0x{value:X})")
        if node.axis_state is not None and node.axis_state not in ARMABLE:
            problems.append(f"{who}: in {state_name(node.axis_state)}; the bridge arms from IDLE only")
    return problems


def listen(bus: can.BusABC, duration: float) -> tuple[dict[int, Node], int, int]:
    """(nodes heard, frames, frames outside CAN Simple) over `duration` seconds of the bus."""
    nodes: dict[int, Node] = {}
    frames = undecodable = 0
    deadline = time.monotonic() + duration  # scheduling only: the window's length
    while (left := deadline - time.monotonic()) > 0:
        frame = bus.recv(timeout=min(left, 0.1))
        if frame is None or frame.is_error_frame:
            continue
        frames += 1
        try:
            decoded = protocol.decode(frame.arbitration_id, bytes(frame.data), frame.is_remote_frame,
                                      frame.is_extended_id)
        except ProtocolError:
            undecodable += 1
            continue
        if decoded.is_rtr:
            continue
        # the frame's own timestamp (the kernel's reception time on SocketCAN, the instant it describes on the
        # virtual bus); the arrival time when the interface gives none
        nodes.setdefault(decoded.node_id, Node(decoded.node_id)).add(decoded, frame.timestamp or time.time())
    return nodes, frames, undecodable


def check(cfg: Config, duration: float) -> Report:
    """Open the configured bus, listen, judge. Raises can.CanError when the bus cannot be opened."""
    bus = open_bus(cfg.can, cfg.zenoh, namespace=cfg.robot.namespace)
    try:
        nodes, frames, undecodable = listen(bus, duration)
        where = describe(bus, cfg.can)
    finally:
        bus.shutdown()
    return Report(duration, where, dict(sorted(nodes.items())), judge(nodes, cfg, duration), frames, undecodable)


def print_report(report: Report, cfg: Config) -> None:
    print(f"CAN bus {report.bus}: {report.frames} frames in {report.duration:g} s"
          + (f" ({report.undecodable} not CAN Simple)" if report.undecodable else ""))
    wheels = {cfg.robot.left.node_id: "left", cfg.robot.right.node_id: "right"}
    print(f"{'node':>4}  {'wheel':<6} {'state':<22} {'axis error':<28} {'heartbeat':>10} {'encoder':>9}")
    for node_id in sorted({*report.nodes, *wheels}):
        node = report.nodes.get(node_id, Node(node_id))
        print(f"{node_id:>4}  {wheels.get(node_id, '-'):<6} {state_name(node.axis_state):<22} "
              f"{error_names(node.axis_error):<28} {node.rate('heartbeats', report.duration):>7.1f} Hz "
              f"{node.rate('encoder_estimates', report.duration):>6.1f} Hz")
    if report.ok:
        print("ready to arm: both wheels' controllers answer at the configured rates, with no error")
    else:
        print("refusing to arm:")
        for p in report.problems:
            print(f"  - {p}")


def build_parser() -> argparse.ArgumentParser:
    from tools.preflight import watchdog_proof  # here, not at the top: it builds on this module's helpers

    parser = argparse.ArgumentParser(prog="trundle can", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    chk = sub.add_parser("check", help="preflight: nodes heard, their state, errors and rates; exit 1 if not ready",
                         description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(chk)
    add_can_args(chk)
    chk.add_argument("--duration", type=float, default=2.0, help="listening window [s] (default 2)")
    chk.add_argument("--json", action="store_true", help="print the report as JSON")
    chk.set_defaults(run=run_check)
    prove = sub.add_parser("prove-watchdog", help="arm both axes briefly at zero velocity and prove that each "
                           "controller's watchdog idles it when commands stop; exit 1 (axes put IDLE) if not",
                           description=watchdog_proof.DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(prove)
    add_can_args(prove)
    watchdog_proof.add_arguments(prove)
    prove.set_defaults(run=watchdog_proof.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args, cfg = parse_config(build_parser(), argv, "can-check")
    if cfg is None:
        return 2
    return int(args.run(args, cfg))


def run_check(args: argparse.Namespace, cfg: Config) -> int:
    if not args.duration >= 10 * cfg.odrive.heartbeat_period:
        log.error("--duration %g s is too short to measure rates: give at least 10 heartbeat periods (%g s)",
                  args.duration, 10 * cfg.odrive.heartbeat_period)
        return 2
    try:
        report = check(cfg, args.duration)
    except can.CanError as exc:
        log.error("%s", exc)
        return 2
    if args.json:
        print(json.dumps({**asdict(report), "ok": report.ok}, indent=2, default=str))
    else:
        print_report(report, cfg)
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
