"""Scenarios: the chapter's cases (`stack.core.cases`) run through the whole stack, and read back from the log.

`overrides` configures every process for a case, `reference_path` is what the launcher sends for a tracking case, and
`load_run` reads a run back, so a recorded closed loop is judged by the same code as the pure simulation.
Details: docs/tools.md#scenarios
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from stack.core.cases import PLAN_HEADROOM, REGULATION_TOLERANCE, Case, CaseRun, evaluate
from stack.core.diff_drive import DiffDrive
from tools.logs.log_cli import recover
from tools.logs.log_columns import Channel, join_channels, read_columns
from trundle import msgs, topics
from trundle.config import Config

REFERENCE_DT = 0.02  # [s] between the poses of a sent reference path (linear interpolation error ~ 1e-5 m)
CHAPTER_CURRENT_LIMIT = 20.0  # [A] for cases faster than the default robot: the chapter's figures assume no saturation
START_MARGIN = 1.0  # [s] of reference beyond the case's duration, so the run never outlives its reference


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, float) else repr(value)


def overrides(case: Case, cfg: Config) -> list[str]:
    """`section.key=value` overrides that set the stack up for `case` (applied after the user's own)."""
    start = _toml(list(case.start))
    out = [f"emulator.initial_pose={start}", f"localization.initial_pose={start}",
           f"control.controller={case.controller}",
           f"robot.max_linear_speed={case.limits.v_max!r}", f"robot.max_angular_speed={case.limits.omega_max!r}",
           f"robot.max_wheel_speed={case.limits.wheel_max!r}",
           f"planning.planner={case.planner or 'none'}", f"planning.headroom={PLAN_HEADROOM!r}"]
    out += [f"control.params.{case.controller}.{k}={_toml(v)}" for k, v in case.gains.items()]
    out += [f"planning.params.{case.planner}.{k}={_toml(v)}" for k, v in case.planner_params.items()]
    if case.goal is not None:
        out.append(f"scenario.goal={_toml(list(case.goal))}")
    if case.kind == "regulate":  # the pure simulation's arrival tolerance, far inside the figures' 1 cm / 1 degree
        out += [f"control.goal_tolerance={REGULATION_TOLERANCE.position!r}",
                f"control.heading_tolerance={REGULATION_TOLERANCE.heading!r}"]
    # the emulated drive must be able to reach the case's wheel speed bound (motor turns/s = wheel rad/s N / 2 pi)
    needed = case.limits.wheel_max * cfg.robot.gear_ratio / (2 * math.pi)
    if needed > cfg.emulator.vel_limit_turns_s:
        out.append(f"emulator.vel_limit_turns_s={math.ceil(1.25 * needed)!r}.0")
    if case.limits.wheel_max > cfg.robot.max_wheel_speed:
        out.append(f"emulator.current_limit={max(cfg.emulator.current_limit, CHAPTER_CURRENT_LIMIT)!r}")
    return out


def reference_path(case: Case, t: float, drive: DiffDrive, frame: str = "odom") -> Any:
    """The case's reference as a nav_msgs/Path, each pose stamped t + its time on the reference."""
    ref = case.build_reference(drive)
    if ref is None:
        raise ValueError(f"case {case.name} has no reference trajectory (it regulates to a goal)")
    n = math.ceil((case.run_duration(drive) + START_MARGIN) / REFERENCE_DT)
    times = [i * REFERENCE_DT for i in range(n + 1)]
    poses = [tuple(ref.sample(ti).pose) for ti in times]
    return msgs.path(t, frame, poses, offsets=times)  # type: ignore[arg-type]


def case_start_stamp(case: Case, path_stamp: float | None, goal_stamp: float | None) -> float | None:
    """t0 of a recorded case: the start of the served trajectory, or the goal's stamp for a regulation case."""
    return goal_stamp if case.kind == "regulate" else path_stamp


def read_run(paths: Sequence[Path], keys: Iterable[str]) -> dict[str, Channel]:
    """`read_columns` over a run's recordings in the order they were written (a restarted recorder starts
    run.1.mcap), joined per key. A file whose recorder was killed has no summary: it is read up to its last complete
    record, as `trundle log recover` would (into a temporary file)."""
    keys = list(keys)
    parts: dict[str, list[Channel]] = {}
    for path in paths:
        try:
            read = read_columns(path, keys)
        except Exception:  # unfinished (killed mid-write): what it holds up to its last complete record
            with tempfile.TemporaryDirectory() as tmp:
                recover(path, Path(tmp) / "recovered.mcap")
                read = read_columns(Path(tmp) / "recovered.mcap", keys)
        for key, channel in read.items():
            parts.setdefault(key, []).append(channel)
    return {key: join_channels(channels) for key, channels in parts.items()}


def load_run(mcap_paths: Path | Sequence[Path], case: Case, drive: DiffDrive,
             namespace: str = "robot") -> CaseRun | None:
    """The recorded closed loop of `case` from a log or a run's recordings in order (None if they hold no start or
    no ground truth after it)."""
    keys = {"truth": topics.sim_key(topics.GROUND_TRUTH, namespace), "cmd": topics.robot_key(namespace, topics.CMD_VEL),
            "path": topics.robot_key(namespace, topics.PLAN), "goal": topics.robot_key(namespace, topics.PLANNED_GOAL)}
    paths = [mcap_paths] if isinstance(mcap_paths, Path) else list(mcap_paths)
    log = {name: read.get(key) for read in [read_run(paths, keys.values())] for name, key in keys.items()}
    path_stamp = float(log["path"].stamp()[0]) if log["path"] is not None else None
    goal_stamp = float(log["goal"].stamp()[0]) if log["goal"] is not None else None
    t0 = case_start_stamp(case, path_stamp, goal_stamp)
    if t0 is None or log["truth"] is None:
        return None
    gt = log["truth"].columns
    yaw = msgs.yaw_from_xyzw(*(gt[f"pose.pose.orientation.{c}"] for c in "xyzw"))
    truth = np.column_stack([log["truth"].stamp(), gt["pose.pose.position.x"], gt["pose.pose.position.y"], yaw])
    truth = truth[(truth[:, 0] >= t0) & (truth[:, 0] <= t0 + case.run_duration(drive))]
    if len(truth) < 2:
        return None
    cmd = (np.column_stack([log["cmd"].stamp(), log["cmd"].columns["twist.linear.x"],
                            log["cmd"].columns["twist.angular.z"]]) if log["cmd"] is not None else np.zeros((0, 3)))
    t = truth[:, 0] - t0
    if len(cmd):
        # the command in force at each ground-truth sample (zero-order hold, like the firmware)
        idx = np.clip(np.searchsorted(cmd[:, 0] - t0, t, side="right") - 1, 0, len(cmd) - 1)
        v, w = cmd[idx, 1], cmd[idx, 2]
    else:
        v = w = np.zeros(len(t))
    return evaluate(case, t, truth[:, 1], truth[:, 2], np.unwrap(truth[:, 3]), v, w, drive)


def comparison(closed: CaseRun, pure: CaseRun) -> dict[str, float]:
    """How far the closed loop ended from the pure simulation, at the closed loop's last sample."""
    t_end = float(closed.t[-1])
    a, b = closed.final, pure.pose_at(t_end)
    heading = abs(math.remainder(a.theta - b.theta, 2 * math.pi))
    return {"t_end_s": t_end, "final_vs_pure_m": a.distance_to(b), "final_vs_pure_heading_rad": heading}
