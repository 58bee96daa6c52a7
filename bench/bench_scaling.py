"""How the real-time path scales with its rate: the encoder stream, odometry and control at one rate, 50 Hz to 1 kHz.

CPU and latency at each rate against the default rates measured in the same run, and the highest rate at which the
stack keeps up. `python -m bench scaling`; JSON: runs/bench/scaling.json.
Details: docs/benchmarks.md#bench_scaling
"""

from __future__ import annotations

import json
import os
from typing import Any

from bench.stack import ROOT, STACK, StackRun, Window, median_spread

RUNS = int(os.environ.get("TRUNDLE_BENCH_RUNS", "3"))
WINDOW = float(os.environ.get("TRUNDLE_BENCH_WINDOW", "8"))
RATES = [float(r) for r in os.environ.get("TRUNDLE_BENCH_RATES", "50,100,200,250,500,1000").split(",")]
S2A_P99 = 5e-3  # [s]


def overrides(rate: float) -> tuple[str, ...]:
    """The config of one rate R [Hz]: encoder frames, odometry and control at R."""
    period = 1.0 / rate
    return (f"odrive.encoder_period={period!r}", f"localization.rate_hz={rate!r}", f"control.rate_hz={rate!r}",
            f"bridge.pair_window={min(0.005, 0.4 * period)!r}")  # left and right frames of one sample: within it


def figures(w: Window) -> dict[str, Any]:
    def p99(component: str, stage: str) -> float:
        return w.latency(component, stage)["p99"]

    return {
        "cpu_stack": w.total(STACK), "cpu": w.cpu,
        "odom_rate_hz": len(w.stages.get("localization", {}).get("ticks_to_odom", [])) / w.seconds,
        "control_rate_hz": len(w.stages.get("control", {}).get("odom_to_command", [])) / w.seconds,
        "ticks_to_odom_p99": p99("localization", "ticks_to_odom"),
        "odom_to_command_p99": p99("control", "odom_to_command"),
        "output_lateness_p99": p99("emu", "output_lateness"),
        "s2a_p50": w.latency("emu", "command_age")["p50"],
        "s2a_p99": p99("emu", "command_age"),
    }


def median(series: list[dict[str, Any]], key: str) -> tuple[float, float, float]:
    return median_spread([float(f[key]) for f in series])


def shortfalls(rate: float, series: list[dict[str, Any]]) -> list[str]:
    """What does not keep up at `rate` (empty: it keeps up)."""
    period = 1.0 / rate
    out = []
    for key, label in (("odom_rate_hz", "odometry"), ("control_rate_hz", "control")):
        got = median(series, key)[0]
        if got < 0.95 * rate:
            out.append(f"{label} at {got:.0f} Hz")
    for key, label in (("ticks_to_odom_p99", "ticks->odometry"), ("odom_to_command_p99", "odometry->command"),
                       ("output_lateness_p99", "encoder frames late")):
        got = median(series, key)[0]
        if got > period:
            out.append(f"{label} p99 {1000 * got:.2f} ms > one period {1000 * period:.2f} ms")
    s2a = median(series, "s2a_p99")[0]
    if s2a > S2A_P99:
        out.append(f"sensing->actuation p99 {1000 * s2a:.2f} ms > {1000 * S2A_P99:g} ms")
    return out


def main() -> int:
    rows: dict[float, list[dict[str, Any]]] = {}
    for rate in sorted({100.0, *RATES}, key=lambda r: (r != 100.0, r)):  # the default rate first: the baseline
        series = []
        for i in range(RUNS):
            with StackRun(*overrides(rate)) as stack:
                series.append(figures(stack.measure(WINDOW)))
            f = series[-1]
            print(f"  {rate:5.0f} Hz run {i + 1}: CPU stack {f['cpu_stack']:5.1f} %, odometry {f['odom_rate_hz']:5.0f} "
                  f"Hz, control {f['control_rate_hz']:5.0f} Hz, sensing->actuation p99 {1000 * f['s2a_p99']:.2f} ms",
                  flush=True)
        rows[rate] = series
    base_cpu = median(rows[100.0], "cpu_stack")[0]
    print(f"\nmedian of {RUNS} runs [min .. max], {WINDOW:g} s windows; encoder, odometry and control at R "
          f"(the first row, R = 100 Hz, is the baseline)")
    print(f"  {'R [Hz]':>7} {'CPU stack [%]':>22} {'x base':>7} {'s2a p50 [ms]':>13} {'s2a p99 [ms]':>13} "
          f"{'odom->cmd p99':>14} {'keeps up':>9}")
    keeps: dict[float, list[str]] = {}
    for rate in sorted(rows):
        s = rows[rate]
        cpu, lo, hi = median(s, "cpu_stack")
        keeps[rate] = shortfalls(rate, s)
        print(f"  {rate:7.0f} {cpu:9.1f} [{lo:5.1f} .. {hi:5.1f}] {cpu / base_cpu:7.2f} "
              f"{1000 * median(s, 's2a_p50')[0]:13.2f} {1000 * median(s, 's2a_p99')[0]:13.2f} "
              f"{1000 * median(s, 'odom_to_command_p99')[0]:14.2f} {'yes' if not keeps[rate] else 'NO':>9}")
    ok = [r for r in sorted(rows) if not keeps[r]]
    failing = [r for r in sorted(rows) if keeps[r]]
    if not failing:
        print(f"the stack keeps up at every rate tried, up to {max(rows):.0f} Hz")
    else:
        # Each rate is judged alone and the verdicts need not be monotonic in R (one run measured sensing->actuation
        # p99 above 5 ms at 50 and 100 Hz and below it at 200-500 Hz), so the rates kept are listed, not assumed to
        # be those below the first miss.
        print("the stack keeps up at " + (", ".join(f"{r:.0f}" for r in ok) + " Hz" if ok else "no rate tried"))
        above = [r for r in failing if not ok or r > max(ok)]
        if above:
            print(f"it stops keeping up at {above[0]:.0f} Hz: " + "; ".join(keeps[above[0]]))
        for r in (r for r in failing if r not in above):
            print(f"  also short at {r:.0f} Hz: " + "; ".join(keeps[r]))
    out = ROOT / "runs" / "bench" / "scaling.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"runs": RUNS, "window_s": WINDOW,
                               "rates": {f"{r:g}": {"runs": s, "shortfalls": keeps[r]} for r, s in rows.items()}},
                              indent=1, default=float))
    print(f"figures of every run: {out.relative_to(ROOT)}")
    return 0  # a figure to read, not a pass/fail target: the issue asks where the stack stops keeping up


if __name__ == "__main__":
    raise SystemExit(main())
