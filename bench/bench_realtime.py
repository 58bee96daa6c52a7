"""The real-time path of the default stack, quiet and with a busy core: sensing to actuation, CPU, memory, timing.

Medians of RUNS runs with their spread, against baselines measured in the same run (five bare Zenoh hops for the
latency). `python -m bench realtime`; JSON: runs/bench/realtime.json.
Details: docs/benchmarks.md#bench_realtime
"""

from __future__ import annotations

import itertools
import json
import os
from typing import Any

from bench import hop
from bench.stack import ROOT, STACK, StackRun, Window, free_port, hogs, median_spread
from trundle.latency import summary

RUNS = int(os.environ.get("TRUNDLE_BENCH_RUNS", "3"))
WINDOW = float(os.environ.get("TRUNDLE_BENCH_WINDOW", "12"))
HOPS = 5
TOOLS = ("record", "view", "run")
MB = 1e6


def ms(x: float) -> str:
    return f"{1000 * x:6.2f}"


def jitter(lateness: list[float]) -> list[float]:
    """|interval - period| of consecutive outputs, from each output's lateness against its instant [s]."""
    return [abs(b - a) for a, b in itertools.pairwise(lateness)]


def figures(w: Window) -> dict[str, Any]:
    s2a = w.latency("emu", "command_age")
    lateness = w.stages.get("emu", {}).get("output_lateness", [])
    return {
        "sensing_to_actuation": s2a,
        "cpu": w.cpu, "rss": w.rss,
        "cpu_stack": w.total(STACK), "cpu_all": w.total(),
        "jitter": summary(jitter(lateness)),
        "ticks_to_odom": w.latency("localization", "ticks_to_odom"),
        "odom_to_command": w.latency("control", "odom_to_command"),
        "stages": {c: {s: summary(v) for s, v in st.items()} for c, st in w.stages.items()},
        "steal_pct": 100.0 * w.steal / (w.seconds * (os.cpu_count() or 1)),  # [% of the machine]
    }


def run_series(label: str, n_hogs: int, hop_endpoint: str | None = None) -> list[dict[str, Any]]:
    """RUNS stack runs; with `hop_endpoint`, each right after its own baseline (bare hops, same conditions): this
    host's speed drifts by half within minutes (a bench's CPU figures went from 16 to 28 % between two runs with no
    steal), so a ratio to a baseline measured minutes earlier judged the drift, not the stack."""
    out = []
    for i in range(RUNS):
        base = summary(hop.measure(hop_endpoint, 100.0, WINDOW)) if hop_endpoint is not None else None
        with hogs(n_hogs), StackRun() as stack:
            w = stack.measure(WINDOW)
            out.append(figures(w))
        f = out[-1]
        paired = ""
        if base is not None:
            f["hop"] = base
            f["ratio_to_hops"] = f["sensing_to_actuation"]["p50"] / (HOPS * base["p50"])
            paired = f" ({f['ratio_to_hops']:.2f}x {HOPS} bare hops of p50 {ms(base['p50']).strip()} ms just before)"
        print(f"  {label} run {i + 1}: sensing->actuation p50 {ms(f['sensing_to_actuation']['p50'])} ms "
              f"p99 {ms(f['sensing_to_actuation']['p99'])} ms{paired}; CPU stack {f['cpu_stack']:.1f} %, all "
              f"{f['cpu_all']:.1f} %; steal {f['steal_pct']:.1f} % of the machine", flush=True)
    return out


def med(series: list[dict[str, Any]], *path: str) -> tuple[float, float, float]:
    values = []
    for f in series:
        v: Any = f
        for p in path:
            v = v.get(p, {}) if isinstance(v, dict) else {}
        if isinstance(v, (int, float)):
            values.append(float(v))
    return median_spread(values)


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main() -> int:
    print(f"baseline: bare one-way Zenoh hops at 100 Hz between two processes, measured before each quiet run; "
          f"the stack's path is {HOPS} of them", flush=True)
    quiet = run_series("quiet", 0, f"tcp/127.0.0.1:{free_port()}")
    hops = [f["hop"] for f in quiet]
    busy = run_series("one busy core", 1)
    failed = 0

    def line(name: str, value: tuple[float, float, float], target: float | None, unit: str = "ms",
             scale: float = 1000.0) -> None:
        nonlocal failed
        m, lo, hi = (scale * v for v in value)
        ok = target is None or m <= target
        failed += not ok
        goal = "" if target is None else f"  target <= {target:g} {unit}: {verdict(ok)}"
        print(f"  {name:<44} {m:8.2f} {unit}  [{lo:.2f} .. {hi:.2f}]{goal}")

    print(f"\nmedian of {RUNS} runs [min .. max], {WINDOW:g} s windows of steady driving")
    s2a_q = med(quiet, "sensing_to_actuation", "p50")
    line("sensing->actuation p50, quiet", s2a_q, None)
    ratio = med(quiet, "ratio_to_hops")  # each run against its own baseline
    ok = ratio[0] <= 1.5
    failed += not ok
    print(f"  {'  ratio to 5 bare hops (p50), run by run':<44} {ratio[0]:8.2f} x  [{ratio[1]:.2f} .. {ratio[2]:.2f}]"
          f"  target <= 1.5 x: {verdict(ok)}")
    line("bare one-way hop p50", med(quiet, "hop", "p50"), None)
    line("CPU steal by the hypervisor, quiet runs", med(quiet, "steal_pct"), None, "%", 1.0)
    line("sensing->actuation p99, quiet", med(quiet, "sensing_to_actuation", "p99"), 5.0)
    line("sensing->actuation p99, one busy core", med(busy, "sensing_to_actuation", "p99"), 10.0)
    line("encoder frame interval jitter p99", med(quiet, "jitter", "p99"), 1.0)
    line("odometry after its ticks p99", med(quiet, "ticks_to_odom", "p99"), 1.0)
    line("wheel command after its odometry p99", med(quiet, "odom_to_command", "p99"), 1.0)
    line("CPU, the five stack processes", med(quiet, "cpu_stack"), 30.0, "%", 1.0)
    line("CPU, with recorder, viewer and launcher", med(quiet, "cpu_all"), 60.0, "%", 1.0)
    print("  per process, quiet:          CPU [%]        RSS [MB]")
    for name in (*STACK, *TOOLS):
        limit = 250 if name == "view" else 100
        rss = med(quiet, "rss", name)
        ok = rss[0] / MB <= limit
        failed += not ok
        print(f"    {name:<14} {med(quiet, 'cpu', name)[0]:8.1f}   {rss[0] / MB:8.1f}  (<= {limit} MB: {verdict(ok)})")
    out = ROOT / "runs" / "bench" / "realtime.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"hops": hops, "quiet": quiet, "busy": busy}, indent=1, default=float))
    print(f"figures of every run: {out.relative_to(ROOT)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
