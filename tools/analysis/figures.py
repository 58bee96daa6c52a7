"""Figures of planned paths: the Cartesian path with the robot's heading drawn along it, and v(t), w(t).

Laid out like the chapter's planning figures (path on the left, inputs against time on the right). Uses matplotlib's
Agg backend, so it needs no display.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from stack.core.trajectory import Trajectory


def plot_plan(traj: Trajectory, out: str | Path, title: str = "", arrows: int = 15, body: float = 0.0) -> Path:
    """Write a PNG: the path with heading arrows (left), v and w against time (right)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax_path, ax_in) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1.2, 1]})
    ax_path.plot(traj.x, traj.y, color="tab:blue", lw=1.8, label="path")
    span = max(float(np.ptp(traj.x)), float(np.ptp(traj.y)), 1e-3)
    idx = np.unique(np.linspace(0, len(traj.t) - 1, arrows).round().astype(int))
    scale = body or 0.08 * span
    ax_path.quiver(traj.x[idx], traj.y[idx], np.cos(traj.theta[idx]), np.sin(traj.theta[idx]), angles="xy",
                   scale_units="xy", scale=1.0 / scale, width=0.004, color="tab:red", label="heading")
    ax_path.plot(traj.x[0], traj.y[0], "o", color="tab:green", label="start")
    ax_path.plot(traj.x[-1], traj.y[-1], "s", color="black", label="goal")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.set_xlabel("x [m]")
    ax_path.set_ylabel("y [m]")
    ax_path.grid(True, alpha=0.3)
    ax_path.legend(loc="best", fontsize=8)
    ax_in.plot(traj.t, traj.v, label="v [m/s]")
    ax_in.plot(traj.t, traj.w, label="w [rad/s]")
    ax_in.set_xlabel("t [s]")
    ax_in.grid(True, alpha=0.3)
    ax_in.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
