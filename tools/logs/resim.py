"""`trundle resim FILE --component localization|control`: re-run a stack component on a log's recorded inputs.

The component's own core is fed the recorded inputs in stamp order, with the recorded configuration, and its new
outputs are diffed against the recorded ones: zero on unchanged code, what a change does otherwise.
Details: docs/tools.md#resim
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from mcap.exceptions import McapError

from stack.control import ControlCore, Tick, planned_from
from stack.localization import LocalizationCore
from tools.logs import mcap_log
from tools.logs.mcap_log import McapSink
from trundle import msgs, topics
from trundle.component import add_common_args, setup_logging
from trundle.config import Config, ConfigError, load_config
from trundle.fast_cdr import PlanarOdometry, Ticks
from trundle.transport import Counter

DESCRIPTION = """\
`trundle resim FILE --component localization|control`: re-run a stack component on a log's recorded inputs.

A fresh instance of the component's core (the very code the process runs every tick) is fed the recorded inputs in
stamp order, as fast as the machine goes. The new outputs go to a new MCAP (--out), and a diff against the recorded
outputs prints, per field, the number of outputs compared, the max and the RMS difference. On its own log with
unchanged code the diff is exactly zero; after a change to localization or control it shows what the change does to
yesterday's data. --check exits 1 unless the outputs are identical.

- localization: input robot/wheels/ticks, output robot/odom, compared with each recorded odometry message at the
  same stamp (fields x, y, yaw [m, m, rad], v, omega [m/s, rad/s]).
- control: inputs robot/odom, robot/planning/trajectory, robot/planning/goal, in the schedule the recorded
  robot/control/status names; outputs robot/cmd_vel and robot/wheels/cmd, compared tick by tick (fields v, omega,
  left, right, and the state).

The component's configuration is the one recorded in the log (metadata `config/<component>`, else `config`), with
--config / --set applied on top: `--set localization.separation_scale=1.01` shows what a calibration change does.
Details: docs/tools.md#resim
"""

log = logging.getLogger("resim")

COMPONENTS = ("localization", "control")


class FieldDiff(NamedTuple):
    field: str
    compared: int
    max_abs: float
    rms: float


class Result(NamedTuple):
    component: str
    outputs: int  # produced by the resim
    diffs: list[FieldDiff]
    missing: int  # recorded outputs (or scheduled inputs) the resim could not pair
    state_mismatches: int
    counters: dict[str, int]

    @property
    def identical(self) -> bool:
        return self.missing == 0 and self.state_mismatches == 0 and all(
            d.max_abs == 0.0 and d.compared > 0 for d in self.diffs)


def recorded_config(metadata: dict[str, dict[str, str]], component: str, args: argparse.Namespace) -> Config:
    base = mcap_log.recorded_config(metadata, component)
    if base is None:
        log.warning("the log records no configuration: using the embedded defaults")
    return load_config(args.config, args.overrides, base=base)


def field_diffs(pairs: list[tuple[tuple[float, ...], tuple[float, ...]]], names: tuple[str, ...],
                angular: tuple[str, ...] = ()) -> list[FieldDiff]:
    diffs = []
    for i, name in enumerate(names):
        deltas = [b[i] - a[i] for a, b in pairs]
        if name in angular:
            deltas = [math.remainder(d, 2 * math.pi) for d in deltas]
        n = len(deltas)
        diffs.append(FieldDiff(name, n, max((abs(d) for d in deltas), default=0.0),
                               math.sqrt(sum(d * d for d in deltas) / n) if n else 0.0))
    return diffs


def odom_fields(m: Any) -> tuple[float, ...]:
    x, y, yaw = msgs.pose_xytheta(m.pose.pose)
    return x, y, yaw, m.twist.twist.linear.x, m.twist.twist.angular.z


def resim_localization(path: Path, cfg: Config, sink: McapSink | None) -> Result:
    ns = cfg.robot.namespace
    ticks_key, odom_key = topics.robot_key(ns, topics.WHEEL_TICKS), topics.robot_key(ns, topics.ODOM)
    log_msgs = mcap_log.read_decoded(path, [ticks_key, odom_key])
    counters = Counter()
    core = LocalizationCore(cfg, counters)
    produced: dict[int, Any] = {}
    ticks = sorted(log_msgs[ticks_key], key=lambda m: msgs.to_nanoseconds(m.header.stamp))  # stable: ties keep order
    for m in ticks:
        out = core.on_ticks(Ticks.from_msg(m))
        if out is None:
            continue  # ticks refused (out of order), or not the first of their localization period
        new = msgs.decode(out, msgs.ODOMETRY)
        stamp = msgs.to_nanoseconds(new.header.stamp)
        produced[stamp] = new
        if sink is not None:
            sink.write(odom_key, msgs.ODOMETRY, out, stamp, stamp)
    pairs, missing = [], 0
    for rec in log_msgs[odom_key]:
        new = produced.get(msgs.to_nanoseconds(rec.header.stamp))
        if new is None:
            missing += 1
        else:
            pairs.append((odom_fields(rec), odom_fields(new)))
    diffs = field_diffs(pairs, ("x", "y", "yaw", "v", "omega"), angular=("yaw",))
    return Result("localization", len(produced), diffs, missing, 0, counters.snapshot())


def resim_control(path: Path, cfg: Config, sink: McapSink | None) -> Result:
    ns = cfg.robot.namespace
    keys = {t: topics.robot_key(ns, t) for t in (topics.ODOM, topics.TRAJECTORY, topics.PLANNED_GOAL,
                                                  topics.CONTROL_STATUS, topics.CMD_VEL, topics.WHEEL_CMD)}
    log_msgs = mcap_log.read_decoded(path, keys.values())

    def by_stamp(topic: topics.Topic) -> dict[str, Any]:
        return {str(msgs.to_nanoseconds(m.header.stamp)): m for m in log_msgs[keys[topic]]}

    odom = {stamp: PlanarOdometry.from_msg(m) for stamp, m in by_stamp(topics.ODOM).items()}
    goals = by_stamp(topics.PLANNED_GOAL)
    trajectories: dict[str, Any] = {}
    for m in log_msgs[keys[topics.TRAJECTORY]]:
        with contextlib.suppress(ValueError):  # control refused it too: no tick names it
            trajectories[str(msgs.to_nanoseconds(m.header.stamp))] = planned_from(m)
    statuses = log_msgs[keys[topics.CONTROL_STATUS]]
    if statuses and "odom_stamp" not in msgs.diagnostic_values(statuses[0].status[0]):
        raise ConfigError("this log's control/status does not name the inputs of each tick (odom_stamp, ...): "
                          "it was recorded before resim support; record a new run")
    if statuses and "reference_stamp" in msgs.diagnostic_values(statuses[0].status[0]):
        raise ConfigError("this log's control followed a planning/reference stream, not the whole trajectory it "
                          "samples now: its ticks cannot be re-run; record a new run")
    counters = Counter()
    core = ControlCore(cfg, counters)
    missing = mismatched = 0
    placeholder = next(iter(odom.values()), None)  # stands for "a message that was there, but stale"
    pairs: list[tuple[tuple[float, ...], tuple[float, ...]]] = []
    recorded = list(zip(log_msgs[keys[topics.CMD_VEL]], log_msgs[keys[topics.WHEEL_CMD]], strict=False))
    for i, status in enumerate(statuses):
        values = msgs.diagnostic_values(status.status[0])
        state = values.get("state", "")
        lookups: list[tuple[str, dict[str, Any]]] = [("odom_stamp", odom), ("trajectory_stamp", trajectories),
                                                     ("goal_stamp", goals)]
        found: dict[str, Any] = {}
        for name, table in lookups:
            key = values.get(name, "")
            found[name] = table.get(key) if key else None
            if key and found[name] is None:
                missing += 1
        odom_msg = found["odom_stamp"] if values.get("odom_stamp") else (
            placeholder if state == "stale_odometry" else None)
        tick = Tick(msgs.to_seconds(status.header.stamp), odom_msg, bool(values.get("odom_stamp")),
                    found["trajectory_stamp"], found["goal_stamp"])
        out = core.step(tick)
        cmd_cdr, wheels_cdr, _status, _reference = core.messages(out)
        cmd, wheels = msgs.decode(cmd_cdr, msgs.TWIST_STAMPED), msgs.decode(wheels_cdr, msgs.JOINT_STATE)
        mismatched += out.state != state
        if sink is not None:
            stamp = msgs.to_nanoseconds(cmd.header.stamp)
            sink.write(keys[topics.CMD_VEL], msgs.TWIST_STAMPED, cmd_cdr, stamp, stamp)
            sink.write(keys[topics.WHEEL_CMD], msgs.JOINT_STATE, wheels_cdr, stamp, stamp)
        if i >= len(recorded):
            missing += 1
            continue
        rec_cmd, rec_wheels = recorded[i]
        pairs.append(((rec_cmd.twist.linear.x, rec_cmd.twist.angular.z, *rec_wheels.velocity),
                      (cmd.twist.linear.x, cmd.twist.angular.z, *wheels.velocity)))
    diffs = field_diffs(pairs, ("v", "omega", "left", "right"))
    return Result("control", len(statuses), diffs, missing, mismatched, counters.snapshot())


RESIMS: dict[str, Callable[[Path, Config, McapSink | None], Result]] = {
    "localization": resim_localization, "control": resim_control}


def print_result(r: Result) -> None:
    print(f"resim of {r.component}: {r.outputs} outputs")
    print(f"  {'field':<8} {'compared':>9} {'max |diff|':>12} {'rms':>12}")
    for d in r.diffs:
        print(f"  {d.field:<8} {d.compared:>9} {d.max_abs:>12.3e} {d.rms:>12.3e}")
    print(f"  unpaired outputs or inputs missing from the log: {r.missing}; state mismatches: {r.state_mismatches}")
    print("  identical to the recorded outputs" if r.identical else "  DIFFERS from the recorded outputs")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trundle resim", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    parser.add_argument("file", type=Path, help="the MCAP log to re-simulate")
    parser.add_argument("--component", required=True, choices=COMPONENTS)
    parser.add_argument("--out", type=Path, help="MCAP file for the new outputs (default: FILE.resim-COMPONENT.mcap)")
    parser.add_argument("--check", action="store_true", help="exit 1 unless the outputs are identical")
    args = parser.parse_args(argv)
    setup_logging(args.log_level, "resim")
    out = args.out or args.file.with_suffix(f".resim-{args.component}.mcap")
    try:
        cfg = recorded_config(mcap_log.read_metadata(args.file), args.component, args)
        sink = McapSink(out, {"trundle": {"resim_of": str(args.file), "component": args.component},
                              f"config/{args.component}": {"config": cfg.to_json()}})
        try:
            result = RESIMS[args.component](args.file, cfg, sink)
        finally:
            sink.close()
    except (OSError, McapError, ConfigError, ValueError) as exc:
        log.error("%s: %s", args.file, exc)
        return 2
    print_result(result)
    print(f"new outputs in {out}")
    return 1 if args.check and not result.identical else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
