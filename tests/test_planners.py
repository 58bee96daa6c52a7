"""The planner registry (section 11.5) and `trundle plan`: every planner lands on the goal within the bounds."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D
from stack.core.planners import PLANNERS, Limits, plan

DRIVE = DiffDrive(0.05, 0.30)
LIMITS = Limits(0.5, 2.0, 10.0, DRIVE)
START, GOAL = Pose2D(0.2, -0.1, 0.3), Pose2D(2.0, 1.0, math.pi / 2)
PARAMS = {"optimal_cubic": {"objective": "max_min_clearance", "obstacles": [{"circle": [1.0, 0.9, 0.2]}]}}


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_reaches_the_goal_within_bounds(name):
    p = plan(name, START, GOAL, PARAMS.get(name, {}), LIMITS)
    traj = p.trajectory
    for pose, want in ((traj.pose(0.0), START), (traj.pose(p.duration), GOAL)):
        assert math.hypot(pose.x - want.x, pose.y - want.y) < 1e-6
        assert abs(math.remainder(pose.theta - want.theta, 2 * math.pi)) < 1e-6
    v, w = np.abs(traj.v), np.abs(traj.w)
    assert v.max() <= LIMITS.v_max + 1e-9 and w.max() <= LIMITS.w_max + 1e-9
    wheel = (v + w * DRIVE.wheel_separation / 2) / DRIVE.wheel_radius
    assert wheel.max() <= LIMITS.wheel_max + 1e-9
    # the rolling constraint x' sin(theta) - y' cos(theta) = 0 (11.40) on the chords of the sampled trajectory
    dx, dy = np.diff(traj.x), np.diff(traj.y)
    mid = (traj.theta[1:] + traj.theta[:-1]) / 2
    assert np.max(np.abs(dx * np.sin(mid) - dy * np.cos(mid))) < 1e-3 * max(1.0, p.length)
    assert p.summary()["length_m"] > 0


def test_reeds_shepp_reports_word_and_durations_that_add_up():
    p = plan("reeds_shepp", START, GOAL, {}, LIMITS)  # the wheel bound is tighter: the word is slowed down
    assert p.info["word"] and p.info["group"]
    assert sum(p.info["segment_durations_s"]) == pytest.approx(p.duration, abs=1e-4)
    fast = plan("reeds_shepp", START, GOAL, {}, Limits(0.5, 2.0))
    assert fast.duration == pytest.approx(fast.length / 0.5, rel=1e-9)  # minimum time = length / v_max
    assert fast.info["word"] == p.info["word"]


@pytest.mark.parametrize("name, params, start, goal, message", [
    ("teleport", {}, START, GOAL, "unknown planner 'teleport'"),
    ("cubic", {"k": 3}, START, GOAL, "has no parameter k"),
    ("cubic", {"k_i": "fast"}, START, GOAL, "must be a number"),
    ("cubic", {"k_i": 2.0, "k_f": -2.0}, START, GOAL, "same sign"),
    ("chained", {}, START, Pose2D(math.nan, 0.0, 0.0), "non-finite"),
    ("optimal_cubic", {"objective": "max_min_clearance", "obstacles": [{"circle": [2.0, 1.0, 0.5]}]}, START, GOAL,
     "no collision-free member"),
])
def test_infeasible_requests_are_refused_with_a_reason(name, params, start, goal, message):
    with pytest.raises(PlanningError, match=message):
        plan(name, start, goal, params, LIMITS)


def test_bad_bounds_are_refused():
    with pytest.raises(PlanningError, match="v_max"):
        plan("cubic", START, GOAL, {}, Limits(0.0, 2.0))
    with pytest.raises(PlanningError, match="v_max"):
        plan("reeds_shepp", START, GOAL, {}, Limits(-1.0, 2.0))


def test_plan_cli_prints_the_plan_and_draws_it(tmp_path):
    png = tmp_path / "rs.png"
    out = subprocess.run([sys.executable, "-m", "trundle", "plan", "--planner", "reeds_shepp", "--to", "1,1,3.14",
                          "--png", str(png)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "word" in out.stdout and "duration" in out.stdout and "peak |w|" in out.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([sys.executable, "-m", "trundle", "plan", "--planner", "cubic", "--to", "1,1,0",
                          "--param", "k_i=-1", "--param", "k_f=1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "same sign" in bad.stderr


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_an_absurd_goal_is_refused_at_once_for_every_planner(name):
    """A goal 1e7 m away used to be sampled: about 2e9 points, a hang or a MemoryError that killed planning."""
    with pytest.raises(PlanningError, match="1e\\+07 m away; one plan reaches at most 1000 m"):
        plan(name, START, Pose2D(1e7, 0.0, 0.0), PARAMS.get(name, {}), LIMITS)


def test_a_reeds_shepp_path_too_long_to_sample_is_refused_before_sampling():
    slow = Limits(1e-6, 1e-5, None, None)  # 1e-6 m/s: 2 m would take ~1e10 samples at 10 ms
    with pytest.raises(PlanningError, match=r"samples at dt = 0\.01 s, more than 1,000,000"):
        plan("reeds_shepp", START, GOAL, {}, slow)
    assert len(plan("reeds_shepp", START, GOAL, {}, LIMITS).trajectory.t) < 1_000_000  # an ordinary one is not
