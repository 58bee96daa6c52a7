"""The controller registry of section 11.6 (`stack.core.controllers`), and the two reference helpers it relies on.

Each registry controller against the core law it wraps, then the registry's own behaviour (gains, refusals, errors,
arrival), `reference.advance` and `Trajectory.from_poses`.
Details: docs/testing.md#test_controllers
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.control import Planned
from stack.core import reference
from stack.core.cartesian_regulation import CartesianGains, CartesianRegulator
from stack.core.controllers import (
    CONTROLLERS,
    DEFAULT_TOLERANCES,
    ControllerError,
    Tolerances,
    make_controller,
)
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from stack.core.io_linearization import IOLinearizationController, IOLinearizationGains, PointReference, point_b
from stack.core.posture_regulation import PostureGains, PostureRegulator
from stack.core.reference import RefSample
from stack.core.tracking import (
    ApproximateLinearization,
    LinearizationGains,
    NonlinearGains,
    NonlinearTracking,
    NonPersistentReferenceError,
)
from stack.core.trajectory import Trajectory

TRACKING = [name for name, spec in CONTROLLERS.items() if spec.needs == "reference"]
REGULATION = [name for name, spec in CONTROLLERS.items() if spec.needs == "goal"]

POSES = [Pose2D(0.0, 0.0, 0.0), Pose2D(1.2, -0.7, 2.9), Pose2D(-2.5, 1.0, -1.3), Pose2D(3.1, 0.4, math.pi)]
SAMPLES = [  # forward and backward, constant and varying (v_d, w_d), a square side
    reference.circle().sample(2.0),
    reference.eight(k=1).sample(7.3),
    reference.square(1.0).sample(5.5),
    reference.line((1.0, -0.5), 0.4, 0.3).sample(1.0),
]
GOALS = [Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 2.0, -2.5)]


def _point_reference(ref: RefSample) -> PointReference:
    return PointReference(ref.x_d, ref.y_d, ref.xdot_d, ref.ydot_d)


# the core law of each registry name, built from a gain dict: (pose, reference, goal) -> twist
CORE = {
    "approx_linearization": lambda g, tol: (
        lambda pose, ref, goal: ApproximateLinearization(LinearizationGains(**g)).control(0.0, pose, ref)),
    "nonlinear": lambda g, tol: (
        lambda pose, ref, goal: NonlinearTracking(NonlinearGains(**g)).control(0.0, pose, ref)),
    "io_linearization": lambda g, tol: (
        lambda pose, ref, goal: IOLinearizationController(g["b"], IOLinearizationGains(g["k1"], g["k2"])).control(
            pose, _point_reference(ref))),
    "cartesian": lambda g, tol: (
        lambda pose, ref, goal: CartesianRegulator(CartesianGains(**g)).control(pose, goal)),
    "posture": lambda g, tol: (
        lambda pose, ref, goal: PostureRegulator(PostureGains(**g), tol.position, tol.heading).update(pose,
                                                                                                     goal).twist),
}


def inputs(name: str) -> list[tuple[Pose2D, RefSample | None, Pose2D | None]]:
    """(pose, reference, goal) triples for a controller: reference samples for tracking, goals for regulation."""
    if CONTROLLERS[name].needs == "reference":
        return [(p, s, None) for p in POSES for s in SAMPLES]
    return [(p, None, g) for p in POSES for g in GOALS]


def test_every_registry_controller_has_a_core_law_here_and_says_what_it_needs():
    assert set(CORE) == set(CONTROLLERS)
    assert TRACKING and REGULATION and set(TRACKING) | set(REGULATION) == set(CONTROLLERS)
    for name, spec in CONTROLLERS.items():
        assert spec.name == name
        assert make_controller(name).needs == spec.needs


def test_default_gains_are_the_figures_gains_11_14_to_11_20():
    """The registry's defaults are the gains of Figs. 11.14-11.17, 11.19, 11.20 (docs/control.md#controllers)."""
    figures = {
        "approx_linearization": {"zeta": 0.7, "a": 1.0, "v_bar": 0.05},  # Fig. 11.14
        "nonlinear": {"zeta": 0.7, "a": 1.0, "k2": 1.0},  # Fig. 11.15
        "io_linearization": {"b": 0.75, "k1": 2.0, "k2": 2.0},  # Fig. 11.16
        "cartesian": {"k1": 1.0, "k2": 3.0},  # Fig. 11.19
        "posture": {"k1": 1.0, "k2": 2.5, "k3": 3.0},  # Fig. 11.20
    }
    assert {name: spec.defaults for name, spec in CONTROLLERS.items()} == figures


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_registry_controller_with_default_gains_is_exactly_the_core_law_11_62_to_11_82(name):
    core = CORE[name](dict(CONTROLLERS[name].defaults), DEFAULT_TOLERANCES)
    controller = make_controller(name)
    for pose, ref, goal in inputs(name):
        command = controller.update(pose, ref, goal)
        assert command.twist == core(pose, ref, goal)
        assert all(math.isfinite(c) for c in command.twist)


OVERRIDES = [
    ("approx_linearization", {"zeta": 0.9, "a": 1.5}),
    ("nonlinear", {"k2": 3}),  # an int is a number too
    ("nonlinear", {"zeta": 0.5, "a": 2.0, "k2": 3.0}),
    ("io_linearization", {"b": -0.4, "k2": 0.5}),  # B behind the wheel axle
    ("cartesian", {"k2": 1.0}),
    ("posture", {"k1": 0.5, "k3": 5.0}),
]


@pytest.mark.parametrize(("name", "params"), OVERRIDES, ids=[f"{n}-{'-'.join(p)}" for n, p in OVERRIDES])
def test_gains_from_params_override_the_defaults(name, params):
    gains = {**CONTROLLERS[name].defaults, **{k: float(v) for k, v in params.items()}}
    core = CORE[name](gains, DEFAULT_TOLERANCES)
    default = CORE[name](dict(CONTROLLERS[name].defaults), DEFAULT_TOLERANCES)
    controller = make_controller(name, params)
    changed = 0
    for pose, ref, goal in inputs(name):
        twist = controller.update(pose, ref, goal).twist
        assert twist == core(pose, ref, goal)
        changed += twist != default(pose, ref, goal)
    assert changed > 0  # the override is not silently ignored


def test_nonlinear_k2_3_is_nonlinear_gains_k2_3_11_72():
    pose, ref = Pose2D(0.3, -0.2, 0.1), reference.circle().sample(0.0)  # e2 != 0: k2 matters in (11.72)
    twist = make_controller("nonlinear", {"k2": 3}).update(pose, ref, None).twist
    assert twist == NonlinearTracking(NonlinearGains(k2=3.0)).control(0.0, pose, ref)
    assert twist.omega != make_controller("nonlinear").update(pose, ref, None).twist.omega
    assert twist.v == make_controller("nonlinear").update(pose, ref, None).twist.v  # k2 only enters w (11.72)


# --- ControllerError ------------------------------------------------------------------------------------------------

def test_unknown_controller_name_is_refused_with_the_known_names():
    with pytest.raises(ControllerError) as info:
        make_controller("pid")
    message = str(info.value)
    assert "pid" in message
    for name in CONTROLLERS:
        assert name in message
    assert isinstance(info.value, PlanningError) and isinstance(info.value, ValueError)


@pytest.mark.parametrize(("name", "gain"), [("nonlinear", "v_bar"), ("approx_linearization", "k2"),
                                            ("posture", "K1"), ("io_linearization", "k3"), ("cartesian", "b")])
def test_unknown_gain_is_refused_with_the_known_gains(name, gain):
    with pytest.raises(ControllerError) as info:
        make_controller(name, {gain: 1.0})
    message = str(info.value)
    assert gain in message and name in message
    for known in CONTROLLERS[name].defaults:
        assert known in message


POSITIVE = [(name, key) for name, spec in CONTROLLERS.items() for key in spec.defaults
            if (name, key) != ("io_linearization", "b")]  # b only needs to be non-zero (B ahead or behind)


@pytest.mark.parametrize(("name", "gain"), POSITIVE, ids=[f"{n}-{k}" for n, k in POSITIVE])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_gain_is_refused(name, gain, value):
    with pytest.raises(ControllerError, match=gain):
        make_controller(name, {gain: value})


@pytest.mark.parametrize("value", ["abc", "2.0", math.nan, math.inf, -math.inf, True, False, None, [1.0]],
                         ids=repr)
@pytest.mark.parametrize("name", ["nonlinear", "posture"])
def test_non_finite_or_non_numeric_gain_is_refused(name, value):
    with pytest.raises(ControllerError, match="finite") as info:
        make_controller(name, {"k2": value})
    assert "k2" in str(info.value)


@pytest.mark.parametrize("b", [0.0, -0.0, 0])
def test_io_linearization_b_zero_is_refused_t_11_74_is_singular(b):
    with pytest.raises(ControllerError, match="b"):
        make_controller("io_linearization", {"b": b})
    make_controller("io_linearization", {"b": -0.2})  # behind the axle is fine


@pytest.mark.parametrize("name", TRACKING)
def test_tracking_controller_without_a_reference_sample_is_refused(name):
    with pytest.raises(ControllerError, match="reference"):
        make_controller(name).update(POSES[1], None, GOALS[1])


@pytest.mark.parametrize("name", REGULATION)
def test_regulator_without_a_goal_is_refused(name):
    with pytest.raises(ControllerError, match="goal"):
        make_controller(name).update(POSES[1], SAMPLES[0], None)


def test_approx_linearization_refuses_a_non_persistent_reference_11_69():
    controller = make_controller("approx_linearization")
    pose = Pose2D(0.1, 0.0, 0.0)
    slow = RefSample(Pose2D(0.0, 0.0, 0.0), 0.04, 0.2, 0.04, 0.0)  # |v_d| < v_bar = 0.05
    for ref in (slow, slow._replace(v=-0.04, xdot_d=-0.04), reference.spin((0.0, 0.0), 0.0, 0.5).sample(1.0)):
        with pytest.raises(NonPersistentReferenceError):
            controller.update(pose, ref, None)
        make_controller("nonlinear").update(pose, ref, None)  # the nonlinear law (11.71)(11.72) takes it
    # v_bar from params: a 0.1 m/s line is persistent for the default bound, not for v_bar = 0.2
    line = reference.line(speed=0.1).sample(1.0)
    controller.update(pose, line, None)
    with pytest.raises(NonPersistentReferenceError):
        make_controller("approx_linearization", {"v_bar": 0.2}).update(pose, line, None)


# --- Command.error: the error each figure plots ---------------------------------------------------------------------

@pytest.mark.parametrize("name", ["approx_linearization", "nonlinear"])
def test_tracking_command_error_is_the_cartesian_and_heading_error(name):
    # theta_d = 3, theta = -3: the heading error is wrapped, 2 pi - 6, not 6
    ref = RefSample(Pose2D(1.0, 2.0, 3.0), 0.5, 0.1, 0.5 * math.cos(3.0), 0.5 * math.sin(3.0))
    pose = Pose2D(0.0, 0.0, -3.0)
    command = make_controller(name).update(pose, ref, None)
    assert command.error == pytest.approx(math.hypot(1.0, 2.0), rel=1e-15)
    assert command.heading_error == pytest.approx(abs(wrap_angle(3.0 - -3.0)), rel=1e-12)
    assert command.heading_error < 1.0 and not command.arrived
    for pose in POSES:
        for ref in SAMPLES:
            command = make_controller(name).update(pose, ref, None)
            assert command.error == pytest.approx(math.hypot(ref.x_d - pose.x, ref.y_d - pose.y), rel=1e-15)
            assert command.heading_error == pytest.approx(abs(wrap_angle(ref.theta_d - pose.theta)), abs=1e-15)
            assert 0.0 <= command.heading_error <= math.pi and command.arrived is False


@pytest.mark.parametrize("b", [0.75, 0.2, -0.4])
def test_io_linearization_command_error_is_the_error_of_point_b_11_74(b):
    controller = make_controller("io_linearization", {"b": b})
    pose = Pose2D(0.5, -1.0, math.pi / 2)
    bx, by = pose.x + b * math.cos(pose.theta), pose.y + b * math.sin(pose.theta)
    on_b = RefSample(Pose2D(bx, by, 0.0), 1.0, 0.0, 1.0, 0.0)  # the reference sits on B, not on the contact point
    command = controller.update(pose, on_b, None)
    assert command.error == pytest.approx(0.0, abs=1e-15)
    assert command.heading_error == 0.0 and command.arrived is False
    assert command.twist == pytest.approx(_io_twist(b, pose, on_b))
    off = on_b._replace(pose=Pose2D(bx + 0.3, by - 0.4, 0.0))
    assert controller.update(pose, off, None).error == pytest.approx(0.5, rel=1e-12)
    for pose in POSES:
        for ref in SAMPLES:
            px, py = point_b(pose, b)
            assert controller.update(pose, ref, None).error == pytest.approx(math.hypot(ref.x_d - px, ref.y_d - py))


def _io_twist(b: float, pose: Pose2D, ref: RefSample) -> Twist2D:
    return IOLinearizationController(b, IOLinearizationGains(2.0, 2.0)).control(pose, _point_reference(ref))


@pytest.mark.parametrize("name", REGULATION)
def test_regulator_command_error_is_the_distance_to_the_goal(name):
    for goal in GOALS:
        for pose in POSES:
            command = make_controller(name).update(pose, None, goal)
            assert command.error == pytest.approx(math.hypot(goal.x - pose.x, goal.y - pose.y), rel=1e-15)
            expected_heading = abs(wrap_angle(goal.theta - pose.theta)) if name == "posture" else 0.0
            assert command.heading_error == pytest.approx(expected_heading, abs=1e-15)


def _near(goal: Pose2D, distance: float, heading: float, direction: float = 2.0) -> Pose2D:
    """A pose `distance` from the goal (towards `direction`), its heading `heading` off the goal's."""
    return Pose2D(goal.x + distance * math.cos(direction), goal.y + distance * math.sin(direction),
                  goal.theta + heading)


TOLERANCES = Tolerances(0.05, math.radians(5.0))
GOAL = Pose2D(1.0, -2.0, 0.3)


def test_cartesian_arrives_inside_the_tolerance_holds_still_and_leaves_beyond_twice_it_11_78_11_79():
    tol = TOLERANCES.position
    controller = make_controller("cartesian", None, TOLERANCES)
    core = CartesianRegulator(CartesianGains(1.0, 3.0))

    def step(distance: float, heading: float = 1.0):
        pose = _near(GOAL, distance, heading)  # the heading is ignored by Cartesian regulation
        command = controller.update(pose, None, GOAL)
        assert command.error == pytest.approx(distance, rel=1e-9)
        if command.arrived:
            assert command.twist == Twist2D(0.0, 0.0)
        else:
            assert command.twist == core.control(pose, GOAL) and command.twist != Twist2D(0.0, 0.0)
        return command.arrived

    assert not step(1.5 * tol)  # approaching, not yet inside
    assert step(0.5 * tol, heading=3.0)  # inside the position tolerance: arrived, whatever the heading
    assert step(1.5 * tol) and step(1.9 * tol)  # hysteresis: pushed out, but less than twice the tolerance
    assert not step(2.1 * tol)  # beyond twice the tolerance: regulating again
    assert not step(1.5 * tol)  # and the tolerance is back to 1x
    assert step(0.5 * tol)
    controller.reset()
    assert not step(1.5 * tol)  # reset() forgets the arrival


def test_posture_arrives_inside_both_tolerances_holds_still_and_leaves_beyond_twice_either_11_80_11_82():
    pos, head = TOLERANCES
    controller = make_controller("posture", None, TOLERANCES)
    core = PostureRegulator(PostureGains(1.0, 2.5, 3.0), pos, head)

    def step(distance: float, heading: float):
        pose = _near(GOAL, distance, heading)
        command = controller.update(pose, None, GOAL)
        assert command.error == pytest.approx(distance, rel=1e-9)
        assert command.heading_error == pytest.approx(abs(heading), rel=1e-9)
        if command.arrived:
            assert command.twist == Twist2D(0.0, 0.0)
        else:
            core.reset()
            assert command.twist == core.update(pose, GOAL).twist and command.twist != Twist2D(0.0, 0.0)
        return command.arrived

    assert not step(1.5 * pos, 0.5 * head)
    assert not step(0.5 * pos, 1.5 * head)  # inside in position, not in heading
    assert step(0.5 * pos, -0.5 * head)  # inside both
    assert step(1.9 * pos, 1.9 * head)  # hysteresis on both
    assert not step(2.1 * pos, 0.5 * head)  # pushed out in position
    assert not step(1.5 * pos, 0.5 * head)
    assert step(0.5 * pos, 0.5 * head)
    assert not step(0.5 * pos, 2.1 * head)  # pushed out in heading
    assert step(0.5 * pos, 0.5 * head)
    controller.reset()
    assert not step(1.5 * pos, 0.5 * head)  # reset() forgets the arrival


def test_default_tolerances_are_used_when_none_are_given():
    pos, head = DEFAULT_TOLERANCES
    for name in REGULATION:
        controller = make_controller(name)
        assert controller.update(_near(GOAL, 0.5 * pos, 0.5 * head), None, GOAL).arrived
        controller.reset()
        assert not controller.update(_near(GOAL, 1.5 * pos, 0.5 * head), None, GOAL).arrived
    for name in TRACKING:  # tracking controllers never arrive, even on the reference
        ref = SAMPLES[0]
        pose = ref.pose if name != "io_linearization" else _near(ref.pose, 0.75, 0.0, ref.theta_d + math.pi)
        command = make_controller(name).update(pose, ref, None)
        assert command.error == pytest.approx(0.0, abs=1e-12) and not command.arrived


# --- control's sampling of a served trajectory: q_d(t), (v_d, w_d) and (x_d', y_d') of (11.57) at an odometry stamp ---

def test_a_planned_trajectory_is_sampled_at_the_odometry_stamp_and_rests_at_both_ends():
    ref = reference.circle()
    t = np.linspace(0.0, 10.0, 1001)
    samples = [ref.sample(float(k)) for k in t]
    traj = Trajectory(t, np.array([q.x_d for q in samples]), np.array([q.y_d for q in samples]),
                      np.unwrap([q.theta_d for q in samples]), np.array([q.v for q in samples]),
                      np.array([q.w for q in samples]))
    t0 = 1_700_000_000.25
    planned = Planned(int(t0 * 1e9), t0, reference.from_trajectory(traj))
    # on the samples the interpolation is exact; an epoch-sized stamp resolves 0.24 us, 0.24 um at 1 m/s
    for s in (0.0, 0.01, 3.3, 9.99):
        got, expected = planned.sample(t0 + s), ref.sample(s)
        assert got.pose.x == pytest.approx(expected.x_d, abs=1e-6)
        assert got.pose.y == pytest.approx(expected.y_d, abs=1e-6)
        assert abs(wrap_angle(got.theta_d - expected.theta_d)) < 1e-6
        assert (got.v, got.w, got.xdot_d, got.ydot_d) == pytest.approx(
            (expected.v, expected.w, expected.xdot_d, expected.ydot_d), abs=1e-6)  # (11.57)
    assert planned.sample(t0 + 3.3).pose.x != pytest.approx(planned.sample(t0 + 3.4).pose.x, abs=1e-3)
    before, after = planned.sample(t0 - 2.0), planned.sample(t0 + 12.0)
    assert (before.v, before.w, after.v, after.w) == (0.0, 0.0, 0.0, 0.0)
    assert before.pose == traj.pose(0.0) and after.pose == traj.pose(10.0)


# --- Trajectory.from_poses: a received path back into a trajectory ------------------------------------------------

STAMP_DT = 0.02  # [s]
T0 = 5.0  # [s]: the received stamps do not start at zero; the trajectory's time does


def rebuilt(ref, duration: float) -> tuple[Trajectory, np.ndarray]:
    stamps = T0 + STAMP_DT * np.arange(round(duration / STAMP_DT) + 1)
    samples = [ref.sample(float(t)) for t in stamps]
    traj = Trajectory.from_poses(stamps, np.array([s.x_d for s in samples]), np.array([s.y_d for s in samples]),
                                 np.array([s.theta_d for s in samples]))
    return traj, stamps


@pytest.mark.parametrize("k", [0, 1], ids=["forward", "backward"])
def test_from_poses_rebuilds_a_circle_within_1e_4_m_between_samples_and_its_inputs(k):
    radius, omega = 3.0, 1.0 / 3.0
    ref = reference.circle(radius=radius, omega=omega, k=k)
    duration = 2 * math.pi / omega + 1.0  # a whole lap: theta_d wraps on the way
    traj, stamps = rebuilt(ref, duration)
    assert traj.t[0] == 0.0 and traj.duration == pytest.approx(stamps[-1] - stamps[0])
    for tau in np.linspace(0.0, traj.duration, 1237):  # mostly between samples
        got, want = traj.pose(float(tau)), ref.sample(T0 + float(tau)).pose
        assert math.hypot(got.x - want.x, got.y - want.y) < 1e-4
        assert abs(wrap_angle(got.theta - want.theta)) < 1e-9
    sign = -1.0 if k else 1.0
    np.testing.assert_allclose(traj.v, sign * radius * omega, atol=1e-4)
    assert np.all(np.sign(traj.v) == sign)  # backward reference: negative v
    np.testing.assert_allclose(traj.w, omega, rtol=1e-9)


@pytest.mark.parametrize("stamps", [[0.0, 0.02, 0.02, 0.06], [0.0, 0.04, 0.02, 0.06], [1.0, 0.0], [3.0], []],
                         ids=["repeated", "decreasing", "backwards", "single", "empty"])
def test_from_poses_refuses_stamps_that_do_not_increase(stamps):
    n = len(stamps)
    with pytest.raises(ValueError, match="increasing"):
        Trajectory.from_poses(np.array(stamps), np.linspace(0.0, 1.0, n), np.zeros(n), np.zeros(n))
