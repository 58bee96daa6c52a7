"""Reeds-Shepp shortest-path length (section 11.5.5): numpy batch and single query against a plain scalar Python loop.

Targets: at most 3.6 us per query for a batch of N = 100,000 pairs, at most 50 us for one query. The baseline is the
per-query cost, measured in the same run, of a plain Python loop of the scalar solver (`shortest_path`, which builds
the 48 sequence solutions) over the same queries (its first LOOP_N of them, to keep the run short).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from stack.core.geometry import Pose2D
from stack.core.reeds_shepp import batch_lengths, shortest_length, shortest_path

N = 100_000
LOOP_N = 2_000
RADIUS = 0.5  # [m], e.g. v_max = 0.5 m/s, w_max = 1 rad/s
BATCH_TARGET_US = 3.6
SINGLE_TARGET_US = 50.0


def queries(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal poses uniform in a 10 m x 10 m square, headings uniform."""
    rng = np.random.default_rng(seed)

    def poses() -> np.ndarray:
        return np.column_stack((rng.uniform(-5.0, 5.0, (n, 2)), rng.uniform(-np.pi, np.pi, n)))

    return poses(), poses()


def best_time(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    starts, goals = queries(N)
    pairs = [(Pose2D(*a), Pose2D(*b)) for a, b in zip(starts[:LOOP_N].tolist(), goals[:LOOP_N].tolist(), strict=True)]

    batch_us = best_time(lambda: batch_lengths(starts, goals, RADIUS), 5) / N * 1e6

    def scalar_loop() -> list[float]:
        return [shortest_path(a, b, RADIUS).length for a, b in pairs]

    def single_queries() -> list[float]:
        return [shortest_length(a, b, RADIUS) for a, b in pairs]

    baseline_us = best_time(scalar_loop, 3) / LOOP_N * 1e6
    single_us = best_time(single_queries, 5) / LOOP_N * 1e6

    # the three agree on the shared queries
    batch = batch_lengths(starts[:LOOP_N], goals[:LOOP_N], RADIUS)
    gap = max(float(np.max(np.abs(batch - np.asarray(scalar_loop())))),
              float(np.max(np.abs(batch - np.asarray(single_queries())))))

    batch_ok, single_ok = batch_us <= BATCH_TARGET_US, single_us <= SINGLE_TARGET_US
    print(f"reeds_shepp baseline: plain scalar Python loop (shortest_path) {baseline_us:8.2f} us/query "
          f"(first {LOOP_N} of the queries)")
    print(f"reeds_shepp batch N={N}: {batch_us:8.3f} us/query  ratio to baseline {batch_us / baseline_us:.4f} "
          f"(speed-up x{baseline_us / batch_us:.0f})  target <= {BATCH_TARGET_US} us: {'PASS' if batch_ok else 'FAIL'}")
    print(f"reeds_shepp single query (shortest_length): {single_us:8.2f} us/query  ratio to baseline "
          f"{single_us / baseline_us:.4f} (speed-up x{baseline_us / single_us:.1f})  target <= {SINGLE_TARGET_US} us: "
          f"{'PASS' if single_ok else 'FAIL'}")
    print(f"reeds_shepp batch vs scalar max length difference: {gap:.2e} m")
    # Both targets hold with about a 2x margin on the 2-core shared machine (batch ~1.5-1.9 us, single ~20-26 us over
    # repeated runs), so missing one is a failure, as is a disagreement between the solvers.
    return 0 if batch_ok and single_ok and gap < 1e-9 else 1
