"""The chapter's case catalogue (`stack.core.cases`) in pure simulation: every case runs and meets its figure's verdict.

The metrics against the arrays they summarise, the velocity bounds, and per family (planning, tracking, regulation)
the verdicts of the chapter's figures: the cases the report and the end-to-end scenarios are judged against.
Details: docs/testing.md#test_cases
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from stack.core.cases import CASES, CONVERGED, CaseRun, evaluate, simulate_case
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from stack.core.io_linearization import point_b
from stack.core.speed_limiter import limit

DRIVE = DiffDrive(0.05, 0.30)  # the default robot's r and d, what simulate_case saturates with
CONTROL_DT = 0.02  # [s], simulate_case's default
CM = 0.01
TINY_V = 1e-3  # [m/s]: below this the commanded v does not count as motion
SLACK = 1e-9  # relative: the limiter's common scale may leave a bound exceeded by rounding only

PLANNING = [n for n, c in CASES.items() if c.kind == "plan"]
TRACKING = [n for n, c in CASES.items() if c.kind == "track"]
REGULATION = [n for n, c in CASES.items() if c.kind == "regulate"]


@functools.cache
def run(name: str) -> CaseRun:
    return simulate_case(CASES[name])


def test_the_catalogue_has_all_three_kinds_and_the_named_cases():
    assert PLANNING and TRACKING and REGULATION
    assert {"circle", "eight", "square_b075", "square_b02"} <= set(TRACKING)
    assert {"reeds_shepp_ix", "reeds_shepp_v"} <= set(PLANNING)
    assert {"cartesian_ahead", "cartesian_behind", "parking_ahead", "parking_behind"} <= set(REGULATION)
    for name, case in CASES.items():
        assert case.name == name


# --- every case: the run, its metrics, its bounds -------------------------------------------------------------------

@pytest.mark.parametrize("name", list(CASES))
def test_every_case_simulates_for_its_run_duration(name):
    case, r = CASES[name], run(name)
    n = len(r.t)
    assert n > 10 and r.t[0] == 0.0
    np.testing.assert_allclose(np.diff(r.t), CONTROL_DT, rtol=1e-9)
    assert abs(r.t[-1] - case.run_duration()) <= CONTROL_DT / 2 + 1e-9
    for a in (r.x, r.y, r.theta, r.v, r.w, r.ref_x, r.ref_y, r.error, r.heading_error):
        assert a.shape == (n,) and np.all(np.isfinite(a))
    assert (r.x[0], r.y[0], r.theta[0]) == pytest.approx(tuple(case.start), abs=1e-12)
    assert np.all(r.error >= 0.0) and np.all((r.heading_error >= 0.0) & (r.heading_error <= math.pi))


@pytest.mark.parametrize("name", list(CASES))
def test_metrics_summarise_the_arrays(name):
    r = run(name)
    m = r.metrics()
    assert m.final_error == r.error[-1]
    assert m.peak_error == np.max(r.error)
    assert m.peak_v == np.max(np.abs(r.v)) and m.peak_w == np.max(np.abs(r.w))
    assert m.final_heading_error == r.heading_error[-1]
    for value in (m.final_error, m.peak_error, m.peak_v, m.peak_w, m.final_heading_error):
        assert math.isfinite(value)
    if math.isinf(m.time_to_5cm):
        assert m.final_error >= CONVERGED
        return
    assert m.final_error < CONVERGED
    after = r.t >= m.time_to_5cm
    assert after.any() and np.all(r.error[after] < CONVERGED)  # stays below from then on
    if m.time_to_5cm > 0.0:
        assert np.max(r.error[~after]) >= CONVERGED
        assert r.error[np.nonzero(after)[0][0] - 1] >= CONVERGED  # the sample just before is still above
    else:
        assert np.all(r.error < CONVERGED)


@pytest.mark.parametrize("name", list(CASES))
def test_commanded_inputs_never_exceed_the_case_limits(name):
    case, r = CASES[name], run(name)
    v_max, w_max, wheel_max = case.limits
    assert np.max(np.abs(r.v)) <= v_max * (1 + SLACK)
    assert np.max(np.abs(r.w)) <= w_max * (1 + SLACK)
    for v, w in zip(r.v, r.w, strict=True):
        wheels = DRIVE.wheel_speeds(Twist2D(float(v), float(w)))
        assert max(abs(wheels.left), abs(wheels.right)) <= wheel_max * (1 + SLACK)


@pytest.mark.parametrize("name", ["circle", "square_b02"])
def test_the_speed_limiter_is_applied_to_every_command(name):
    """Not vacuous: the stateless tracking law, re-evaluated at the recorded poses, exceeds the bounds in the transient
    (circle) or at the corners (b = 0.2); the run commands exactly its limited form, with the same curvature."""
    case, r = CASES[name], run(name)
    reference = case.build_reference()
    assert reference is not None
    controller = case.make_controller()
    saturated = 0
    for t, x, y, th, v, w in zip(r.t, r.x, r.y, r.theta, r.v, r.w, strict=True):
        raw = controller.update(Pose2D(float(x), float(y), float(th)), reference.sample(float(t)), None).twist
        limited, _, scale = limit(raw, DRIVE, case.limits)
        assert (v, w) == pytest.approx(tuple(limited), rel=1e-12, abs=1e-15)
        if scale < 1.0:
            saturated += 1
            assert abs(v) < abs(raw.v) and abs(w) < abs(raw.omega)
            assert v * raw.omega == pytest.approx(w * raw.v, rel=1e-9, abs=1e-15)  # same curvature w / v
    assert saturated > 0


# --- planning cases (Figs. 11.5-11.10, 11.12) -----------------------------------------------------------------------

@pytest.mark.parametrize("name", PLANNING)
def test_planning_case_ends_within_1_cm_of_its_goal(name):
    case, r = CASES[name], run(name)
    assert case.goal is not None
    assert r.final.distance_to(case.goal) < CM


@pytest.mark.parametrize("name", PLANNING)
def test_planned_trajectory_respects_the_limits_11_53_11_55(name):
    case = CASES[name]
    traj = case.plan().trajectory
    v_max, w_max, wheel_max = case.limits
    assert np.max(np.abs(traj.v)) <= v_max * (1 + SLACK)
    assert np.max(np.abs(traj.w)) <= w_max * (1 + SLACK)
    half_d = DRIVE.wheel_separation / 2
    wheels = (np.abs(traj.v) + np.abs(traj.w) * half_d) / DRIVE.wheel_radius  # max(|w_L|, |w_R|) by (11.14)
    assert np.max(wheels) <= wheel_max * (1 + SLACK)
    assert case.run_duration() == pytest.approx(traj.duration + case.settle)


@pytest.mark.parametrize(("name", "group"), [("reeds_shepp_ix", "IX"), ("reeds_shepp_v", "V")])
def test_fig_11_12_cases_are_reeds_shepp_groups_ix_and_v(name, group):
    case = CASES[name]
    assert case.planner == "reeds_shepp" and case.figure == "11.12"
    assert case.plan().info["group"] == group


# --- tracking cases (Figs. 11.14-11.17) -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["circle", "eight"])
def test_fig_11_14_11_15_cartesian_error_below_1_cm_within_20_s_and_stays(name):
    r = run(name)
    assert CASES[name].controller in ("approx_linearization", "nonlinear")  # the error is |p_d - p|
    assert r.error[0] > 10 * CM  # there is a transient to speak of
    assert r.t[-1] > 20.0 and np.all(r.error[r.t >= 20.0] < CM)


TRANSIENT = 3.0  # [s]: B's error decays as exp(-2 t) (11.76)(11.77)


def peak_w_after_transient(name: str) -> float:
    r = run(name)
    return float(np.max(np.abs(r.w[r.t >= TRANSIENT])))


@pytest.mark.parametrize("name", ["square_b075", "square_b02"])
def test_fig_11_16_11_17_square_point_b_within_5_cm_after_3_s_11_74_11_77(name):
    r = run(name)
    assert CASES[name].controller == "io_linearization"
    assert r.error[0] > 0.5
    assert np.max(r.error[r.t >= TRANSIENT]) < 0.05


def test_fig_11_17_b_0_2_needs_clearly_higher_peak_w_than_fig_11_16_b_0_75():
    assert CASES["square_b02"].gains["b"] < CASES["square_b075"].gains["b"]
    assert peak_w_after_transient("square_b02") > 1.5 * peak_w_after_transient("square_b075")


# --- regulation cases (Figs. 11.19, 11.20) --------------------------------------------------------------------------

@pytest.mark.parametrize("name", REGULATION)
def test_regulation_case_ends_within_1_cm_of_the_goal(name):
    case, r = CASES[name], run(name)
    assert case.goal is not None
    assert r.final.distance_to(case.goal) < CM
    assert r.metrics().final_error < CM


@pytest.mark.parametrize("name", [n for n in REGULATION if CASES[n].controller == "posture"])
def test_posture_case_ends_within_1_degree_of_the_goal_heading_11_81_11_82(name):
    case, r = CASES[name], run(name)
    assert case.goal is not None
    assert abs(wrap_angle(r.final.theta - case.goal.theta)) < math.radians(1.0)
    assert r.metrics().final_heading_error < math.radians(1.0)


@pytest.mark.parametrize("name", REGULATION)
def test_regulation_final_approach_is_forward_with_at_most_one_motion_inversion(name):
    v = run(name).v
    moving = v[np.abs(v) > TINY_V]
    assert len(moving) > 0
    assert moving[-1] > 0.0
    assert np.count_nonzero(np.diff(np.sign(moving)) != 0) <= 1


# --- evaluate() on hand-made runs -----------------------------------------------------------------------------------

T = np.arange(0.0, 24.0, CONTROL_DT)  # past the 20 s after which the tracking verdicts look


def on_reference(name: str, left: float = 0.0) -> tuple[np.ndarray, ...]:
    """Poses whose tracked point (the contact point, or B for io_linearization) is on the case's reference, shifted
    `left` of the reference's heading; plus the reference's inputs as the commanded ones."""
    case = CASES[name]
    ref = case.build_reference()
    assert ref is not None
    b = case.gains.get("b", 0.0) if case.controller == "io_linearization" else 0.0
    rows = []
    for t in T:
        s = ref.sample(float(t))
        c, sn = math.cos(s.theta_d), math.sin(s.theta_d)
        rows.append((s.x_d - b * c - left * sn, s.y_d - b * sn + left * c, s.theta_d, s.v, s.w))
    x, y, theta, v, w = (np.array(col) for col in zip(*rows, strict=True))
    return T, x, y, theta, v, w


@pytest.mark.parametrize("name", ["circle", "eight", "square_b075"])
def test_evaluate_gives_zero_error_on_the_reference(name):
    r = evaluate(CASES[name], *on_reference(name))
    assert np.max(r.error) < 1e-12 and np.max(r.heading_error) < 1e-12
    m = r.metrics()
    assert m.time_to_5cm == 0.0 and m.peak_error < 1e-12


@pytest.mark.parametrize("name", ["circle", "eight", "square_b075"])
def test_evaluate_gives_the_lateral_displacement_as_error(name):
    r = evaluate(CASES[name], *on_reference(name, left=0.3))
    np.testing.assert_allclose(r.error, 0.3, atol=1e-12)
    assert np.max(r.heading_error) < 1e-12
    assert math.isinf(r.metrics().time_to_5cm)  # never within 5 cm


@pytest.mark.parametrize("name", ["circle", "eight", "square_b075"])
def test_verdict_holds_on_the_reference_and_fails_30_cm_off_it(name):
    assert evaluate(CASES[name], *on_reference(name)).verdict()[0]
    ok, claim = evaluate(CASES[name], *on_reference(name, left=0.3)).verdict()
    assert not ok and "cm" in claim


@pytest.mark.parametrize("name", ["parking_ahead", "parking_bay_k5"])
def test_verdict_of_a_pure_simulation_holds_and_of_a_run_stopped_short_fails(name):
    full = run(name)
    assert full.verdict()[0]
    half = len(full.t) // 10
    cut = evaluate(full.case, full.t[:half], full.x[:half], full.y[:half], full.theta[:half], full.v[:half],
                   full.w[:half])
    assert not cut.verdict()[0]


def test_evaluate_io_linearization_measures_point_b_not_the_contact_point():
    name = "square_b075"
    b = CASES[name].gains["b"]
    t, x, y, theta, v, w = on_reference(name)
    r = evaluate(CASES[name], t, x, y, theta, v, w)
    contact = np.hypot(r.ref_x - x, r.ref_y - y)
    np.testing.assert_allclose(contact, b, atol=1e-12)  # the contact point is b behind B
    bx, by = zip(*(point_b(Pose2D(*p), b) for p in zip(x, y, theta, strict=True)), strict=True)
    np.testing.assert_allclose(r.ref_x, bx, atol=1e-12)
    np.testing.assert_allclose(r.ref_y, by, atol=1e-12)


@pytest.mark.parametrize("name", REGULATION)
def test_evaluate_regulation_error_is_the_distance_to_the_goal(name):
    case = CASES[name]
    assert case.goal is not None
    gx, gy, gth = case.goal
    x, y, theta = gx + 0.3 * np.cos(T), gy + 0.3 * np.sin(T), gth + 0.01 * T
    r = evaluate(case, T, x, y, theta, np.zeros_like(T), np.zeros_like(T))
    np.testing.assert_allclose(r.error, 0.3, atol=1e-12)
    np.testing.assert_allclose(r.ref_x, gx) and np.testing.assert_allclose(r.ref_y, gy)
    expected = np.abs([wrap_angle(gth - th) for th in theta]) if case.controller == "posture" else np.zeros_like(T)
    np.testing.assert_allclose(r.heading_error, expected, atol=1e-12)
