"""Trajectory tracking (section 11.6.1): approximate linearization (11.62)-(11.69), nonlinear control (11.71)(11.72).

Closed loops are pure simulations (`stack.core.simulate`: RK4 of (11.13) at 1 kHz, controller zero-order held at
50 Hz). The chapter gives no initial poses for Figs. 11.14 and 11.15; the ones used here are stated per test, relative
to the reference (circle of centre (0, 0), eight of centre (0, 0)).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.core import reference
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from stack.core.planners import Limits, plan
from stack.core.reference import AnalyticReference, RefSample
from stack.core.simulate import SimResult, simulate
from stack.core.tracking import (
    ApproximateLinearization,
    LinearizationGains,
    NonlinearGains,
    NonlinearTracking,
    NonPersistentReferenceError,
    closed_loop,
    tracking_error,
)

CM = 0.01


def run(controller, ref, start: Pose2D, duration: float) -> tuple[SimResult, np.ndarray, np.ndarray]:
    """The closed loop, its Cartesian error |e_p| = |p_d - p| and its heading error |theta_d - theta| per sample."""
    sim = simulate(closed_loop(controller, ref), start, duration)
    samples = [ref.sample(float(t)) for t in sim.t]
    ep = np.array([math.hypot(s.x_d - x, s.y_d - y) for s, x, y in zip(samples, sim.x, sim.y, strict=True)])
    eth = np.array([abs(wrap_angle(s.theta_d - th)) for s, th in zip(samples, sim.theta, strict=True)])
    return sim, ep, eth


def settling_time(t: np.ndarray, err: np.ndarray, bound: float) -> float:
    """The first time after which err stays below bound until the end (inf if it ends above)."""
    above = np.nonzero(err >= bound)[0]
    if len(above) == 0:
        return 0.0
    return math.inf if above[-1] == len(err) - 1 else float(t[above[-1] + 1])


def offset(ref, along: float, left: float, heading: float) -> Pose2D:
    """A start pose displaced from the reference at t = 0, in its frame: `along` its heading, `left` of it."""
    p = ref.sample(0.0).pose
    c, s = math.cos(p.theta), math.sin(p.theta)
    return Pose2D(p.x + along * c - left * s, p.y + along * s + left * c, wrap_angle(p.theta + heading))


# --- Fig. 11.14: circle R = 3 m, omega_d = 1/3 rad/s, approximate linearization, zeta = 0.7, a = 1 --------------------

@pytest.mark.parametrize("start, k", [
    (Pose2D(2.0, -1.0, 0.0), 0),  # 1.41 m off, heading pi/2 off
    (Pose2D(3.5, -0.5, math.pi / 2), 0),  # 0.71 m off (outside the circle, behind), heading right
    (Pose2D(0.0, 0.0, 0.0), 0),  # at the circle's centre: 3 m off
    (Pose2D(2.0, -1.0, 0.0), 1),  # the same circle driven backward (theta_d + pi, v_d = -1 m/s)
], ids=["off_1.4m", "off_0.7m", "centre", "backward"])
def test_fig_11_14_circle_approximate_linearization_11_66_11_67_below_1cm_within_20s_and_stays(start, k):
    ref = reference.circle(k=k)  # Fig. 11.14
    controller = ApproximateLinearization(LinearizationGains(zeta=0.7, a=1.0))
    sim, ep, eth = run(controller, ref, start, 60.0)  # a bit over three laps
    assert settling_time(sim.t, ep, CM) <= 20.0
    assert ep[sim.t >= 20.0].max() < CM and eth[sim.t >= 20.0].max() < 1e-2
    assert ep[-1] < 1e-6  # exponential convergence: (11.68) is time invariant on a circle
    # and the inputs reduce to the feedforward (v_d, w_d) = (+-1 m/s, 1/3 rad/s)
    assert (sim.v[-1], sim.w[-1]) == pytest.approx((-1.0 if k else 1.0, 1.0 / 3.0), abs=1e-5)


def test_line_approximate_linearization_converges():
    ref = reference.line((0.0, 0.0), 0.5, 0.4)
    sim, ep, _ = run(ApproximateLinearization(), ref, Pose2D(0.3, -0.4, -0.5), 30.0)
    assert settling_time(sim.t, ep, CM) <= 20.0 and ep[-1] < 1e-5


# --- Fig. 11.15: eight R1 = R2 = 3 m, omega_d = 1/15 rad/s, nonlinear control, k1 = k3 = 2 zeta a, k2 = 1 -------------

EIGHT_PERIOD = 2 * math.pi * 15.0  # 94.2 s


@pytest.mark.parametrize("along, left, heading, k", [
    (-1.0, 0.0, 0.0, 0),  # 1 m behind the reference point, on its tangent
    (0.5, 0.0, 0.0, 0),  # 0.5 m ahead of it
    (-1.0, 0.0, 0.0, 1),  # backward eight, 1 m behind the reference point
], ids=["behind_1m", "ahead_0.5m", "backward_behind_1m"])
def test_fig_11_15_eight_nonlinear_11_71_11_72_below_1cm_within_20s_and_stays(along, left, heading, k):
    ref = reference.eight(k=k)  # Fig. 11.15
    sim, ep, eth = run(NonlinearTracking(NonlinearGains(zeta=0.7, a=1.0, k2=1.0)), ref,
                       offset(ref, along, left, heading), EIGHT_PERIOD + 1.0)  # a whole eight, crossing included
    assert settling_time(sim.t, ep, CM) <= 20.0
    assert ep[sim.t >= 20.0].max() < CM and eth[sim.t >= 20.0].max() < 1e-2
    assert ep[-1] < 1e-3


@pytest.mark.parametrize("along, left, heading", [
    (0.0, 0.5, 0.0),  # 0.5 m to the left of the reference
    (0.0, 0.0, math.pi / 2),  # on the reference point, heading pi/2 off
    (0.0, -1.0, math.pi),  # 1 m to the right, facing the wrong way (e3 = pi: sin(e3)/e3 = 0)
], ids=["left_0.5m", "heading_90deg", "right_1m_reversed"])
def test_fig_11_15_eight_nonlinear_11_73_converges_slowly_from_lateral_and_heading_errors(along, left, heading):
    """With the chapter's gains the error e2 across the path converges slowly on this slow eight: about the rate of
    the slow root of the linearized (11.73), ~(k1 k2 v_d^2 + k3 w_d^2) / (k1 k3) ~ 0.07 1/s for v_d ~ 0.14-0.45 m/s,
    k2 = 1. From these starts 1 cm is reached after 40-60 s (not within 20 s); it stays there for the rest of the
    period, and a larger k2 (the next test) brings it within 20 s."""
    ref = reference.eight()
    sim, ep, eth = run(NonlinearTracking(), ref, offset(ref, along, left, heading), EIGHT_PERIOD + 1.0)
    assert settling_time(sim.t, ep, CM) <= 70.0
    assert eth[sim.t >= 70.0].max() < 1e-2 and ep[-1] < 1e-3


@pytest.mark.parametrize("along, left, heading", [(0.0, -1.0, 0.0), (-1.0, -1.0, 0.0), (0.0, 0.5, math.pi / 2)])
def test_eight_nonlinear_with_k2_10_below_1cm_within_20s_from_lateral_errors(along, left, heading):
    ref = reference.eight()
    gains = NonlinearGains(zeta=0.7, a=1.0, k2=10.0)  # not the chapter's k2 = 1
    sim, ep, _ = run(NonlinearTracking(gains), ref, offset(ref, along, left, heading), EIGHT_PERIOD + 1.0)
    assert settling_time(sim.t, ep, CM) <= 20.0 and ep[-1] < 1e-4


# --- rotation on the spot: nonlinear control tracks it, approximate linearization refuses it ----------------------

def test_nonlinear_11_71_11_72_tracks_a_rotation_on_the_spot_heading_converges_position_stays():
    ref = reference.spin((1.0, 2.0), theta0=0.0, omega=0.5)  # v_d = 0, w_d = 0.5 rad/s
    sim, ep, eth = run(NonlinearTracking(), ref, Pose2D(1.0, 2.0, -1.0), 20.0)
    assert ep.max() < 1e-12  # e1 = e2 = 0: v = v_d cos(e3) - u1 = 0, the robot does not leave the spot
    # e3' = u2 = -k3 e3 (11.72), (11.73) with v_d = 0, k3 = 2 zeta a = 1.4: held at 50 Hz, e3 shrinks by
    # (1 - k3 T) per period T = 0.02 s (e^(-k3 t) in continuous time)
    early = sim.t <= 5.0
    np.testing.assert_allclose(eth[early], (1.0 - 1.4 * 0.02) ** np.arange(early.sum()), rtol=1e-9)
    assert eth[-1] < 1e-9 and sim.w[-1] == pytest.approx(0.5)


@pytest.mark.parametrize("start", [Pose2D(1.3, 2.0, 0.0), Pose2D(1.0, 2.3, 2.5), Pose2D(0.8, 1.9, -3.0)])
def test_nonlinear_11_73_rotation_on_the_spot_from_off_the_spot_converges(start):
    ref = reference.spin((1.0, 2.0), theta0=0.0, omega=0.5)
    sim, ep, eth = run(NonlinearTracking(), ref, start, 40.0)
    # |e_p|^2' = -2 k1 e1^2 <= 0 with v_d = 0: the distance to the spot never grows, and w_d != 0 makes it vanish
    assert np.max(np.diff(ep)) <= 1e-9
    assert settling_time(sim.t, ep, CM) <= 20.0 and ep[-1] < 1e-3 and eth[-1] < 1e-6


def test_approximate_linearization_11_69_refuses_v_d_zero():
    controller = ApproximateLinearization()
    spin = reference.spin((0.0, 0.0), 0.0, 0.5)
    with pytest.raises(NonPersistentReferenceError, match="persistent") as info:
        controller.control(0.0, Pose2D(0.0, 0.0, 0.0), spin.sample(0.0))
    assert isinstance(info.value, PlanningError) and isinstance(info.value, ValueError)
    with pytest.raises(NonPersistentReferenceError, match="v_d"):
        controller.check_reference(spin, 10.0)
    with pytest.raises(NonPersistentReferenceError):
        simulate(closed_loop(controller, spin), Pose2D(0.0, 0.0, 0.0), 1.0)
    # |v_d| just under the persistency bound v_bar is refused, at it accepted
    gains = LinearizationGains(v_bar=0.1)
    near = RefSample(Pose2D(0.0, 0.0, 0.0), 0.0999, 0.0, 0.0999, 0.0)
    with pytest.raises(NonPersistentReferenceError):
        ApproximateLinearization(gains).control(0.0, Pose2D(0.0, 0.0, 0.0), near)
    at = RefSample(Pose2D(0.0, 0.0, 0.0), -0.1, 0.0, -0.1, 0.0)
    assert ApproximateLinearization(gains).control(0.0, Pose2D(0.0, 0.0, 0.0), at) == Twist2D(-0.1, 0.0)


def test_approximate_linearization_check_reference_refuses_non_persistent_references():
    controller = ApproximateLinearization()
    controller.check_reference(reference.circle(), 60.0)
    controller.check_reference(reference.eight(k=1), EIGHT_PERIOD)  # |v_d| >= 0.139 m/s > v_bar = 0.05 m/s
    with pytest.raises(NonPersistentReferenceError):
        ApproximateLinearization(LinearizationGains(v_bar=0.2)).check_reference(reference.eight(), EIGHT_PERIOD)
    # a planner trajectory (timed at constant speed, section 11.5.4) is persistent while it lasts, not after its end
    planned = plan("cubic", Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, 0.5), {}, Limits(0.5, 2.0)).trajectory
    controller.check_reference(reference.from_trajectory(planned), planned.duration)
    with pytest.raises(NonPersistentReferenceError, match="persistent"):
        controller.check_reference(reference.from_trajectory(planned), planned.duration + 1.0)
    # a Reeds-Shepp trajectory with cusps reverses its motion
    parallel = plan("reeds_shepp", Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 1.0, 0.0), {}, Limits(0.5, 2.0)).trajectory
    assert parallel.v.min() < 0.0 < parallel.v.max()
    with pytest.raises(NonPersistentReferenceError):
        controller.check_reference(reference.from_trajectory(parallel), parallel.duration)
    # a motion inversion (x_d = sin(t), cusp at t = pi/2: theta_d flips from 0 to pi, v_d > 0 with k = 0) is refused,
    # even where no sample falls near v_d = 0
    reverse = AnalyticReference(math.sin, lambda t: 0.0, math.cos, lambda t: 0.0, lambda t: -math.sin(t),
                                lambda t: 0.0)
    with pytest.raises(NonPersistentReferenceError, match="reverses"):
        controller.check_reference(reverse, 3.0, dt=0.7)


# --- the control laws themselves ----------------------------------------------------------------------------------

def test_tracking_error_is_the_cartesian_error_in_the_robot_frame():
    # p_d - p = (0, 2) seen from a robot heading pi/2: 2 m straight ahead; e3 = pi - pi/2
    assert tracking_error(Pose2D(1.0, 1.0, math.pi / 2), Pose2D(1.0, 3.0, math.pi)) == pytest.approx(
        (2.0, 0.0, math.pi / 2))
    # e3 wrapped to (-pi, pi]
    assert tracking_error(Pose2D(0.0, 0.0, 3.0), Pose2D(0.0, 0.0, -3.0)).e3 == pytest.approx(2 * math.pi - 6.0)


def test_control_laws_by_hand_11_62_11_63_11_66_11_67_11_71_11_72():
    pose = Pose2D(0.0, 0.0, 0.0)
    ref = RefSample(Pose2D(0.2, -0.1, 0.3), 0.8, 0.25, 0.8 * math.cos(0.3), 0.8 * math.sin(0.3))
    e1, e2, e3 = 0.2, -0.1, 0.3
    k = 2 * 0.7 * 1.0
    k2 = (1.0 - 0.25**2) / 0.8  # (11.69)
    u1, u2 = -k * e1, -k2 * e2 - k * e3  # (11.66), (11.67)
    assert ApproximateLinearization().control(0.0, pose, ref) == pytest.approx(
        (0.8 * math.cos(e3) - u1, 0.25 - u2))  # (11.62), (11.63)
    u2 = -1.0 * 0.8 * math.sin(e3) / e3 * e2 - k * e3  # (11.72) with k2 = 1
    assert NonlinearTracking().control(0.0, pose, ref) == pytest.approx((0.8 * math.cos(e3) - u1, 0.25 - u2))
    # backward reference: k2 of (11.69) takes the sign of v_d
    back = ref._replace(v=-0.8)
    assert ApproximateLinearization().control(0.0, pose, back).omega == pytest.approx(
        0.25 - ((1.0 - 0.25**2) / 0.8 * e2 - k * e3))


@settings(max_examples=50, deadline=None)
@given(st.floats(0.05, 3.0), st.sampled_from([-1.0, 1.0]), st.floats(-2.0, 2.0), st.floats(0.1, 0.99),
       st.floats(0.2, 3.0))
def test_gains_11_69_place_the_eigenvalues_of_11_68(speed, direction, w_d, zeta, a):
    g = LinearizationGains(zeta=zeta, a=a)
    v_d = direction * speed
    A = np.array([[-g.k1, w_d, 0.0], [-w_d, 0.0, v_d], [0.0, -g.k2(v_d, w_d), -g.k3]])  # (11.68)
    expected = np.concatenate(([-2 * zeta * a], np.roots([1.0, 2 * zeta * a, a * a])))
    got = np.linalg.eigvals(A)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(expected), atol=1e-6 * (1 + a))


@pytest.mark.parametrize("controller", [ApproximateLinearization(), NonlinearTracking()], ids=["approx", "nonlinear"])
def test_on_the_reference_both_controllers_are_pure_feedforward(controller):
    for ref in (reference.circle(), reference.eight(k=1), reference.square(0.5)):
        for t in (0.0, 3.7, 11.0):
            s = ref.sample(t)
            assert controller.control(t, s.pose, s) == pytest.approx((s.v, s.w), abs=1e-15)


def test_nonlinear_tracks_a_planner_trajectory_from_its_start():
    planned = plan("cubic", Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, 0.5), {}, Limits(0.5, 2.0)).trajectory
    ref = reference.from_trajectory(planned)
    sim, ep, _ = run(NonlinearTracking(), ref, Pose2D(0.0, 0.0, 0.0), planned.duration + 1.0)
    assert ep.max() < 2 * CM  # the feedback absorbs the planner's sampling (linear interpolation of its samples)
    assert sim.final.distance_to(Pose2D(2.0, 1.0, 0.5)) < 2 * CM


def test_gains_must_be_positive():
    for bad in ({"zeta": 0.0}, {"a": -1.0}, {"v_bar": 0.0}, {"a": math.inf}):
        with pytest.raises(ValueError, match="> 0"):
            LinearizationGains(**bad)
    with pytest.raises(ValueError, match="k2"):
        NonlinearGains(k2=0.0)
