"""Pure closed-loop simulation of the unicycle (11.13): RK4 at a fine step, the controller sampled at its own rate.

The controller (t, pose) -> twist is held over each `control_dt` (like the real 50 Hz loop), the plant integrated
every `dt` (1 kHz by default); deterministic, no clock, no I/O.
Derivation: docs/control.md#simulate
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.core.geometry import Pose2D, Twist2D

Controller = Callable[[float, Pose2D], Twist2D]


@dataclass(frozen=True)
class SimResult:
    t: NDArray[np.float64]  # [s], every control sample
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    theta: NDArray[np.float64]  # continuous (not wrapped)
    v: NDArray[np.float64]  # commanded, held over [t_k, t_k+1)
    w: NDArray[np.float64]

    @property
    def final(self) -> Pose2D:
        return Pose2D(float(self.x[-1]), float(self.y[-1]), math.remainder(float(self.theta[-1]), 2 * math.pi))


def rk4_step(x: float, y: float, th: float, v: float, w: float, h: float) -> tuple[float, float, float]:
    """One RK4 step of (11.13) under constant (v, w)."""
    k1 = (v * math.cos(th), v * math.sin(th))
    t2 = th + 0.5 * h * w
    k2 = (v * math.cos(t2), v * math.sin(t2))
    k4t = th + h * w
    k4 = (v * math.cos(k4t), v * math.sin(k4t))
    # k3 equals k2 for the unicycle: theta' = w does not depend on x, y
    x += h / 6.0 * (k1[0] + 4.0 * k2[0] + k4[0])
    y += h / 6.0 * (k1[1] + 4.0 * k2[1] + k4[1])
    return x, y, th + h * w


def simulate(controller: Controller, start: Pose2D, duration: float, control_dt: float = 0.02,
             dt: float = 0.001) -> SimResult:
    """Closed loop from `start` for `duration` seconds."""
    if not (control_dt > 0 and dt > 0 and duration > 0):
        raise ValueError("duration, control_dt and dt must be > 0")
    substeps = max(1, round(control_dt / dt))
    h = control_dt / substeps
    n = round(duration / control_dt)
    out = np.empty((6, n + 1))
    x, y, th = start
    for k in range(n + 1):
        t = k * control_dt
        tw = controller(t, Pose2D(x, y, th))
        out[:, k] = (t, x, y, th, tw.v, tw.omega)
        if k == n:
            break
        for _ in range(substeps):
            x, y, th = rk4_step(x, y, th, tw.v, tw.omega, h)
    return SimResult(*out)
