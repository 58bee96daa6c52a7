"""Flat outputs of the unicycle (section 11.5.2): orientation and geometric inputs from a Cartesian path.

theta (11.45), v~ (11.46) and w~ (11.47), so that (11.42) and the rolling constraint (11.40) hold; at a cusp
(x' = y' = 0) theta is taken by continuity and v~ changes sign. `PlanningError`, one class for every planner, is here.
Derivation: docs/planning.md#flat-outputs
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.core.geometry import wrap_angles
from stack.core.trajectory import GeometricPath

Array = NDArray[np.float64]
Third = tuple[Array, Array]  # the third derivatives (x''', y''') at the samples

#: A sample is stationary (x' = y' = 0) when its speed |(x', y')| is at most this fraction of the path's peak speed.
STATIONARY_TOL = 1e-9


class PlanningError(ValueError):
    """The request cannot be planned (degenerate geometry, bad parameters); the message says why."""


def _check_k(k: int) -> None:
    if k not in (0, 1):
        raise PlanningError(f"k must be 0 (forward) or 1 (backward) in (11.45), got {k!r}")


def orientation(dx: ArrayLike, dy: ArrayLike, k: int = 0) -> Array:
    """(11.45) pointwise, in (-pi, pi]: Atan2(y', x') forward, Atan2(-y', -x') = Atan2(y', x') + pi backward.

    Undefined (returned as Atan2(0, 0) = 0) where x' = y' = 0; `flat_path` handles those points by continuity.
    """
    _check_k(k)
    sign = -1.0 if k else 1.0
    # "+ 0.0" turns -0.0 into +0.0; the wrap maps an Atan2 of -pi (a tiny -y' with x' < 0) to pi: range (-pi, pi]
    return wrap_angles(np.arctan2(sign * np.asarray(dy, dtype=np.float64) + 0.0,
                                  sign * np.asarray(dx, dtype=np.float64) + 0.0))


def geometric_inputs(dx: ArrayLike, dy: ArrayLike, ddx: ArrayLike, ddy: ArrayLike, k: int = 0) -> tuple[Array, Array]:
    """(v~, w~) from (11.46), (11.47) pointwise, v~ < 0 for backward motion (k = 1); both 0 where x' = y' = 0."""
    _check_k(k)
    dx, dy, ddx, ddy = (np.asarray(a, dtype=np.float64) for a in (dx, dy, ddx, ddy))
    speed2 = dx * dx + dy * dy
    v = np.sqrt(speed2) * (-1.0 if k else 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(speed2 > 0.0, (ddy * dx - ddx * dy) / speed2, 0.0)
    return v, w


def _fill_from_left(values: Array, valid: NDArray[np.bool_]) -> Array:
    """Each invalid entry replaced by the nearest valid one on its left (on its right before the first valid one)."""
    if valid.all():
        return values
    idx = np.where(valid, np.arange(len(values)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(valid))
    idx[:first] = first
    return values[idx]


def _checked_samples(s: ArrayLike, x: ArrayLike, y: ArrayLike, dx: ArrayLike, dy: ArrayLike, ddx: ArrayLike,
                     ddy: ArrayLike, dddx: ArrayLike | None, dddy: ArrayLike | None
                     ) -> tuple[list[Array], Third | None]:
    """The samples as float arrays, (s, x, y, x', y', x'', y''), and the third derivatives if both are given; raises
    PlanningError unless they are finite 1-D arrays of one length >= 2 with s strictly increasing."""
    arrays = [np.asarray(a, dtype=np.float64) for a in (s, x, y, dx, dy, ddx, ddy)]
    third = None if dddx is None or dddy is None else \
        tuple(np.broadcast_to(np.asarray(a, dtype=np.float64), arrays[0].shape) for a in (dddx, dddy))
    s = arrays[0]
    n = s.shape[0]
    if s.ndim != 1 or n < 2 or any(a.shape != s.shape for a in arrays):
        raise PlanningError("flat outputs need at least two samples and 1-D arrays of equal length")
    if not all(np.isfinite(a).all() for a in arrays) or (third is not None and not np.isfinite(third).all()):
        raise PlanningError("flat outputs need finite samples")
    if not (np.diff(s) > 0.0).all():
        raise PlanningError("the path parameter s must be strictly increasing")
    return arrays, third


def _moving(speed: Array) -> NDArray[np.bool_]:
    """The samples that are not stationary (speed above STATIONARY_TOL of the peak); refuses a path that is a point."""
    peak = float(speed.max())
    if not peak > 0.0:
        raise PlanningError("the Cartesian path degenerates to a point (x' = y' = 0 everywhere): its orientation "
                            "and steering input are undefined (section 11.5.2)")
    return speed > STATIONARY_TOL * peak


def _at_stationary(phi: Array, w: Array, moving: NDArray[np.bool_], ddx: Array, ddy: Array, third: Third | None
                   ) -> tuple[Array, Array]:
    """Atan2(y', x') and w~ with their values at the stationary samples taken by continuity (see `flat_path`)."""
    stationary = ~moving
    acc2 = ddx * ddx + ddy * ddy
    acc_peak = float(acc2.max())
    turning = stationary & (acc2 > (STATIONARY_TOL**2) * acc_peak) if acc_peak > 0.0 else np.zeros(len(phi), bool)
    # limit from the left of Atan2(y', x') at a simple zero of (x', y'): the direction of -(x'', y'')
    left = np.arctan2(-ddy + 0.0, -ddx + 0.0)
    left[0] = math.atan2(ddy[0] + 0.0, ddx[0] + 0.0)  # the first sample has no left: limit from the right
    phi = np.where(moving, phi, np.where(turning, left, np.nan))
    phi = _fill_from_left(phi, ~np.isnan(phi))
    w_valid = moving.copy()
    if third is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            w_lim = (ddx * third[1] - ddy * third[0]) / (2.0 * acc2)
        w = np.where(turning, w_lim, w)
        w_valid |= turning
    w = _fill_from_left(np.where(w_valid, w, 0.0), w_valid)
    return phi, w


def _continuous_orientation(s: Array, phi: Array, w: Array, k: int, stationary: NDArray[np.bool_],
                            infer_cusps: bool) -> Array:
    """theta = phi + k pi made continuous along s (see `flat_path`)."""
    # continuity: theta_j - theta_{j-1} = (11.47) integrated by the trapezoid rule, up to less than half the step P;
    # P = pi where the motion may reverse (across stationary samples, or anywhere when inferring cusps), else 2 pi
    base = phi + k * math.pi
    if k and base[0] > math.pi:
        base = base - 2.0 * math.pi  # start in (-pi, pi]: Atan2(-y', -x')
    ds = np.diff(s)
    predicted = 0.5 * (w[1:] + w[:-1]) * ds
    step = np.full(len(s) - 1, math.pi if infer_cusps else 2.0 * math.pi)
    if not infer_cusps:
        step[stationary[1:] | stationary[:-1]] = math.pi
    jump = np.diff(base) - predicted
    correction = -step * np.round(jump / step)
    return base + np.concatenate(([0.0], np.cumsum(correction)))


def flat_path(s: ArrayLike, x: ArrayLike, y: ArrayLike, dx: ArrayLike, dy: ArrayLike, ddx: ArrayLike,
              ddy: ArrayLike, k: int = 0, *, dddx: ArrayLike | None = None, dddy: ArrayLike | None = None,
              infer_cusps: bool = True) -> GeometricPath:
    """The configuration-space path q(s) = (x, y, theta) and geometric inputs (v~, w~) of a sampled Cartesian path.

    `s` strictly increasing; x, y and their first and second derivatives with respect to s at each sample; k = 0
    forward, k = 1 backward at the start of the path (11.45). Third derivatives, when given, make w~ exact at
    stationary samples (its limit there is (x'' y''' - y'' x''') / (2 (x''^2 + y''^2)), from (11.47) expanded about
    the zero of (x', y')); without them w~ at a stationary sample is the one of the nearest sample on its left.

    Orientation: (11.45) at every moving sample, made continuous along s. Between consecutive samples theta may only
    differ from the rotation predicted by (11.47) (trapezoid of w~) by less than pi (a 2 pi multiple is never
    allowed to sneak in). At a stationary sample theta is the limit from the left of (11.45), which is the direction
    of -(x'', y'') (of +(x'', y'') at the first sample, which has no left), or the previous orientation if the second
    derivative vanishes too; whether the motion reverses there follows from the directions on either side. With
    `infer_cusps` (default), a reversal of the tangent direction between two moving samples that (11.47) does not
    account for is also taken as a cusp between samples (so sample densely enough to resolve the path's turns); with
    `infer_cusps=False` only stationary samples can be cusps (for planners that insert their exact stationary points).

    Raises PlanningError for non-finite or mismatched samples, s not increasing, or a path that degenerates to a point
    (x' = y' = 0 at every sample): then neither theta nor w~ can be reconstructed (section 11.5.2).
    """
    _check_k(k)
    (s, x, y, dx, dy, ddx, ddy), third = _checked_samples(s, x, y, dx, dy, ddx, ddy, dddx, dddy)
    speed2 = dx * dx + dy * dy
    speed = np.sqrt(speed2)
    moving = _moving(speed)
    phi = np.arctan2(dy + 0.0, dx + 0.0)  # (11.45) with k = 0, in (-pi, pi]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (ddy * dx - ddx * dy) / speed2  # (11.47)
    if not moving.all():
        phi, w = _at_stationary(phi, w, moving, ddx, ddy, third)
    theta = _continuous_orientation(s, phi, w, k, ~moving, infer_cusps)
    # (11.46): the sign of v~ is + where theta is the forward direction of the tangent, - where it is the backward one
    forward = dx * np.cos(theta) + dy * np.sin(theta) >= 0.0
    v = np.where(moving, np.where(forward, speed, -speed), 0.0)
    return GeometricPath(s, x, y, theta, v, w)
