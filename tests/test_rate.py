"""Absolute-deadline scheduling: no drift over many periods, overruns counted and skipped deadlines realigned."""

import pytest

from trundle.rate import FixedRate


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt


def test_no_drift_with_work_jitter():
    clock = FakeClock()
    rate = FixedRate(100.0, clock=clock, sleep=clock.sleep)
    for k in range(1000):
        clock.t += 0.001 + 0.006 * (k % 3 == 0)  # work of 1-7 ms, always below the 10 ms period
        assert rate.sleep() == 0
    assert clock.t == pytest.approx(100.0 + 1000 * 0.01, abs=1e-9)
    assert rate.overruns == 0


def test_overrun_is_counted_and_realigned_to_the_grid():
    clock = FakeClock()
    rate = FixedRate(100.0, clock=clock, sleep=clock.sleep)
    clock.t += 0.025  # work of 25 ms: deadlines at 10 and 20 ms are missed
    skipped = rate.sleep()
    assert skipped == 2
    assert rate.overruns == 1 and rate.missed == 2
    assert clock.t == pytest.approx(100.03, abs=1e-12)  # next grid point, not 25 ms + 10 ms
    clock.t += 0.001
    assert rate.sleep() == 0
    assert clock.t == pytest.approx(100.04, abs=1e-12)


def test_rate_must_be_positive():
    with pytest.raises(ValueError):
        FixedRate(0.0)
