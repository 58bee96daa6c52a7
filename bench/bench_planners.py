"""Single-query cost of each planner of section 11.5 (target: under 2 ms, planners 1-6 of the issue).

Each figure is the best of several repeats over the same random queries, printed in ms and as a ratio to a baseline
measured in the same run: the bare cubic Cartesian polynomial sampled at 201 points (no timing law), the least a
planner here can do.
"""

from __future__ import annotations

import math
import time

import numpy as np

from stack.core.cartesian_polynomial import plan_cubic
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D
from stack.core.planners import PLANNERS, Limits, plan

TARGET_MS = 2.0
LIMITS = Limits(0.5, 2.0, 10.0, DiffDrive(0.05, 0.30))
PARAMS = {"optimal_cubic": [
    ("min_max_curvature", {"objective": "min_max_curvature"}),
    ("max_min_clearance, 1 circle", {"objective": "max_min_clearance", "obstacles": [{"circle": [1.0, 0.6, 0.2]}]}),
    ("max_min_clearance, 1 polygon", {"objective": "max_min_clearance",
                                      "obstacles": [{"polygon": [[0.8, 0.4], [1.2, 0.4], [1.2, 0.8], [0.8, 0.8]]}]}),
]}


def queries(n: int = 20, seed: int = 7) -> list[tuple[Pose2D, Pose2D]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        gx, gy = rng.uniform(1.5, 2.5), rng.uniform(-1.5, 1.5)
        out.append((Pose2D(0.0, 0.0, 0.0), Pose2D(gx, gy, float(rng.uniform(-math.pi / 2, math.pi / 2)))))
    return out


def best_per_query(fn, qs, repeats: int = 5) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for start, goal in qs:
            fn(start, goal)
        best = min(best, (time.perf_counter() - t) / len(qs))
    return best


def main() -> int:
    qs = queries()
    baseline = best_per_query(lambda s, g: plan_cubic(s, g, 3.0).geometric(201), qs)
    print(f"baseline: bare cubic path, 201 samples       {baseline * 1e3:8.3f} ms/query")
    failed = 0
    cases = []
    for name in PLANNERS:
        for label, params in PARAMS.get(name, [("defaults", {})]):
            cases.append((f"{name} ({label})", name, params))
    for label, name, params in cases:
        def run(s, g, name=name, params=params):
            plan(name, s, g, params, LIMITS)

        try:
            cost = best_per_query(run, qs)
        except Exception as exc:  # a planner that cannot plan these queries is a failure of the benchmark
            print(f"{label:<45} FAILED: {exc}")
            failed += 1
            continue
        verdict = "PASS" if cost * 1e3 <= TARGET_MS else "FAIL"
        print(f"{label:<45} {cost * 1e3:8.3f} ms/query  ratio {cost / baseline:6.1f}  (target {TARGET_MS} ms: "
              f"{verdict}; timing law and 201+ samples included)")
    return 1 if failed else 0
