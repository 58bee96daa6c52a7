"""Pure physics of the emulator: motor + PI, stiction, encoder counts and PLL, watchdog, vehicle plant (11.14)."""

from __future__ import annotations

import math

import pytest

from firmware_emu.encoder import Encoder, angle_to_counts, wrap_int32
from firmware_emu.motor import Motor, MotorParams, VelocityPI, effective_inertia, step_shaft
from firmware_emu.plant import Plant
from firmware_emu.watchdog import Watchdog
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, wrap_angle
from trundle.config import Config, OdriveConfig
from trundle.odrive import protocol

DT = 1e-3
TAU = 2.0 * math.pi


@pytest.fixture
def cfg() -> Config:
    return Config()


@pytest.fixture
def params(cfg: Config) -> MotorParams:
    return MotorParams.from_config(cfg)


# ---- motor -----------------------------------------------------------------------------------------------------


def test_effective_inertia_reflects_half_the_mass_through_the_gear(cfg: Config) -> None:
    emu, robot = cfg.emulator, cfg.robot
    j = effective_inertia(emu.rotor_inertia, emu.robot_mass, robot.wheel_radius, robot.gear_ratio)
    # Energy check: J omega^2 / 2 = rotor + half the robot translating at v = r omega / N.
    omega = 37.0
    v = robot.wheel_radius * omega / robot.gear_ratio
    energy = 0.5 * emu.rotor_inertia * omega**2 + 0.5 * (emu.robot_mass / 2) * v**2
    assert 0.5 * j * omega**2 == pytest.approx(energy, rel=1e-12)
    assert MotorParams.from_config(cfg).inertia == j


def _pi_step_response(params: MotorParams, cfg: Config, setpoint: float, limit: float, seconds: float):
    """Closed loop on the true shaft speed; returns (times, speeds, currents)."""
    motor = Motor(params)
    pi = VelocityPI(cfg.emulator.vel_gain, cfg.emulator.vel_integrator_gain)
    times, speeds, currents = [], [], []
    for k in range(1, round(seconds / DT) + 1):
        current = pi.update(setpoint - motor.omega, DT, limit)
        motor.step(current, DT)
        times.append(k * DT)
        speeds.append(motor.omega)
        currents.append(current)
    return times, speeds, currents


def test_step_response_reaches_setpoint_within_current_limit(params: MotorParams, cfg: Config) -> None:
    setpoint = TAU * 10.0  # 10 motor turns/s
    limit = cfg.emulator.current_limit
    times, speeds, currents = _pi_step_response(params, cfg, setpoint, limit, 1.0)
    assert max(abs(i) for i in currents) <= limit
    assert currents[0] == limit  # a big step saturates: the limit is really what shapes the start
    # While saturated, the acceleration is the one the limited torque allows: (Kt I_max - tau_c - b omega) / J.
    k = 10
    expected = (params.torque_constant * limit - params.coulomb_friction - params.viscous_friction * speeds[k]) \
        / params.inertia
    assert (speeds[k + 1] - speeds[k]) / DT == pytest.approx(expected, rel=1e-3)
    settled = [w for t, w in zip(times, speeds, strict=True) if t >= 0.3]
    assert all(abs(w - setpoint) < 0.01 * setpoint for w in settled)
    assert speeds[-1] == pytest.approx(setpoint, rel=1e-4)
    assert max(speeds) < 1.02 * setpoint  # anti-windup: the saturated start does not wind up into an overshoot
    # Steady state: the current holds friction, Kt I = b omega + tau_c.
    hold = (params.viscous_friction * setpoint + params.coulomb_friction) / params.torque_constant
    assert currents[-1] == pytest.approx(hold, rel=1e-3)


def test_lower_current_limit_is_respected_and_slows_the_rise(params: MotorParams, cfg: Config) -> None:
    setpoint = TAU * 10.0
    _, fast, _ = _pi_step_response(params, cfg, setpoint, cfg.emulator.current_limit, 0.3)
    _, slow, currents = _pi_step_response(params, cfg, setpoint, 1.0, 0.3)
    assert max(abs(i) for i in currents) <= 1.0
    assert slow[49] < fast[49]


def test_pi_anti_windup_bounds_the_integrator_and_recovers_at_once() -> None:
    pi = VelocityPI(kp=0.8, ki=25.0)
    for _ in range(10_000):  # 10 s of a large error that the limit cannot remove
        assert pi.update(100.0, DT, 2.0) == 2.0
    assert pi.integrator == 0.0  # saturated by the P term alone: nothing was integrated
    pi.integrator = 1.5
    for _ in range(1000):
        pi.update(100.0, DT, 2.0)
    assert pi.integrator == 1.5
    out = pi.update(-5.0, DT, 2.0)  # the error reverses: the output must leave saturation immediately
    assert out < 2.0


def test_coasting_motor_stops_exactly_and_stays_stopped(params: MotorParams) -> None:
    omega0 = 50.0
    motor = Motor(params, omega=omega0)
    stop_step = None
    for k in range(1, 10_001):
        motor.step(0.0, DT)
        assert motor.omega >= 0.0  # friction never reverses the shaft
        if motor.omega == 0.0:
            stop_step = k
            break
    assert stop_step is not None
    # J domega/dt = -b omega - tau_c stops in t = (J/b) ln(1 + b omega0 / tau_c).
    j, b, tc = params.inertia, params.viscous_friction, params.coulomb_friction
    t_stop = (j / b) * math.log(1.0 + b * omega0 / tc)
    assert stop_step * DT == pytest.approx(t_stop, abs=2 * DT)
    angle = motor.angle
    for _ in range(1000):  # no chatter: exactly at rest, angle frozen
        motor.step(0.0, DT)
        assert motor.omega == 0.0
        assert motor.angle == angle


def test_stiction_holds_below_breakaway_and_releases_above(params: MotorParams) -> None:
    breakaway = params.coulomb_friction / params.torque_constant  # [A]
    held = Motor(params)
    for _ in range(1000):
        held.step(0.95 * breakaway, DT)
    assert held.omega == 0.0 and held.angle == 0.0
    moving = Motor(params)
    for _ in range(100):
        moving.step(1.05 * breakaway, DT)
    assert moving.omega > 0.0 and moving.angle > 0.0
    backwards = Motor(params)
    for _ in range(100):
        backwards.step(-1.05 * breakaway, DT)
    assert backwards.omega < 0.0


def test_step_shaft_is_deterministic_and_pure(params: MotorParams) -> None:
    assert step_shaft(3.0, 1.0, 2.0, DT, params) == step_shaft(3.0, 1.0, 2.0, DT, params)


def test_motor_step_is_step_shaft_bit_for_bit(params: MotorParams) -> None:
    """Motor.step computes its per-dt terms once; the result must still be step_shaft's, to the last bit."""
    motor, omega, angle = Motor(params), 0.0, 0.0
    for k in range(3000):
        current = 8.0 * math.sin(k / 97.0) + (0.3 if k % 7 else -0.2)  # through breakaway and sticking, both ways
        dt = DT if k < 2000 else 2 * DT  # a new dt is taken up at once
        motor.step(current, dt)
        omega, angle = step_shaft(omega, angle, current, dt, params)
        assert (motor.omega, motor.angle) == (omega, angle)


# ---- encoder -------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.5, -0.5, TAU, -TAU, 123.456, -9876.54321, 1.0e6])
def test_counts_are_exact_ints_consistent_with_the_angle(angle: float, cfg: Config) -> None:
    cpr = cfg.robot.encoder_cpr
    enc = Encoder(cpr, cfg.emulator.encoder_bandwidth)
    enc.update(angle, DT)
    assert type(enc.counts) is int
    assert enc.counts <= angle / TAU * cpr < enc.counts + 1
    assert 0 <= enc.count_in_cpr < cpr
    assert enc.count_in_cpr == enc.counts % cpr
    assert (enc.counts - enc.count_in_cpr) % cpr == 0


def test_shadow_count_wraps_like_an_int32(cfg: Config) -> None:
    cpr = cfg.robot.encoder_cpr
    assert wrap_int32(2**31 - 1) == 2**31 - 1
    assert wrap_int32(2**31) == -(2**31)
    assert wrap_int32(-(2**31) - 1) == 2**31 - 1
    assert wrap_int32(5 * 2**32 + 7) == 7
    enc = Encoder(cpr, cfg.emulator.encoder_bandwidth)
    angle = (2**31 + 5.5) / cpr * TAU  # just past the int32 maximum
    enc.update(angle, DT)
    assert enc.counts == angle_to_counts(angle, cpr) > 2**31 - 1
    assert enc.shadow_count == enc.counts - 2**32
    assert -(2**31) <= enc.shadow_count < 0
    assert enc.count_in_cpr == enc.counts % cpr
    # The wrapped value fits the DBC's signed 32-bit signal.
    _, data = protocol.encode(0, protocol.Cmd.GET_ENCODER_COUNT, Shadow_Count=enc.shadow_count,
                              Count_In_CPR=enc.count_in_cpr)
    assert int.from_bytes(data[:4], "little", signed=True) == enc.shadow_count


def test_pll_gains_and_substeps_keep_the_discrete_loop_stable(cfg: Config) -> None:
    bw = cfg.emulator.encoder_bandwidth
    enc = Encoder(cfg.robot.encoder_cpr, bw)
    assert enc.pll_kp == 2 * bw and enc.pll_ki == pytest.approx(0.25 * enc.pll_kp**2)
    n = enc.substeps(1.0 / cfg.emulator.rate_hz)
    assert enc.pll_kp * (1.0 / cfg.emulator.rate_hz) / n <= 0.5


@pytest.mark.parametrize("speed", [7.3, -2.25, 0.4])
def test_pll_converges_to_the_true_speed(speed: float, cfg: Config) -> None:
    cpr = cfg.robot.encoder_cpr
    enc = Encoder(cpr, cfg.emulator.encoder_bandwidth)
    quantum = enc.pll_ki * DT / enc.substeps(DT) / cpr  # the PLL's velocity resolution [turns/s]
    vels, errs = [], []
    for k in range(1, 601):
        enc.update(TAU * speed * k * DT, DT)
        if k > 100:
            vels.append(enc.vel_estimate)
            errs.append(enc.pos_estimate - speed * k * DT)
    assert all(abs(v - speed) <= 2 * quantum for v in vels)
    assert sum(vels) / len(vels) == pytest.approx(speed, rel=2e-3)
    assert max(abs(e) for e in errs) < 3.0 / cpr  # position within a few counts


def test_pll_reports_exact_zero_at_rest(cfg: Config) -> None:
    enc = Encoder(cfg.robot.encoder_cpr, cfg.emulator.encoder_bandwidth, angle=1.234)
    for _ in range(100):
        enc.update(1.234, DT)
    assert enc.vel_estimate == 0.0
    assert enc.counts == 0


def test_power_on_restarts_counts_at_zero(cfg: Config) -> None:
    enc = Encoder(cfg.robot.encoder_cpr, cfg.emulator.encoder_bandwidth)
    enc.update(10.0, DT)
    assert enc.counts > 0
    enc.power_on(10.0)
    assert enc.counts == 0 and enc.pos_estimate == 0.0
    enc.update(10.0 + TAU, DT)
    cpr = cfg.robot.encoder_cpr
    assert enc.counts == angle_to_counts(10.0 + TAU, cpr) - angle_to_counts(10.0, cpr)
    assert abs(enc.counts - cpr) <= 1


# ---- watchdog ------------------------------------------------------------------------------------------------------


def test_watchdog_expires_only_after_the_timeout_without_feed() -> None:
    wd = Watchdog()
    assert wd.timeout == OdriveConfig().watchdog_timeout
    assert not wd.expired(100.0)  # never fed: not armed
    wd.feed(1.0)
    assert not wd.expired(1.0 + 0.9 * wd.timeout)
    assert wd.expired(1.0 + 1.1 * wd.timeout)
    wd.feed(1.0 + 1.1 * wd.timeout)
    assert not wd.expired(1.0 + 1.5 * wd.timeout)
    wd.disarm()
    assert not wd.expired(1e9)
    with pytest.raises(ValueError):
        Watchdog(0.0)


# ---- plant (11.14) -----------------------------------------------------------------------------------------------


def _drive_plant(plant: Plant, motor_left: float, motor_right: float, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        plant.advance(motor_left * DT, motor_right * DT, motor_left, motor_right)


def test_equal_wheel_speeds_drive_straight(cfg: Config) -> None:
    r, n = cfg.robot.wheel_radius, cfg.robot.gear_ratio
    plant = Plant.from_config(cfg)
    motor = 60.0  # rad/s at both motors
    _drive_plant(plant, motor, motor, 2.0)
    wheel_angle = motor / n * 2.0
    assert plant.pose.x == pytest.approx(r * wheel_angle, rel=1e-9)
    assert plant.pose.y == pytest.approx(0.0, abs=1e-12)
    assert plant.pose.theta == pytest.approx(0.0, abs=1e-12)
    assert plant.twist.v == pytest.approx(r * motor / n)
    assert plant.twist.omega == pytest.approx(0.0, abs=1e-12)


def test_opposite_wheel_speeds_spin_in_place(cfg: Config) -> None:
    r, d, n = cfg.robot.wheel_radius, cfg.robot.wheel_separation, cfg.robot.gear_ratio
    plant = Plant.from_config(cfg)
    motor = 30.0
    seconds = 1.5
    _drive_plant(plant, -motor, motor, seconds)  # right forward, left back: counter-clockwise
    omega_r, omega_l = motor / n, -motor / n
    omega = r * (omega_r - omega_l) / d  # (11.14)
    assert plant.pose.x == pytest.approx(0.0, abs=1e-12)
    assert plant.pose.y == pytest.approx(0.0, abs=1e-12)
    assert plant.pose.theta == pytest.approx(wrap_angle(omega * seconds), abs=1e-9)
    assert plant.twist.v == pytest.approx(0.0, abs=1e-12)
    assert plant.twist.omega == pytest.approx(omega)


def test_unequal_wheel_speeds_follow_the_exact_circle(cfg: Config) -> None:
    r, d, n = cfg.robot.wheel_radius, cfg.robot.wheel_separation, cfg.robot.gear_ratio
    plant = Plant(DiffDrive(r, d), n, pose=Pose2D(1.0, -2.0, 0.3))
    ml, mr = 40.0, 70.0
    t = 3.0
    _drive_plant(plant, ml, mr, t)
    v = r * (mr / n + ml / n) / 2
    w = r * (mr / n - ml / n) / d
    # Closed-form solution of the unicycle (11.13) for constant v, omega.
    th = 0.3 + w * t
    x = 1.0 + v / w * (math.sin(th) - math.sin(0.3))
    y = -2.0 - v / w * (math.cos(th) - math.cos(0.3))
    assert plant.pose.x == pytest.approx(x, abs=1e-9)
    assert plant.pose.y == pytest.approx(y, abs=1e-9)
    assert plant.pose.theta == pytest.approx(wrap_angle(th), abs=1e-9)


@pytest.mark.parametrize("dtheta_per_step", [3e-7, 9.9e-7, 1.01e-6, 4e-6, 1e-3])
def test_turns_on_either_side_of_the_straight_step_threshold_follow_the_circle(dtheta_per_step: float,
                                                                               cfg: Config) -> None:
    """The plant integrates a step as a chord below 1e-6 rad of heading change and as an arc above: on both sides it
    must stay on the closed-form circle of (11.13), x = x0 + (v / w)(sin th - sin th0), y = y0 - (v / w)(cos th - cos
    th0), to far better than the 0.1 mm the odometry checks resolve."""
    r, d, n = cfg.robot.wheel_radius, cfg.robot.wheel_separation, cfg.robot.gear_ratio
    plant = Plant(DiffDrive(r, d), n, pose=Pose2D(-0.4, 0.7, -2.0))
    ml = 50.0
    # w DT = r (mr - ml) / (N d) DT = dtheta_per_step
    mr = ml + dtheta_per_step * n * d / (r * DT)
    t = 20.0
    _drive_plant(plant, ml, mr, t)
    v, w = r * (mr + ml) / (2 * n), r * (mr - ml) / (n * d)
    th = -2.0 + w * t
    assert plant.pose.x == pytest.approx(-0.4 + v / w * (math.sin(th) - math.sin(-2.0)), abs=1e-9)
    assert plant.pose.y == pytest.approx(0.7 - v / w * (math.cos(th) - math.cos(-2.0)), abs=1e-9)
    assert plant.pose.theta == pytest.approx(wrap_angle(th), abs=1e-9)


def test_mirrored_mount_reverses_that_wheel(cfg: Config) -> None:
    r, d, n = cfg.robot.wheel_radius, cfg.robot.wheel_separation, cfg.robot.gear_ratio
    plant = Plant(DiffDrive(r, d), n, left_direction=-1, right_direction=1)
    _drive_plant(plant, 20.0, 20.0, 1.0)  # same motor speed, mirrored left: spin in place counter-clockwise
    assert plant.wheels.left == pytest.approx(-20.0 / n)
    assert plant.pose.x == pytest.approx(0.0, abs=1e-12)
    assert plant.twist.omega == pytest.approx(2 * r * (20.0 / n) / d)
    mirrored = Plant(DiffDrive(r, d), n, left_direction=-1, right_direction=1)
    _drive_plant(mirrored, -20.0, 20.0, 1.0)  # opposite motor speeds on a mirrored robot: straight ahead
    assert mirrored.pose.theta == pytest.approx(0.0, abs=1e-12)
    assert mirrored.pose.x == pytest.approx(r * 20.0 / n * 1.0, rel=1e-9)
