"""A small on-board computer: the robot's own processes in one CPU cgroup capped at a fraction of one core.

The report's four hard closed-loop cases against the pure simulation, each cap against an uncapped baseline; target:
all pass at half a core. cgroup v1 or v2, as root (else it skips); JSON: runs/bench/cgroup.json.
Details: docs/benchmarks.md#bench_cgroup
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from bench.stack import ROBOT, ROOT, free_port, processes

CASES = ("eight", "parking_behind_k5", "reeds_shepp_v", "square_b02")
CAPS = [int(c) for c in os.environ.get("TRUNDLE_BENCH_CAPS", "50,30,20").split(",")]
PERIOD_US = 100_000
LIMIT_M = 0.05  # [m] from the pure simulation's end
V1 = Path("/sys/fs/cgroup/cpu")
V2 = Path("/sys/fs/cgroup")


class CpuCap:
    """A child CPU cgroup capped at `percent` of one core; `add(pid)` moves a whole process (all its threads) in."""

    def __init__(self, percent: int) -> None:
        quota = PERIOD_US * percent // 100
        if (V2 / "cgroup.controllers").exists():
            self.dir = V2 / f"trundle-bench-{os.getpid()}"
            self.dir.mkdir()
            (self.dir / "cpu.max").write_text(f"{quota} {PERIOD_US}")
        else:
            self.dir = V1 / f"trundle-bench-{os.getpid()}"
            self.dir.mkdir()
            (self.dir / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (self.dir / "cpu.cfs_quota_us").write_text(str(quota))

    def add(self, pid: int) -> None:
        (self.dir / "cgroup.procs").write_text(str(pid))

    def throttled(self) -> tuple[int, int]:
        """(periods in which the group ran, periods in which the cap stopped it): the cap did bind if the second > 0."""
        stat = dict(line.split() for line in (self.dir / "cpu.stat").read_text().splitlines() if line.strip())
        return int(stat.get("nr_periods", 0)), int(stat.get("nr_throttled", 0))

    def remove(self) -> None:
        self.dir.rmdir()  # empty once its processes have exited


def unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root, to make a CPU cgroup"
    if not (V2 / "cgroup.controllers").exists() and not (V1 / "cpu.cfs_quota_us").exists():
        return "no cgroup CPU controller (neither v1 /sys/fs/cgroup/cpu nor v2 cpu.max)"
    return None


def run_case(name: str, cap: CpuCap | None) -> dict:
    """One case through `trundle run --scenario`; with `cap`, the robot's processes are moved into it as they start."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as out:
        argv = [sys.executable, "-m", "trundle", "run", "--scenario", name, "--zenoh", endpoint, "--out-dir", out,
                "--viewer", "off", "--set", "realtime.priority=0"]
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        done = threading.Event()
        moved: set[int] = set()

        def mover() -> None:  # a process starts uncapped for at most one poll (20 ms) of its import
            while not done.wait(0.02):
                for pid, p in processes(f"--zenoh {endpoint}").items():
                    if p.name in ROBOT and pid not in moved:
                        try:
                            cap.add(pid)  # type: ignore[union-attr]
                            moved.add(pid)
                        except OSError:
                            pass  # exited already

        thread = threading.Thread(target=mover, daemon=True)
        if cap is not None:
            thread.start()
        code = proc.wait(timeout=600)
        done.set()
        if cap is not None:
            thread.join()
        summaries = list(Path(out).glob("*/summary.json"))
        scenario = json.loads(summaries[0].read_text()).get("scenario", {}) if summaries else {}
    off = scenario.get("final_vs_pure_m", float("inf"))
    return {"case": name, "exit": code, "final_vs_pure_m": off, "pass": code == 0 and off < LIMIT_M,
            "capped_processes": len(moved), "throttled_periods": cap.throttled() if cap is not None else None}


def run_all(cap_percent: int | None) -> list[dict]:
    cap = CpuCap(cap_percent) if cap_percent is not None else None
    try:
        return [run_case(name, cap) for name in CASES]
    finally:
        if cap is not None:
            cap.remove()


def main() -> int:
    why = unavailable()
    if why:
        print(f"skipped: {why}")
        return 0
    rows: dict[str, list[dict]] = {"uncapped": run_all(None)}
    for percent in CAPS:
        rows[f"{percent}%"] = run_all(percent)
        if not all(r["pass"] for r in rows[f"{percent}%"]):
            break  # a smaller cap will not do better
    base = max(r["final_vs_pure_m"] for r in rows["uncapped"])
    print(f"{'robot processes capped at':26} " + "  ".join(f"{c:>18}" for c in CASES) + "   worst / baseline")
    for label, results in rows.items():
        worst = max(r["final_vs_pure_m"] for r in results)
        cells = "  ".join(f"{100 * r['final_vs_pure_m']:8.2f} cm {'pass' if r['pass'] else 'FAIL':>4}    "
                          for r in results)
        print(f"{label:26} {cells} {worst / base if base > 0 else float('nan'):8.2f}")
        if results[-1]["throttled_periods"] is not None:  # cumulative over the cases run in this group
            periods, throttled = results[-1]["throttled_periods"]
            print(f"{'':26} the cap stopped the group in {throttled} of its {periods} periods of "
                  f"{PERIOD_US / 1000:g} ms")
    passing = [p for p in CAPS if f"{p}%" in rows and all(r["pass"] for r in rows[f"{p}%"])]
    smallest = min(passing) if passing else None
    half = "50%" in rows and all(r["pass"] for r in rows["50%"])
    verdict = ("PASS" if half else "FAIL") if "50%" in rows else "not tried (add 50 to TRUNDLE_BENCH_CAPS)"
    print(f"smallest cap tried at which all four pass: {f'{smallest} % of one core' if smallest else 'none'}; "
          f"target: all pass at 50 %: {verdict}")
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "cgroup.json").write_text(json.dumps({"rows": rows, "smallest_cap_percent": smallest}, indent=1))
    return 0 if half or "50%" not in rows else 1


if __name__ == "__main__":
    sys.exit(main())
