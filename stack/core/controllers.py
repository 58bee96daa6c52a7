"""The controllers of section 11.6 behind one interface, chosen by name with gains from the config.

`update(pose, reference, goal) -> Command` for approx_linearization, nonlinear, io_linearization (tracking), cartesian
and posture (regulation), with the figures' gains by default; the control process and the pure simulation share it.
Derivation: docs/control.md#controllers
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from stack.core.cartesian_regulation import CartesianGains, CartesianRegulator
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from stack.core.io_linearization import IOLinearizationController, IOLinearizationGains, PointReference, point_b
from stack.core.posture_regulation import PostureGains, PostureRegulator
from stack.core.reference import RefSample
from stack.core.tracking import ApproximateLinearization, LinearizationGains, NonlinearGains, NonlinearTracking


class ControllerError(PlanningError):
    """A controller name, gain or input that cannot be used; the message says which and what to do."""


class Command(NamedTuple):
    twist: Twist2D  # before saturation (stack.core.speed_limiter keeps the curvature)
    error: float  # the error norm the controller acts on [m], see docs/control.md#controllers
    heading_error: float  # |theta_d - theta| or |theta_goal - theta| [rad]; 0 where the law ignores heading
    arrived: bool  # regulators: inside tolerance; tracking controllers: always False


class Controller(Protocol):
    needs: str  # "reference" or "goal"

    def update(self, pose: Pose2D, reference: RefSample | None, goal: Pose2D | None) -> Command: ...

    def reset(self) -> None: ...


def _need(value: Any, what: str, name: str) -> Any:
    if value is None:
        raise ControllerError(f"controller '{name}' needs a {what}")
    return value


def _cartesian_error(pose: Pose2D, ref: RefSample) -> tuple[float, float]:
    return math.hypot(ref.x_d - pose.x, ref.y_d - pose.y), abs(wrap_angle(ref.theta_d - pose.theta))


@dataclass
class _Tracking:
    """Approximate linearization or nonlinear tracking; (11.62)(11.63) with (11.66)(11.67) or (11.71)(11.72)."""

    law: ApproximateLinearization | NonlinearTracking
    name: str
    needs: str = "reference"

    def update(self, pose: Pose2D, reference: RefSample | None, goal: Pose2D | None) -> Command:
        ref = _need(reference, "reference sample", self.name)
        error, heading = _cartesian_error(pose, ref)
        return Command(self.law.control(0.0, pose, ref), error, heading, False)

    def reset(self) -> None:
        pass


@dataclass
class _IOLinearization:
    """(11.74)-(11.77): the reference is the trajectory of point B, its velocity the feedforward of (11.76)(11.77)."""

    law: IOLinearizationController
    needs: str = "reference"

    def update(self, pose: Pose2D, reference: RefSample | None, goal: Pose2D | None) -> Command:
        ref = _need(reference, "reference sample", "io_linearization")
        bx, by = point_b(pose, self.law.b)
        twist = self.law.control(pose, PointReference(ref.x_d, ref.y_d, ref.xdot_d, ref.ydot_d))
        return Command(twist, math.hypot(ref.x_d - bx, ref.y_d - by), 0.0, False)

    def reset(self) -> None:
        pass


@dataclass
class _Cartesian:
    """(11.78)(11.79) toward the goal position; arrived inside the position tolerance (with 2x hysteresis)."""

    law: CartesianRegulator
    tolerance: float
    needs: str = "goal"
    arrived: bool = field(default=False)

    def update(self, pose: Pose2D, reference: RefSample | None, goal: Pose2D | None) -> Command:
        target = _need(goal, "goal pose", "cartesian")
        rho = pose.distance_to(target)
        self.arrived = rho <= (2.0 if self.arrived else 1.0) * self.tolerance
        twist = Twist2D(0.0, 0.0) if self.arrived else self.law.control(pose, target)
        return Command(twist, rho, 0.0, self.arrived)

    def reset(self) -> None:
        self.arrived = False


@dataclass
class _Posture:
    """(11.80)-(11.82) toward the goal pose; arrival as in `PostureRegulator`."""

    law: PostureRegulator
    needs: str = "goal"

    def update(self, pose: Pose2D, reference: RefSample | None, goal: Pose2D | None) -> Command:
        target = _need(goal, "goal pose", "posture")
        out = self.law.update(pose, target)
        return Command(out.twist, out.error.rho, abs(wrap_angle(target.theta - pose.theta)), out.arrived)

    def reset(self) -> None:
        self.law.reset()


class Tolerances(NamedTuple):
    position: float  # [m]
    heading: float  # [rad]


Factory = Callable[[dict[str, float], Tolerances], Controller]


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    needs: str
    description: str
    defaults: dict[str, float]
    build: Factory


def _positive(name: str, params: Mapping[str, float], *keys: str) -> None:
    for key in keys:
        if not params[key] > 0.0:
            raise ControllerError(f"controller '{name}': {key} must be > 0, got {params[key]}")


def _approx(p: dict[str, float], _tol: Tolerances) -> Controller:
    _positive("approx_linearization", p, "zeta", "a", "v_bar")
    return _Tracking(ApproximateLinearization(LinearizationGains(zeta=p["zeta"], a=p["a"], v_bar=p["v_bar"])),
                     "approx_linearization")


def _nonlinear(p: dict[str, float], _tol: Tolerances) -> Controller:
    _positive("nonlinear", p, "zeta", "a", "k2")
    return _Tracking(NonlinearTracking(NonlinearGains(zeta=p["zeta"], a=p["a"], k2=p["k2"])), "nonlinear")


def _io(p: dict[str, float], _tol: Tolerances) -> Controller:
    _positive("io_linearization", p, "k1", "k2")
    if p["b"] == 0.0:
        raise ControllerError("controller 'io_linearization': b must be non-zero (T(theta) of (11.74) is singular)")
    return _IOLinearization(IOLinearizationController(p["b"], IOLinearizationGains(p["k1"], p["k2"])))


def _cartesian(p: dict[str, float], tol: Tolerances) -> Controller:
    _positive("cartesian", p, "k1", "k2")
    return _Cartesian(CartesianRegulator(CartesianGains(p["k1"], p["k2"])), tol.position)


def _posture(p: dict[str, float], tol: Tolerances) -> Controller:
    _positive("posture", p, "k1", "k2", "k3")
    return _Posture(PostureRegulator(PostureGains(p["k1"], p["k2"], p["k3"]), tol.position, tol.heading))


CONTROLLERS: dict[str, ControllerSpec] = {s.name: s for s in (
    ControllerSpec("approx_linearization", "reference", "tracking by approximate linearization (11.66)(11.67)(11.69)",
                   {"zeta": 0.7, "a": 1.0, "v_bar": 0.05}, _approx),
    ControllerSpec("nonlinear", "reference", "nonlinear tracking (11.71)(11.72)",
                   {"zeta": 0.7, "a": 1.0, "k2": 1.0}, _nonlinear),
    ControllerSpec("io_linearization", "reference", "input/output linearization on point B (11.74)-(11.77)",
                   {"b": 0.75, "k1": 2.0, "k2": 2.0}, _io),
    ControllerSpec("cartesian", "goal", "Cartesian regulation (11.78)(11.79)", {"k1": 1.0, "k2": 3.0}, _cartesian),
    ControllerSpec("posture", "goal", "posture regulation in polar coordinates (11.80)-(11.82)",
                   {"k1": 1.0, "k2": 2.5, "k3": 3.0}, _posture),
)}


DEFAULT_TOLERANCES = Tolerances(0.01, math.radians(1.0))


def make_controller(name: str, params: Mapping[str, Any] | None = None,
                    tolerances: Tolerances = DEFAULT_TOLERANCES) -> Controller:
    """The controller `name` with its defaults overridden by `params`; ControllerError for anything unusable."""
    spec = CONTROLLERS.get(name)
    if spec is None:
        raise ControllerError(f"unknown controller '{name}'; choose one of {', '.join(CONTROLLERS)}")
    params = dict(params or {})
    unknown = sorted(set(params) - set(spec.defaults))
    if unknown:
        raise ControllerError(f"controller '{name}' has no gain {', '.join(unknown)} "
                              f"(known: {', '.join(sorted(spec.defaults))})")
    values: dict[str, float] = dict(spec.defaults)
    for key, value in params.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ControllerError(f"controller '{name}': {key} must be a finite number, got {value!r}")
        values[key] = float(value)
    return spec.build(values, tolerances)
