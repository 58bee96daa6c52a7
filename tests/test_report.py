"""Scenarios and the report: a case becomes a valid stack configuration and a reference path; `trundle report` writes
one figure per case and tables whose numbers are the runs' metrics."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from stack.core.cases import CASES, REGULATION_TOLERANCE, simulate_case
from stack.core.diff_drive import DiffDrive
from stack.planning import received_plan
from tools.analysis import report, scenarios
from trundle.config import load_config

DRIVE = DiffDrive(0.05, 0.30)


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_case_becomes_a_valid_configuration_of_the_whole_stack(name):
    case = CASES[name]
    cfg = load_config(None, scenarios.overrides(case, load_config()))  # validated like any user config
    assert cfg.emulator.initial_pose == list(case.start) == cfg.localization.initial_pose
    assert cfg.control.controller == case.controller
    assert all(cfg.control.params[case.controller][k] == v for k, v in case.gains.items())
    assert (cfg.robot.max_linear_speed, cfg.robot.max_angular_speed, cfg.robot.max_wheel_speed) == case.limits
    assert cfg.planning.planner == (case.planner or "none")
    # the emulated drive can reach the wheel bound the controller may command
    assert cfg.emulator.vel_limit_turns_s >= case.limits.wheel_max * cfg.robot.gear_ratio / (2 * math.pi)
    if case.kind == "regulate":
        assert cfg.control.goal_tolerance == REGULATION_TOLERANCE.position
        assert cfg.scenario.goal == list(case.goal)


def test_the_users_own_overrides_win_over_the_case():
    case = CASES["eight"]
    cfg = load_config(None, [*scenarios.overrides(case, load_config()), "control.params.nonlinear.k2=4.0"])
    assert cfg.control.params["nonlinear"]["k2"] == 4.0


@pytest.mark.parametrize("name", ["circle", "eight", "square_b02"])
def test_the_sent_reference_path_is_the_cases_reference(name):
    case = CASES[name]
    msg = scenarios.reference_path(case, 1.7e9 + 0.25, DRIVE)  # epoch-sized stamps, as the launcher sends
    traj = received_plan(msg).trajectory
    assert traj.duration >= case.run_duration()
    ref = case.build_reference()
    for t in np.linspace(0.0, case.run_duration(), 97):
        want, got = ref.sample(float(t)).pose, traj.pose(float(t))
        assert math.hypot(want.x - got.x, want.y - got.y) < 1e-4


def test_a_regulation_case_has_no_reference_path():
    with pytest.raises(ValueError, match="regulates to a goal"):
        scenarios.reference_path(CASES["parking_ahead"], 0.0, DRIVE)


def test_comparison_is_zero_against_itself_and_the_offset_otherwise():
    run = simulate_case(CASES["parking_ahead"])
    assert scenarios.comparison(run, run)["final_vs_pure_m"] == pytest.approx(0.0, abs=1e-12)
    other = simulate_case(CASES["cartesian_ahead"])
    assert scenarios.comparison(run, other)["final_vs_pure_m"] == pytest.approx(
        run.final.distance_to(other.pose_at(float(run.t[-1]))), abs=1e-12)


def test_report_pure_only_writes_a_figure_per_case_and_the_tables(tmp_path):
    names = ["eight", "parking_ahead", "reeds_shepp_v"]
    assert report.main(["--pure-only", "--out", str(tmp_path), "--cases", ",".join(names)]) == 0
    for name in names:
        png = report.figure_path(tmp_path, CASES[name])
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(tmp_path / "report.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["case"] for r in rows] == names and {r["run"] for r in rows} == {"pure simulation"}
    for r in rows:
        m = simulate_case(CASES[r["case"]]).metrics()
        assert float(r["final_error_m"]) == pytest.approx(m.final_error, rel=1e-9, abs=1e-15)
        assert float(r["peak_w_rad_s"]) == pytest.approx(m.peak_w, rel=1e-9)
        assert r["passed"] == "True" and r["verdict"].startswith("PASS")
    md = (tmp_path / "report.md").read_text()
    assert "| 11.15 | eight | pure simulation |" in md and "fig_11_12_reeds_shepp_v.png" in md


def test_report_refuses_an_unknown_case(tmp_path):
    assert report.main(["--pure-only", "--out", str(tmp_path), "--cases", "eight,nine"]) == 2


@pytest.mark.parametrize("override, message", [
    ("control.params.nonlinear.k2=-1", "control.params.nonlinear: controller 'nonlinear': k2 must be > 0"),
    ("control.params.pid.k1=1", "control.params.pid: unknown controller 'pid'"),
    ("control.controller=pid", "control.controller: unknown controller 'pid'; choose one of approx_linearization"),
    ("control.params.io_linearization.b=0", "b must be non-zero"),
])
def test_run_refuses_unusable_controllers_before_starting_anything(override, message, tmp_path, caplog):
    from tools.runtime import launcher

    assert launcher.main(["--set", override, "--out-dir", str(tmp_path)]) == 2
    assert message in caplog.text
    assert list(tmp_path.iterdir()) == []  # no run directory: nothing was started
