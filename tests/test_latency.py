"""trundle.latency: the per-stage ring of latency samples, its percentiles and overruns."""

from __future__ import annotations

import math
import tracemalloc

import pytest

from trundle.latency import LatencyStats, percentile, summary, unpack


def test_the_ring_keeps_the_newest_samples_in_order_and_counts_what_it_dropped():
    stats = LatencyStats("stage", budget=0.5, capacity=4)
    assert stats.samples() == [] and stats.evicted == 0
    for k in range(3):
        stats.add(0.1 * k, at=100.0 + k)
    assert stats.samples() == [(100.0, 0.0), (101.0, 0.1), (102.0, 0.2)]
    for k in range(3, 10):
        stats.add(0.1 * k, at=100.0 + k)
    assert [at for at, _lat in stats.samples()] == [106.0, 107.0, 108.0, 109.0]  # wrapped: the newest 4, oldest first
    assert stats.samples(since=107.5) == [(108.0, pytest.approx(0.8)), (109.0, pytest.approx(0.9))]
    assert (stats.count, stats.evicted, stats.overruns) == (10, 6, 4)  # 0.6 .. 0.9 are over the 0.5 s budget
    with pytest.raises(ValueError):
        LatencyStats("stage", capacity=0)


def test_the_ring_takes_its_memory_at_the_start_not_as_it_fills():
    """A long run must not grow the process: 30,000 samples per stage once cost 3.4 MB, taken over 5 minutes."""
    tracemalloc.start()
    try:
        stats = LatencyStats("stage")
        before = tracemalloc.get_traced_memory()[0]
        for k in range(2 * stats.capacity):
            stats.add(1e-3, at=float(k))
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 10_000, f"{grown} bytes allocated while filling the ring twice"


def test_percentiles_are_nearest_rank_values_that_occurred():
    values = sorted([0.004, 0.001, 0.003, 0.002])
    assert percentile(values, 0.5) == 0.002 and percentile(values, 0.99) == 0.004
    assert math.isnan(percentile([], 0.5))
    s = summary([0.003, 0.001, 0.002])
    assert (s["n"], s["p50"], s["max"]) == (3, 0.002, 0.003)


def test_asking_for_the_last_second_does_not_walk_the_whole_ring_and_misses_nothing_out_of_order():
    stats = LatencyStats("stage", capacity=1000)
    for k in range(2500):  # wrapped twice; a pair added out of order every 100 samples, as two threads may
        at = 10.0 + 0.01 * k + (0.015 if k % 100 == 0 else 0.0)
        stats.add(0.001 * (k % 7), at=at)
    kept = stats.samples()
    assert len(kept) == 1000 and kept[1][0] == pytest.approx(10.0 + 0.01 * 1501)
    since = 10.0 + 0.01 * 2400.5
    tail = stats.samples(since)
    assert tail == [s for s in kept if s[0] > since] and len(tail) == 100  # 2401..2499, and 2400 added late
    assert stats.samples(1e12) == [] and stats.samples(-1e12) == kept


@pytest.mark.parametrize(("since", "expected"), [(-math.inf, 1000), (10.0 + 0.01 * 1800.5, 700),
                                                 (10.0 + 0.01 * 2400.5, 100), (1e12, 0)])
def test_the_packed_samples_a_stats_query_answers_with_read_back_exactly_as_the_samples(since, expected):
    stats = LatencyStats("stage", capacity=1000)
    assert unpack(stats.packed(since)) == []  # nothing taken yet
    for k in range(2500):  # wrapped (the kept range crosses the ring's end), a pair out of order every 100 samples
        stats.add(0.001 * (k % 7) + 1e-9 * k, at=10.0 + 0.01 * k + (0.015 if k % 100 == 0 else 0.0))
    packed = stats.packed(since)
    assert set(packed) == {"at", "latency"} and all(isinstance(v, str) for v in packed.values())  # JSON-ready
    assert unpack(packed) == stats.samples(since)  # bit for bit: float64 both ways
    assert len(unpack(packed)) == expected  # k > since, and the late k = 1800 or 2400 too
