"""Timing law on a geometric path (section 11.5.4): arc-length parameterisation and uniform time scaling.

(11.43)(11.44) with the uniform law (11.54)(11.55): the shortest duration within the bounds (11.53) and the wheel bound
through (11.14), after reparameterising by an arc length that also counts rotations on the spot.
Derivation: docs/planning.md#timing-law
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.trajectory import GeometricPath, Trajectory

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TimedPath:
    """A trajectory with its timing law: s(t_j) and ds/dt at every sample, so that v = v~(s) ds/dt (11.43)."""

    trajectory: Trajectory
    s: Array  # the path parameter at each trajectory sample (the input path's own s)
    s_dot: Array  # ds/dt at each sample (0 at samples passed at rest)
    duration: float  # T of (11.54), (11.55) [s]
    scale: float  # T per unit of the parameter scaled uniformly (sigma for plan_trajectory, s for uniform_scaling)
    tight: str  # the bound that is met with equality: "v", "w" or "wheel"
    ratios: tuple[float, float, float]  # peak |v| / v_max, |w| / w_max, wheel / wheel_max (nan without wheel bound)


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise PlanningError(f"{name} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0.0):
        raise PlanningError(f"{name} must be finite and positive, got {value!r}: no timing law can meet it")
    return float(value)


def _check_path(path: GeometricPath) -> None:
    arrays = (path.s, path.x, path.y, path.theta, path.v, path.w)
    if not np.isfinite(np.concatenate([np.ravel(a) for a in arrays])).all():
        raise PlanningError("the path has non-finite samples")
    if not (path.s[1:] > path.s[:-1]).all():
        raise PlanningError("the path parameter s must be strictly increasing")


def _wheel_bound(wheel_max: float | None, drive: DiffDrive | None) -> tuple[float, float, float] | None:
    """(wheel_max, r, d / 2), or None without a wheel-speed bound."""
    if wheel_max is None and drive is None:
        return None
    if wheel_max is None or drive is None:
        raise PlanningError("a wheel-speed bound needs both wheel_max and the drive geometry (11.14)")
    return (_positive("wheel_max", wheel_max), _positive("wheel radius", drive.wheel_radius),
            _positive("wheel separation", drive.wheel_separation) / 2.0)


#: Samples whose rate sqrt(v~^2 + rho^2 w~^2) is at most this fraction of the path's peak rate are passed at rest.
REST_TOL = 1e-12


def _rate(path: GeometricPath, rho: float) -> Array:
    rate = np.hypot(path.v, rho * path.w)
    return np.where(rate > REST_TOL * float(rate.max()), rate, 0.0)


def _arc_length(path: GeometricPath, rate: Array) -> Array:
    return np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * (path.s[1:] - path.s[:-1]))))


def arc_length(path: GeometricPath, rotation_radius: float) -> Array:
    """sigma(s_j): the configuration-space arc length int sqrt(v~^2 + rho^2 w~^2) ds (trapezoid), sigma(s_0) = 0."""
    return _arc_length(path, _rate(path, _positive("rotation_radius", rotation_radius)))


def _by_arc_length(path: GeometricPath, rho: float) -> tuple[GeometricPath, NDArray[np.bool_], Array]:
    rate = _rate(path, rho)
    sigma = _arc_length(path, rate)
    if not sigma[-1] > 0.0:
        raise PlanningError("the path neither moves nor turns: there is nothing to time")
    moving = rate > 0.0
    v = np.divide(path.v, rate, out=np.zeros_like(rate), where=moving)
    w = np.divide(path.w, rate, out=np.zeros_like(rate), where=moving)
    advance = sigma[1:] > sigma[:-1]
    if advance.all():  # the usual case: no sample to drop
        keep = np.ones(len(sigma), dtype=np.bool_)
        return GeometricPath(sigma, path.x.copy(), path.y.copy(), path.theta.copy(), v, w), keep, rate
    keep = np.concatenate(([True], advance))  # drop samples that do not advance (at rest in between)
    reparam = GeometricPath(sigma[keep], path.x[keep], path.y[keep], path.theta[keep], v[keep], w[keep])
    return reparam, keep, rate[keep]


def arc_length_path(path: GeometricPath, rotation_radius: float) -> GeometricPath:
    """The same path with s replaced by the arc length sigma (`arc_length`): v~ and w~ become dv~/dsigma, so that
    sqrt(v~^2 + rho^2 w~^2) = 1 wherever the path moves or turns. Samples that do not advance sigma are dropped."""
    _check_path(path)
    return _by_arc_length(path, rotation_radius)[0]


def _scaling(path: GeometricPath, v_max: float, w_max: float,
             wheel: tuple[float, float, float] | None) -> tuple[float, float, str, tuple[float, float, float]]:
    """(T, span, tight bound, ratios) of the uniform law on a checked path with checked bounds."""
    span = float(path.s[-1] - path.s[0])
    av, aw = np.abs(path.v), np.abs(path.w)
    # peak ratios to the bounds for T = 1
    ratios = [float(av.max()) * span / v_max, float(aw.max()) * span / w_max, math.nan]
    if wheel is not None:
        ratios[2] = float((av + aw * wheel[2]).max()) * span / (wheel[1] * wheel[0])
    T = max(r for r in ratios if not math.isnan(r))
    if not T > 0.0:
        raise PlanningError("the path neither moves nor turns: there is nothing to time")
    tight = ("v", "w", "wheel")[max((i for i in range(3) if not math.isnan(ratios[i])), key=ratios.__getitem__)]
    return T, span, tight, (ratios[0] / T, ratios[1] / T, ratios[2] / T)


def _scaled(path: GeometricPath, T: float, span: float) -> Trajectory:
    """The trajectory of the uniform law of duration T; it shares the path's x, y and theta arrays."""
    s_dot = span / T
    t = (path.s - path.s[0]) * (T / span)
    t[-1] = T
    return Trajectory(t, path.x, path.y, path.theta, path.v * s_dot, path.w * s_dot)


def uniform_scaling(path: GeometricPath, v_max: float, w_max: float, *, wheel_max: float | None = None,
                    drive: DiffDrive | None = None) -> TimedPath:
    """The uniform timing law s(tau) = s_i + (s_f - s_i) tau, tau = t / T, with the smallest T meeting (11.53)
    (and the wheel bounds through (11.14) when given): (11.54), (11.55) with ds/dtau = s_f - s_i."""
    _check_path(path)
    v_max, w_max = _positive("v_max", v_max), _positive("w_max", w_max)
    T, span, tight, ratios = _scaling(path, v_max, w_max, _wheel_bound(wheel_max, drive))
    own = GeometricPath(path.s, path.x.copy(), path.y.copy(), path.theta.copy(), path.v, path.w)
    return TimedPath(_scaled(own, T, span), path.s.copy(), np.full_like(path.s, span / T), T, T / span, tight,
                     ratios)


def plan_trajectory(path: GeometricPath, v_max: float, w_max: float, *, wheel_max: float | None = None,
                    drive: DiffDrive | None = None, rotation_radius: float | None = None) -> TimedPath:
    """Arc-length parameterisation (rho = rotation_radius, v_max / w_max by default), then uniform scaling.

    The result's `s` and `s_dot` refer to the input path's parameter: v(t_j) = v~(s_j) s_dot_j (11.43),
    w(t_j) = w~(s_j) s_dot_j (11.44), with s_dot_j = (d sigma / dt) / sqrt(v~^2 + rho^2 w~^2).
    """
    _check_path(path)
    v_max, w_max = _positive("v_max", v_max), _positive("w_max", w_max)
    rho = v_max / w_max if rotation_radius is None else _positive("rotation_radius", rotation_radius)
    reparam, keep, rate = _by_arc_length(path, rho)  # fresh arrays, checked by construction: the trajectory keeps them
    T, span, tight, ratios = _scaling(reparam, v_max, w_max, _wheel_bound(wheel_max, drive))
    scale = T / span
    sigma_dot = 1.0 / scale
    with np.errstate(divide="ignore"):
        s_dot = np.where(rate > 0.0, sigma_dot / rate, 0.0)
    return TimedPath(_scaled(reparam, T, span), path.s[keep], s_dot, T, scale, tight, ratios)
