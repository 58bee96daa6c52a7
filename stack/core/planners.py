"""Planner registry: every planner of section 11.5 by name, one request shape, one plan shape.

cubic, chained, parameterized, optimal_cubic, reeds_shepp: a path q(s) (11.41)(11.42), timed by the timing law
(11.53)-(11.55) with the wheel bound through (11.14) (Reeds-Shepp only when the wheel bound is the tighter).
Derivation: docs/planning.md#planners
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stack.core.cartesian_polynomial import plan_cubic
from stack.core.chained_planner import plan_chained
from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D
from stack.core.parameterized_inputs import parameterized_path
from stack.core.path_optimisation import Circle, Obstacle, Polygon, optimise_cubic
from stack.core.reeds_shepp import shortest_path_for_unicycle
from stack.core.timing_law import plan_trajectory, uniform_scaling
from stack.core.trajectory import GeometricPath, Trajectory

SAMPLES = 201  # geometric samples per path

MAX_REACH = 1000.0  # [m] from start to goal at most: an absurd goal (1e7 m) is refused, not sampled


@dataclass(frozen=True)
class Limits:
    """Velocity bounds (11.53) and, optionally, the wheel-speed bound mapped through (11.14)."""

    v_max: float  # [m/s]
    w_max: float  # [rad/s]
    wheel_max: float | None = None  # [rad/s at the wheel]
    drive: DiffDrive | None = None


@dataclass(frozen=True)
class Plan:
    planner: str
    start: Pose2D
    goal: Pose2D
    path: GeometricPath
    trajectory: Trajectory
    info: dict[str, Any] = field(default_factory=dict)  # planner specifics: word, k_i, k_f, tight bound, ...

    @property
    def length(self) -> float:
        return self.path.length()

    @property
    def duration(self) -> float:
        return self.trajectory.duration

    def summary(self) -> dict[str, Any]:
        v_peak, w_peak = self.trajectory.peak_speeds()
        return {"planner": self.planner, "length_m": self.length, "duration_s": self.duration,
                "peak_v_m_s": v_peak, "peak_w_rad_s": w_peak, **self.info}


PlannerFn = Callable[[Pose2D, Pose2D, dict[str, Any], Limits, float], Plan]


@dataclass(frozen=True)
class Planner:
    name: str
    description: str
    defaults: dict[str, Any]
    plan: PlannerFn


def _timed(name: str, start: Pose2D, goal: Pose2D, path: GeometricPath, info: dict[str, Any], limits: Limits) -> Plan:
    """Arc-length timing law and uniform scaling (11.53)-(11.55) of a geometric path."""
    timed = plan_trajectory(path, limits.v_max, limits.w_max, wheel_max=limits.wheel_max, drive=limits.drive)
    return Plan(name, start, goal, path, timed.trajectory, {**info, "tight_bound": timed.tight})


def _cubic(start: Pose2D, goal: Pose2D, p: dict[str, Any], limits: Limits, _dt: float) -> Plan:
    k_f = p["k_f"] if p["k_f"] is not None else p["k_i"]
    path = plan_cubic(start, goal, p["k_i"], k_f).geometric(SAMPLES)
    return _timed("cubic", start, goal, path, {"k_i": p["k_i"], "k_f": k_f}, limits)


def _chained(start: Pose2D, goal: Pose2D, p: dict[str, Any], limits: Limits, _dt: float) -> Plan:
    path = plan_chained(start, goal, transform=p["transform"], singular=p["singular"]).geometric(SAMPLES)
    return _timed("chained", start, goal, path, {"transform": p["transform"], "singular": p["singular"]}, limits)


def _parameterized(start: Pose2D, goal: Pose2D, p: dict[str, Any], limits: Limits, _dt: float) -> Plan:
    path = parameterized_path(start, goal, transform=p["transform"], input_class=p["inputs"], samples=SAMPLES)
    return _timed("parameterized", start, goal, path, {"transform": p["transform"], "inputs": p["inputs"]}, limits)


def obstacles_from(spec: Sequence[Mapping[str, Any]]) -> list[Obstacle]:
    """Obstacles from config: {circle = [cx, cy, r]} or {polygon = [[x, y], ...]} [m]."""
    out: list[Obstacle] = []
    for item in spec:
        if "circle" in item:
            cx, cy, r = (float(v) for v in item["circle"])
            out.append(Circle(cx, cy, r))
        elif "polygon" in item:
            out.append(Polygon(tuple((float(x), float(y)) for x, y in item["polygon"])))
        else:
            raise PlanningError(f"obstacle {dict(item)} is neither {{circle = [cx, cy, r]}} "
                                "nor {polygon = [[x, y], ...]}")
    return out


def _optimal_cubic(start: Pose2D, goal: Pose2D, p: dict[str, Any], limits: Limits, _dt: float) -> Plan:
    result = optimise_cubic(start, goal, obstacles_from(p["obstacles"]), objective=p["objective"],
                            backward=bool(p["backward"]), robot_radius=float(p["robot_radius"]))
    info = {"k_i": result.k_i, "k_f": result.k_f, "objective": p["objective"], "objective_value": result.value,
            "clearance_m": result.clearance, "max_curvature_1_m": result.max_curvature}
    return _timed("optimal_cubic", start, goal, result.path, info, limits)


PLANNERS: dict[str, Planner] = {
    p.name: p for p in (
        Planner("cubic", "cubic Cartesian polynomials (section 11.5.3)", {"k_i": 3.0, "k_f": None}, _cubic),
        Planner("chained", "cubic polynomials in the chained form (section 11.5.3)",
                {"transform": "11.52", "singular": "via_point"}, _chained),
        Planner("parameterized", "parameterized inputs (11.48)-(11.51)",
                {"transform": "11.52", "inputs": "polynomial"}, _parameterized),
        Planner("optimal_cubic", "cubic Cartesian path with k_i, k_f optimised (section 11.5.5)",
                {"objective": "min_max_curvature", "obstacles": [], "backward": False, "robot_radius": 0.0},
                _optimal_cubic),
        Planner("reeds_shepp", "minimum time, Reeds-Shepp paths of radius v_max / w_max (section 11.5.5)", {},
                lambda start, goal, _p, limits, dt: _reeds_shepp(start, goal, limits, dt)),
    )
}


def resolve_params(planner: Planner, params: Mapping[str, Any]) -> dict[str, Any]:
    """Defaults overridden by `params`, each coerced to its default's type; unknown names are refused."""
    unknown = sorted(set(params) - set(planner.defaults))
    if unknown:
        known = ", ".join(sorted(planner.defaults)) or "none"
        raise PlanningError(f"planner '{planner.name}' has no parameter {', '.join(unknown)} (known: {known})")
    out = dict(planner.defaults)
    for key, value in params.items():
        default = planner.defaults[key]
        if isinstance(default, bool):
            out[key] = value if isinstance(value, bool) else str(value).lower() in ("1", "true", "yes")
        elif isinstance(default, float) or (default is None and key.startswith("k")):
            try:
                out[key] = float(value)
            except (TypeError, ValueError):
                raise PlanningError(f"parameter {key} of '{planner.name}' must be a number, got {value!r}") from None
            if not math.isfinite(out[key]):
                raise PlanningError(f"parameter {key} of '{planner.name}' must be finite, got {value!r}")
        elif isinstance(default, str):
            out[key] = str(value)
        else:
            out[key] = value
    return out


def plan(name: str, start: Pose2D, goal: Pose2D, params: Mapping[str, Any], limits: Limits,
         dt: float = 0.01) -> Plan:
    """Plan with planner `name`; raises PlanningError (with a reason) for any request that cannot be met."""
    planner = PLANNERS.get(name)
    if planner is None:
        raise PlanningError(f"unknown planner '{name}'; choose one of {', '.join(PLANNERS)}")
    p = resolve_params(planner, params)
    for label, pose in (("start", start), ("goal", goal)):
        if not all(math.isfinite(v) for v in pose):
            raise PlanningError(f"{label} pose has non-finite values {tuple(pose)}")
    distance = math.hypot(goal.x - start.x, goal.y - start.y)
    if distance > MAX_REACH:
        raise PlanningError(f"the goal is {distance:.4g} m away; one plan reaches at most {MAX_REACH:g} m "
                            "(give a nearer goal, or a sequence of them)")
    return planner.plan(start, goal, p, limits, dt)


def _reeds_shepp(start: Pose2D, goal: Pose2D, limits: Limits, dt: float) -> Plan:
    try:
        rs = shortest_path_for_unicycle(start, goal, limits.v_max, limits.w_max)
        traj = rs.trajectory(limits.v_max, limits.w_max, dt)
    except ValueError as exc:
        raise PlanningError(str(exc)) from None
    info: dict[str, Any] = {"word": rs.word, "group": rs.group,
                            "segment_durations_s": [round(d, 6) for d in rs.durations(limits.v_max, limits.w_max)]}
    # as a geometric path parameterised by time at full speed (s = t)
    path = GeometricPath(traj.t.copy(), traj.x, traj.y, traj.theta, traj.v, traj.w)
    if limits.wheel_max is not None and limits.drive is not None:
        r, half_d = limits.drive.wheel_radius, limits.drive.wheel_separation / 2
        wheel_peak = float(np.max((np.abs(traj.v) + np.abs(traj.w) * half_d) / r))
        if wheel_peak > limits.wheel_max:
            # the same word, slowed down uniformly until the wheels are within bounds
            timed = uniform_scaling(path, limits.v_max, limits.w_max, wheel_max=limits.wheel_max, drive=limits.drive)
            stretch = timed.duration / traj.duration
            traj = timed.trajectory
            info["segment_durations_s"] = [round(d * stretch, 6) for d in rs.durations(limits.v_max, limits.w_max)]
            info["tight_bound"] = timed.tight
    return Plan("reeds_shepp", start, goal, path, traj, info)
