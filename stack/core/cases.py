"""The chapter's simulation cases (spec notes, "The chapter's simulation cases"), one `Case` each, and their verdicts.

`simulate_case` runs a case in pure simulation, `evaluate` turns any run into a `CaseRun` and its metrics. Planning
cases use the default robot's bounds, control cases (Figs. 11.14-11.20) the looser ones of the "chapter robot".
Derivation: docs/control.md#cases
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from stack.core import reference as refs
from stack.core.controllers import CONTROLLERS, Controller, Tolerances, make_controller
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from stack.core.io_linearization import point_b
from stack.core.planners import Limits, Plan, plan
from stack.core.reference import Reference, RefSample
from stack.core.simulate import simulate
from stack.core.speed_limiter import SpeedLimits, limit

Array = NDArray[np.float64]

CONVERGED = 0.05  # [m] "time to converge within 5 cm" of the table
DEFAULT_DRIVE = DiffDrive(0.05, 0.30)  # the default robot's r and d (trundle.config.RobotConfig)
ROBOT_LIMITS = SpeedLimits(0.5, 2.0, 10.0)  # the default robot's bounds [m/s, rad/s, rad/s at the wheel]
CHAPTER_LIMITS = SpeedLimits(2.0, 8.0, 50.0)  # the chapter's control cases, see docs/control.md#cases
PLAN_HEADROOM = 0.9  # planning cases plan at this fraction of their bounds (the planning process's default headroom)
REGULATION_TOLERANCE = Tolerances(1e-3, math.radians(0.1))  # arrival inside the figures' 1 cm / 1 degree verdicts
TRACK_SETTLE = 20.0  # [s] circle and eight: below 1 cm from then on (issue's bound; the chapter shows convergence)
IO_TRANSIENT = 3.0  # [s] square: B's error decays as exp(-2 t), from ~1.1 m to under 3 mm by then


@dataclass(frozen=True)
class Case:
    name: str  # `trundle run --scenario NAME`
    figure: str  # the chapter's figure, "11.15"
    title: str
    start: Pose2D
    controller: str  # a name of stack.core.controllers.CONTROLLERS
    gains: dict[str, float]
    limits: SpeedLimits
    duration: float | None = None  # [s]; None: the planned trajectory's duration plus `settle`
    reference: Callable[[], Reference] | None = None  # built-in shape (tracking cases)
    reference_name: str = ""  # its name and parameters, for the table
    goal: Pose2D | None = None  # planning and regulation cases
    planner: str = ""  # planning cases: a name of stack.core.planners.PLANNERS
    planner_params: dict[str, Any] = field(default_factory=dict)
    settle: float = 2.0  # [s] after a planned trajectory ends
    note: str = ""

    @property
    def kind(self) -> str:
        """'plan' (track a planner's output), 'track' (a built-in shape) or 'regulate' (a goal, no trajectory)."""
        if self.planner:
            return "plan"
        return "track" if self.reference is not None else "regulate"

    def plan(self, drive: DiffDrive = DEFAULT_DRIVE) -> Plan:
        if not self.planner or self.goal is None:
            raise ValueError(f"case {self.name} is not a planning case")
        h = PLAN_HEADROOM
        lim = Limits(h * self.limits.v_max, h * self.limits.omega_max, h * self.limits.wheel_max, drive)
        return plan(self.planner, self.start, self.goal, self.planner_params, lim)

    def build_reference(self, drive: DiffDrive = DEFAULT_DRIVE) -> Reference | None:
        """The reference the controller tracks (None for regulation): the built-in shape or the planned trajectory."""
        if self.reference is not None:
            return self.reference()
        if self.planner:
            return refs.from_trajectory(self.plan(drive).trajectory)
        return None

    def run_duration(self, drive: DiffDrive = DEFAULT_DRIVE) -> float:
        if self.duration is not None:
            return self.duration
        return self.plan(drive).duration + self.settle

    def make_controller(self) -> Controller:
        return make_controller(self.controller, self.gains, REGULATION_TOLERANCE)


def _eight_start(along: float) -> Pose2D:
    p = refs.eight().sample(0.0).pose
    return Pose2D(p.x + along * math.cos(p.theta), p.y + along * math.sin(p.theta), p.theta)


NONLINEAR = {"zeta": 0.7, "a": 1.0, "k2": 1.0}  # Fig. 11.15's gains, also used to track the planners' output
SQUARE_SPEED = 1.0  # [m/s]: the chapter gives none; the circle's v_d
ORIGIN = Pose2D(0.0, 0.0, 0.0)
# Fig. 11.12, group V: the end of L+ R- L- R+ with arcs (0.4, 1.2, 1.2, 0.5) rad at radius 1 m, rounded to 1 mm
GROUP_V_GOAL = Pose2D(-0.342, -1.748, -0.1)


def _planning_case(name: str, figure: str, title: str, start: Pose2D, goal: Pose2D, planner: str,
                   params: dict[str, Any], limits: SpeedLimits = ROBOT_LIMITS) -> Case:
    return Case(name, figure, title, start, "nonlinear", NONLINEAR, limits, goal=goal, planner=planner,
                planner_params=params)


CASES: dict[str, Case] = {c.name: c for c in (
    _planning_case("parking_bay_k5", "11.5", "cubic, forward into a bay, k = 5", ORIGIN,
                   Pose2D(2.0, 2.0, math.pi / 2), "cubic", {"k_i": 5.0}),
    _planning_case("parking_behind_k5", "11.5", "cubic, into a bay behind on the left, k = 5", ORIGIN,
                   Pose2D(-1.0, 2.0, math.pi / 2), "cubic", {"k_i": 5.0}),
    _planning_case("parallel_k10", "11.6", "cubic, parallel parking, k = 10", ORIGIN, Pose2D(0.0, 1.0, 0.0),
                   "cubic", {"k_i": 10.0}),
    _planning_case("parallel_k20", "11.6", "cubic, parallel parking, k = 20", ORIGIN, Pose2D(0.0, 1.0, 0.0),
                   "cubic", {"k_i": 20.0}),
    _planning_case("reorient_k10", "11.7", "cubic, pure reorientation, k = 10", Pose2D(5.0, 0.0, 0.0),
                   Pose2D(5.0, 0.0, math.pi / 2), "cubic", {"k_i": 10.0}),
    _planning_case("reorient_k20", "11.7", "cubic, pure reorientation, k = 20", Pose2D(5.0, 0.0, 0.0),
                   Pose2D(5.0, 0.0, math.pi / 2), "cubic", {"k_i": 20.0}),
    _planning_case("chained_bay", "11.8", "chained form (11.52), forward into a bay", ORIGIN,
                   Pose2D(2.0, 2.0, math.pi / 2), "chained", {"transform": "11.52"}),
    _planning_case("chained_behind", "11.8", "chained form (11.52), into a bay behind (one cusp)", ORIGIN,
                   Pose2D(-1.0, 2.0, math.pi / 2), "chained", {"transform": "11.52"}),
    _planning_case("chained_parallel_via", "11.9", "chained form, parallel parking through a via point", ORIGIN,
                   Pose2D(0.0, 1.0, 0.0), "chained", {"transform": "11.52", "singular": "via_point"}),
    _planning_case("chained_parallel_turn", "11.9", "chained form, parallel parking with theta_f + 2 pi", ORIGIN,
                   Pose2D(0.0, 1.0, 0.0), "chained", {"transform": "11.52", "singular": "full_turn"}),
    _planning_case("chained_reorient_11_23", "11.10", "chained form (11.23), reorientation moves the robot",
                   Pose2D(5.0, 0.0, 0.0), Pose2D(5.0, 0.0, math.pi / 2), "chained", {"transform": "11.23"}),
    _planning_case("chained_reorient_11_52", "11.10", "chained form (11.52), reorientation on the spot",
                   Pose2D(5.0, 0.0, 0.0), Pose2D(5.0, 0.0, math.pi / 2), "chained", {"transform": "11.52"}),
    _planning_case("reeds_shepp_ix", "11.12", "Reeds-Shepp, group IX (three arcs, no cusp)", ORIGIN,
                   Pose2D(4.0, 3.0, 1.2), "reeds_shepp", {}, SpeedLimits(0.5, 0.5, 10.0)),
    _planning_case("reeds_shepp_v", "11.12", "Reeds-Shepp, group V (four arcs, two cusps)", ORIGIN, GROUP_V_GOAL,
                   "reeds_shepp", {}, SpeedLimits(0.5, 0.5, 10.0)),
    Case("circle", "11.14", "circle R = 3 m, approximate linearization (11.66)(11.67)", Pose2D(2.0, -1.0, 0.0),
         "approx_linearization", {"zeta": 0.7, "a": 1.0}, CHAPTER_LIMITS, duration=30.0,
         reference=refs.circle, reference_name="circle R=3 m, w_d=1/3 rad/s",
         note="start 1.41 m off the reference point, heading pi/2 off"),
    Case("eight", "11.15", "figure of eight, nonlinear control (11.71)(11.72)", _eight_start(-1.0),
         "nonlinear", NONLINEAR, CHAPTER_LIMITS, duration=2 * math.pi * 15.0,
         reference=refs.eight, reference_name="eight R1=R2=3 m, w_d=1/15 rad/s",
         note="start 1 m behind the reference point on its tangent; one whole eight"),
    Case("square_b075", "11.16", "square, input/output linearization, b = 0.75 m", Pose2D(-0.5, -1.0, 0.0),
         "io_linearization", {"b": 0.75, "k1": 2.0, "k2": 2.0}, CHAPTER_LIMITS, duration=32.0,
         reference=lambda: refs.square(SQUARE_SPEED), reference_name="square 4 m at 1 m/s (point B)",
         note="B's reference: the square from (0, 0) along +x, counter-clockwise; two laps"),
    Case("square_b02", "11.17", "square, input/output linearization, b = 0.2 m", Pose2D(-0.5, -1.0, 0.0),
         "io_linearization", {"b": 0.2, "k1": 2.0, "k2": 2.0}, CHAPTER_LIMITS, duration=32.0,
         reference=lambda: refs.square(SQUARE_SPEED), reference_name="square 4 m at 1 m/s (point B)",
         note="B's reference: the square from (0, 0) along +x, counter-clockwise; two laps"),
    Case("cartesian_ahead", "11.19", "Cartesian regulation (11.78)(11.79), goal ahead", Pose2D(-2.0, 1.5, 0.0),
         "cartesian", {"k1": 1.0, "k2": 3.0}, CHAPTER_LIMITS, duration=30.0, goal=ORIGIN),
    Case("cartesian_behind", "11.19", "Cartesian regulation (11.78)(11.79), goal behind", Pose2D(-2.0, -1.5, math.pi),
         "cartesian", {"k1": 1.0, "k2": 3.0}, CHAPTER_LIMITS, duration=30.0, goal=ORIGIN),
    Case("parking_ahead", "11.20", "posture regulation (11.81)(11.82), goal ahead", Pose2D(-2.0, 1.5, 0.0),
         "posture", {"k1": 1.0, "k2": 2.5, "k3": 3.0}, CHAPTER_LIMITS, duration=30.0, goal=ORIGIN),
    Case("parking_behind", "11.20", "posture regulation (11.81)(11.82), goal behind", Pose2D(-2.0, -1.5, math.pi),
         "posture", {"k1": 1.0, "k2": 2.5, "k3": 3.0}, CHAPTER_LIMITS, duration=30.0, goal=ORIGIN),
)}

assert all(c.controller in CONTROLLERS for c in CASES.values())


class Metrics(NamedTuple):
    final_error: float  # [m]
    peak_error: float  # [m]
    time_to_5cm: float  # [s] after which the error stays below CONVERGED (inf if it ends above)
    peak_v: float  # [m/s]
    peak_w: float  # [rad/s]
    final_heading_error: float  # [rad]


@dataclass(frozen=True)
class CaseRun:
    """One run of a case, sampled: time from the start of the case, pose, commanded inputs, reference and error."""

    case: Case
    t: Array  # [s]
    x: Array
    y: Array
    theta: Array
    v: Array  # commanded [m/s]
    w: Array  # commanded [rad/s]
    ref_x: Array  # the reference point (point B's for io_linearization, the goal for regulation)
    ref_y: Array
    error: Array  # [m], the controller's error norm (see stack.core.controllers)
    heading_error: Array  # [rad]

    @property
    def final(self) -> Pose2D:
        return Pose2D(float(self.x[-1]), float(self.y[-1]), wrap_angle(float(self.theta[-1])))

    def pose_at(self, t: float) -> Pose2D:
        th = np.unwrap(self.theta)
        return Pose2D(float(np.interp(t, self.t, self.x)), float(np.interp(t, self.t, self.y)),
                      wrap_angle(float(np.interp(t, self.t, th))))

    def verdict(self) -> tuple[bool, str]:
        """The chapter's claim for this kind of case, checked on this run: (holds, what was checked)."""
        case, m = self.case, self.metrics()
        if case.kind == "regulate":
            ok = m.final_error < 0.01 and (case.controller != "posture" or m.final_heading_error < math.radians(1))
            return ok, "ends < 1 cm" + (" and < 1 deg" if case.controller == "posture" else "") + " from the goal"
        if case.controller == "io_linearization":
            late = self.error[self.t >= IO_TRANSIENT]
            return bool(len(late) and late.max() < 0.05), f"point B within 5 cm after {IO_TRANSIENT:.0f} s"
        if case.kind == "track":
            late = self.error[self.t >= TRACK_SETTLE]
            return bool(len(late) and late.max() < 0.01), f"error < 1 cm from {TRACK_SETTLE:.0f} s on"
        assert case.goal is not None
        return self.final.distance_to(case.goal) < 0.01, "ends < 1 cm from the planned goal"

    def metrics(self) -> Metrics:
        above = np.nonzero(self.error >= CONVERGED)[0]
        if len(above) == 0:
            settle = 0.0
        elif above[-1] == len(self.error) - 1:
            settle = math.inf
        else:
            settle = float(self.t[above[-1] + 1])
        return Metrics(float(self.error[-1]), float(np.max(self.error)), settle, float(np.max(np.abs(self.v))),
                       float(np.max(np.abs(self.w))), float(self.heading_error[-1]))


def evaluate(case: Case, t: Array, x: Array, y: Array, theta: Array, v: Array, w: Array,
             drive: DiffDrive = DEFAULT_DRIVE) -> CaseRun:
    """A sampled run (pure simulation or ground truth of a recorded run) against the case's reference or goal."""
    t, x, y, theta = (np.asarray(a, dtype=np.float64) for a in (t, x, y, theta))
    ref = case.build_reference(drive)
    n = len(t)
    rx, ry, err, head = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    b = case.gains.get("b") if case.controller == "io_linearization" else None
    for i in range(n):
        pose = Pose2D(float(x[i]), float(y[i]), float(theta[i]))
        if ref is None:
            assert case.goal is not None
            rx[i], ry[i] = case.goal.x, case.goal.y
            err[i] = pose.distance_to(case.goal)
            head[i] = abs(wrap_angle(case.goal.theta - pose.theta)) if case.controller == "posture" else 0.0
            continue
        s = ref.sample(float(t[i]))
        px, py = point_b(pose, b) if b is not None else (pose.x, pose.y)
        rx[i], ry[i] = s.x_d, s.y_d
        err[i] = math.hypot(s.x_d - px, s.y_d - py)
        head[i] = 0.0 if b is not None else abs(wrap_angle(s.theta_d - pose.theta))
    return CaseRun(case, t, x, y, theta, np.asarray(v, dtype=np.float64), np.asarray(w, dtype=np.float64),
                   rx, ry, err, head)


def simulate_case(case: Case, drive: DiffDrive = DEFAULT_DRIVE, control_dt: float = 0.02,
                  dt: float = 0.001) -> CaseRun:
    """The case in pure simulation: the controller, saturated like on the robot, on the exact unicycle (11.13)."""
    controller = case.make_controller()
    ref = case.build_reference(drive)

    def law(t: float, pose: Pose2D) -> Twist2D:
        sample: RefSample | None = ref.sample(t) if ref is not None else None
        twist = controller.update(pose, sample, case.goal).twist
        return limit(twist, drive, case.limits)[0]

    sim = simulate(law, case.start, case.run_duration(drive), control_dt, dt)
    return evaluate(case, sim.t, sim.x, sim.y, sim.theta, sim.v, sim.w, drive)
