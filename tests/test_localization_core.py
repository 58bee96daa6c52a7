"""LocalizationCore in-process, Ticks -> Odometry: known wheel motions against the closed forms of (11.14) and the
exact integration of (11.13), the phase lock to the encoder stream, the motor mount direction, refused input, and
determinism in the messages alone."""

from __future__ import annotations

import math

import pytest

from stack.localization import LocalizationCore
from trundle import msgs, topics
from trundle.config import Config, load_config
from trundle.fast_cdr import Ticks
from trundle.transport import Counter

T0_NS = 1_700_000_000_000_000_000  # an epoch-sized stamp, as on the bus [ns]
PERIOD_NS = 10_000_000  # the 100 Hz encoder stream [ns]


def ticks(k: int, left: int, right: int, names: tuple[str, ...] = topics.WHEEL_JOINTS, cpt: float = 0.0) -> Ticks:
    """The k-th ticks message of a 100 Hz stream, raw (motor-side) shadow counts."""
    counts = {"left_wheel_joint": left, "right_wheel_joint": right}
    return Ticks(T0_NS + k * PERIOD_NS, list(names), tuple(counts.get(n, 0) for n in names), (0,) * len(names),
                 (cpt,) * len(names) if cpt else ())


def pose_of(payload: bytes | None) -> tuple[float, float, float, int]:
    assert payload is not None
    odom = msgs.decode(payload, msgs.ODOMETRY)
    return (*msgs.pose_xytheta(odom.pose.pose), msgs.to_nanoseconds(odom.header.stamp))


def drive(core: LocalizationCore, steps: list[tuple[int, int]]) -> list[bytes | None]:
    return [core.on_ticks(ticks(k, left, right)) for k, (left, right) in enumerate(steps)]


@pytest.fixture
def cfg() -> Config:
    return load_config(None, [])


def test_equal_counts_drive_straight_by_the_rolled_arc(cfg: Config) -> None:
    """Both wheels turned n counts: x = 2 pi r n / counts_per_wheel_turn (11.14), no turn, stamped with the ticks."""
    core = LocalizationCore(cfg, Counter())
    n = 4096
    out = drive(core, [(0, 0), (n, n)])
    x, y, theta, stamp_ns = pose_of(out[-1])
    r, cpt = cfg.robot.wheel_radius, cfg.robot.counts_per_wheel_turn
    assert x == pytest.approx(2 * math.pi * r * n / cpt, rel=1e-12)
    assert y == 0.0 and theta == 0.0
    assert stamp_ns == T0_NS + PERIOD_NS  # the message's time, no clock


def test_opposite_counts_turn_in_place_by_2r_dphi_over_d(cfg: Config) -> None:
    """Right forward, left back by the same angle dphi: dtheta = r (dphi_R - dphi_L) / d (11.14), no translation."""
    core = LocalizationCore(cfg, Counter())
    n = 1000
    x, y, theta, _ = pose_of(drive(core, [(0, 0), (-n, n)])[-1])
    dphi = 2 * math.pi * n / cfg.robot.counts_per_wheel_turn
    assert theta == pytest.approx(2 * cfg.robot.wheel_radius * dphi / cfg.robot.wheel_separation, rel=1e-12)
    assert abs(x) < 1e-15 and abs(y) < 1e-15


def test_a_constant_wheel_speed_pair_stays_on_the_closed_form_circle(cfg: Config) -> None:
    """Wheel increments constant per step: the exact integration of (11.13) lands on the circle of radius v / omega
    through the start, x = (v / w) sin(theta), y = (v / w)(1 - cos(theta)), at every step, to rounding."""
    core = LocalizationCore(cfg, Counter())
    dl, dr = 30, 50  # counts per 10 ms
    steps = [(k * dl, k * dr) for k in range(200)]
    out = drive(core, steps)
    r, d, cpt = cfg.robot.wheel_radius, cfg.robot.wheel_separation, cfg.robot.counts_per_wheel_turn
    ds = r * math.pi * (dl + dr) / cpt  # per step [m]
    dth = 2 * r * math.pi * (dr - dl) / (cpt * d)  # per step [rad]
    for k in (1, 57, 199):
        x, y, theta, _ = pose_of(out[k])
        th = k * dth
        assert theta == pytest.approx(math.remainder(th, math.tau), abs=1e-12)
        assert x == pytest.approx((ds / dth) * math.sin(th), abs=1e-12)
        assert y == pytest.approx((ds / dth) * (1 - math.cos(th)), abs=1e-12)


def test_the_mount_direction_makes_a_mirrored_motor_count_forward() -> None:
    """A left motor mounted mirrored counts down as the wheel rolls forward: the same straight line comes out."""
    mirrored = LocalizationCore(load_config(None, ["robot.left.direction=-1"]), Counter())
    plain = LocalizationCore(load_config(None, []), Counter())
    assert pose_of(drive(mirrored, [(0, 0), (-500, 500)])[-1]) == pose_of(drive(plain, [(0, 0), (500, 500)])[-1])


def test_odometry_goes_out_on_the_first_ticks_of_each_period_and_every_ticks_message_is_integrated() -> None:
    """localization.rate_hz = 50 on a 100 Hz stream: every other ticks message publishes, phase-locked to the stamps,
    and what it publishes includes the ticks in between (the same pose as at 100 Hz)."""
    slow = LocalizationCore(load_config(None, ["localization.rate_hz=50"]), Counter())
    full = LocalizationCore(load_config(None, []), Counter())
    steps = [(k * 40, k * 45) for k in range(10)]
    slow_out, full_out = drive(slow, steps), drive(full, steps)
    published = [k for k, o in enumerate(slow_out) if o is not None]
    assert published == [0, 2, 4, 6, 8]
    assert all(o is not None for o in full_out)
    for k in published:
        assert slow_out[k] == full_out[k]


def test_ticks_without_the_wheel_joints_or_out_of_order_are_refused_and_counted(cfg: Config) -> None:
    counters = Counter()
    core = LocalizationCore(cfg, counters)
    before = core.on_ticks(ticks(1, 100, 100))
    assert core.on_ticks(ticks(2, 900, 900, names=("left_wheel_joint", "caster"))) is None
    assert counters.get("bad_ticks") == 1
    assert core.on_ticks(ticks(0, 900, 900)) is None  # stamped before the last one integrated
    assert counters.get("out_of_order") == 1
    assert core.output() == before  # neither moved the pose nor its stamp


def test_ticks_that_report_another_resolution_are_counted_as_a_config_mismatch(cfg: Config) -> None:
    counters = Counter()
    core = LocalizationCore(cfg, counters)
    core.on_ticks(ticks(0, 0, 0, cpt=cfg.robot.counts_per_wheel_turn * 2))
    assert counters.get("cpr_mismatch") == 1


def test_nothing_is_published_before_the_first_ticks_and_the_same_ticks_give_the_same_bytes(cfg: Config) -> None:
    a, b = LocalizationCore(cfg, Counter()), LocalizationCore(cfg, Counter())
    assert a.output() is None
    steps = [(k * k, 3 * k) for k in range(50)]
    assert drive(a, steps) == drive(b, steps)
