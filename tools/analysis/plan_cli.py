"""`trundle plan`: plan one path offline and print it (length, duration, word for Reeds-Shepp, peak v and w).

Runs the same core as the planning process (stack.core.planners), with the robot's limits from the config unless
--vmax, --wmax, --wheel-max say otherwise. --png draws the path with the robot's heading along it, and v(t), w(t).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D
from stack.core.planners import PLANNERS, Limits, plan
from tools.analysis.figures import plot_plan
from trundle.component import add_common_args, parse_config

log = logging.getLogger("plan")


def pose_arg(text: str) -> Pose2D:
    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,theta in m, m, rad, got '{text}'") from None
    return Pose2D(x, y, theta)


def param_arg(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got '{text}'")
    key, value = text.split("=", 1)
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value  # a bare string such as transform=11.23 or inputs=sinusoidal


def epilog() -> str:
    lines = ["planners and their parameters (defaults):"]
    for p in PLANNERS.values():
        params = ", ".join(f"{k}={v!r}" for k, v in p.defaults.items()) or "none"
        lines.append(f"  {p.name:<14} {p.description}; {params}")
    lines += ["", "examples:",
              "  trundle plan --planner reeds_shepp --from 0,0,0 --to 1,1,3.14",
              "  trundle plan --planner cubic --to 0,1,0 --param k_i=10 --png parallel.png",
              "  trundle plan --planner optimal_cubic --to 3,1,0 --param objective=max_min_clearance "
              "--param 'obstacles=[{\"circle\": [1.5, 0.5, 0.3]}]'"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trundle plan", description=__doc__, epilog=epilog(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    parser.add_argument("--planner", default=None, choices=sorted(PLANNERS), help="default: planning.planner")
    parser.add_argument("--from", dest="start", type=pose_arg, default=Pose2D(0.0, 0.0, 0.0), metavar="X,Y,THETA",
                        help="start pose [m, m, rad] (default 0,0,0)")
    parser.add_argument("--to", dest="goal", type=pose_arg, required=True, metavar="X,Y,THETA", help="goal pose")
    parser.add_argument("--vmax", type=float, help="|v| bound [m/s] (default planning.headroom x "
                                                   "robot.max_linear_speed, as the planning process plans)")
    parser.add_argument("--wmax", type=float, help="|w| bound [rad/s] (default planning.headroom x "
                                                   "robot.max_angular_speed)")
    parser.add_argument("--wheel-max", type=float, help="wheel speed bound [rad/s] (default planning.headroom x "
                                                        "robot.max_wheel_speed; 0 to ignore the wheels)")
    parser.add_argument("--param", type=param_arg, action="append", default=[], metavar="NAME=VALUE",
                        help="planner parameter (repeatable); values are JSON or bare strings")
    parser.add_argument("--png", metavar="FILE", help="write the path with headings and v(t), w(t)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args, cfg = parse_config(parser, argv, "plan")
    if cfg is None:
        return 2
    robot = cfg.robot
    name = args.planner or cfg.planning.planner
    params = dict(cfg.planning.params.get(name, {}))
    params.update(dict(args.param))
    h = cfg.planning.headroom
    wheel_max = h * robot.max_wheel_speed if args.wheel_max is None else args.wheel_max
    limits = Limits(args.vmax or h * robot.max_linear_speed, args.wmax or h * robot.max_angular_speed,
                    wheel_max if wheel_max > 0 else None,
                    DiffDrive(robot.wheel_radius, robot.wheel_separation) if wheel_max > 0 else None)
    try:
        result = plan(name, args.start, args.goal, params, limits, cfg.planning.dt)
    except PlanningError as exc:
        print(f"trundle plan: cannot plan with {name}: {exc}", file=sys.stderr)
        return 1
    summary = result.summary()
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        print(f"planner    {name}  ({PLANNERS[name].description})")
        print(f"from       x={args.start.x:.3f} m  y={args.start.y:.3f} m  theta={args.start.theta:.4f} rad")
        print(f"to         x={args.goal.x:.3f} m  y={args.goal.y:.3f} m  theta={args.goal.theta:.4f} rad")
        print(f"length     {summary['length_m']:.4f} m")
        print(f"duration   {summary['duration_s']:.4f} s")
        print(f"peak |v|   {summary['peak_v_m_s']:.4f} m/s  (bound {limits.v_max:g})")
        print(f"peak |w|   {summary['peak_w_rad_s']:.4f} rad/s  (bound {limits.w_max:g})")
        for key, value in summary.items():
            if key not in ("planner", "length_m", "duration_s", "peak_v_m_s", "peak_w_rad_s"):
                print(f"{key:<10} {value}")
    if args.png:
        title = f"{name}: {summary['length_m']:.2f} m, {summary['duration_s']:.2f} s"
        if "word" in summary:
            title += f", {summary['word']}"
        print(f"wrote {plot_plan(result.trajectory, args.png, title)}")
    return 0
