"""`trundle report`: the chapter's simulation figures (11.5-11.10, 11.12, 11.14-11.20) regenerated, each with a verdict.

Every case of `stack.core.cases` runs in pure simulation and closed loop through the whole stack; a PNG per case laid
out like the chapter's, and report.csv and report.md with one row per case and run, the chapter's claim checked.
Details: docs/tools.md#report
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from stack.core.cases import CASES, Case, CaseRun, simulate_case
from stack.core.diff_drive import DiffDrive
from tools.analysis import scenarios
from trundle.component import run_main
from trundle.config import Config

DESCRIPTION = """\
`trundle report`: the chapter's simulation figures (11.5-11.10, 11.12, 11.14-11.20) regenerated, each with a verdict.

Every case of `stack.core.cases` runs twice:
- in pure simulation (RK4 of (11.13) at 1 kHz, the controller at 50 Hz), in this process;
- closed loop through the whole stack: `trundle run --scenario NAME` (emulator, bridge, localization, planning and
  control, each its own process, recorded to MCAP), read back from its log.
Each case writes a PNG laid out like the chapter's (path against the reference on the left, error norm and inputs
against time on the right). report.csv and report.md hold one row per case and run: final and peak error, time to
converge within 5 cm, peak |v| and |w|, the chapter's claim checked on the run, and for the closed loop how far it ended
from the pure simulation (the closed loop must end within 5 cm of it). Exit 1 if any run fails its criterion.

--pure-only skips the stack (10 s instead of about 10 minutes); --cases picks some by name.
Details: docs/tools.md#report
"""

log = logging.getLogger("report")

CLOSED_VS_PURE = 0.05  # [m]: a closed-loop run must end this close to the pure simulation


@dataclass
class Outcome:
    case: Case
    pure: CaseRun
    closed: CaseRun | None = None
    closed_error: str = ""  # why there is no closed-loop run
    run_dir: str = ""
    figure: Path | None = None


def figure_path(out: Path, case: Case) -> Path:
    return out / f"fig_{case.figure.replace('.', '_')}_{case.name}.png"


def plot_case(o: Outcome, out: Path) -> Path:
    """Path against the reference (left), error norm and inputs against time (right)."""
    case, pure, closed = o.case, o.pure, o.closed
    fig = plt.figure(figsize=(12, 5.2))
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax_path = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    ax_in = fig.add_subplot(grid[1, 1], sharex=ax_err)
    if case.kind == "regulate":
        assert case.goal is not None
        ax_path.plot(case.goal.x, case.goal.y, "s", color="black", label="goal")
    else:
        label = "reference (point B)" if case.controller == "io_linearization" else "reference"
        ax_path.plot(pure.ref_x, pure.ref_y, "--", color="gray", lw=1.2, label=label)
    ax_path.plot(pure.x, pure.y, color="tab:blue", lw=1.6, label="pure simulation")
    if closed is not None:
        ax_path.plot(closed.x, closed.y, color="tab:orange", lw=1.2, label="closed loop (stack)")
    span = max(float(np.ptp(pure.x)), float(np.ptp(pure.y)), 0.5)
    idx = np.unique(np.linspace(0, len(pure.t) - 1, 12).round().astype(int))
    ax_path.quiver(pure.x[idx], pure.y[idx], np.cos(pure.theta[idx]), np.sin(pure.theta[idx]), angles="xy",
                   scale_units="xy", scale=1.0 / (0.07 * span), width=0.004, color="tab:blue", alpha=0.7)
    ax_path.plot(case.start.x, case.start.y, "o", color="tab:green", label="start")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.set(xlabel="x [m]", ylabel="y [m]")
    ax_path.grid(True, alpha=0.3)
    ax_path.legend(loc="best", fontsize=8)
    err_label = {"regulate": "distance to goal [m]", "plan": "tracking error [m]"}.get(case.kind, "|e_p| [m]")
    if case.controller == "io_linearization":
        err_label = "error of point B [m]"
    ax_err.plot(pure.t, pure.error, color="tab:blue", label="pure simulation")
    if closed is not None:
        ax_err.plot(closed.t, closed.error, color="tab:orange", lw=1.0, label="closed loop")
    ax_err.axhline(0.05, color="gray", lw=0.8, ls=":", label="5 cm")
    ax_err.set(ylabel=err_label)
    ax_err.grid(True, alpha=0.3)
    ax_err.legend(loc="best", fontsize=8)
    ax_in.plot(pure.t, pure.v, color="tab:blue", label="v [m/s]")
    ax_in.plot(pure.t, pure.w, color="tab:red", label="w [rad/s]")
    if closed is not None:
        ax_in.plot(closed.t, closed.v, color="tab:blue", lw=0.8, ls="--", label="v, closed loop")
        ax_in.plot(closed.t, closed.w, color="tab:red", lw=0.8, ls="--", label="w, closed loop")
    ax_in.set(xlabel="t [s]", ylabel="inputs")
    ax_in.grid(True, alpha=0.3)
    ax_in.legend(loc="best", fontsize=7, ncol=2)
    ok, claim = pure.verdict()
    fig.suptitle(f"Fig. {case.figure}: {case.title}\n{claim}: {'PASS' if ok else 'FAIL'} (pure simulation)",
                 fontsize=10)
    fig.tight_layout()
    path = figure_path(out, case)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def run_closed_loop(case: Case, out: Path, args: argparse.Namespace) -> tuple[Path | None, str]:
    """`trundle run --scenario NAME` in its own directory; (run directory, '') or (None, why it failed)."""
    base = out / "runs" / case.name
    base.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "trundle", "run", "--scenario", case.name, "--out-dir", str(base),
            "--log-level", "WARNING"]
    if args.config:
        argv += ["--config", args.config]
    if args.zenoh:
        argv += ["--zenoh", args.zenoh]
    for o in args.overrides:
        argv += ["--set", o]
    with open(base / "launcher.log", "wb") as logfile:
        code = subprocess.run(argv, stdout=logfile, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL).returncode
    runs = sorted(p for p in base.iterdir() if p.is_dir())
    if not runs or not (runs[-1] / "run.mcap").exists():
        return None, f"trundle run exited {code} without a log (see {base / 'launcher.log'})"
    if code != 0:
        return runs[-1], f"trundle run exited {code} (see {base / 'launcher.log'})"
    return runs[-1], ""


def rows(o: Outcome) -> list[dict[str, Any]]:
    """One row per run. Pass criteria: the chapter's claim in pure simulation; the closed loop ending within 5 cm of
    the pure simulation. On the closed loop the chapter's claim (made for the ideal unicycle) is reported, not required:
    the emulated drive's inertia and current limit, a few milliseconds from encoder sample to wheel command (the
    emulator's command_age; `make bench` measures it) and control at 50 Hz, show at every velocity discontinuity (the
    square's corners, the start and stop of a planned trajectory)."""
    out = []
    for label, run in (("pure simulation", o.pure), ("closed loop", o.closed)):
        row: dict[str, Any] = {"figure": o.case.figure, "case": o.case.name, "run": label}
        if run is None and not o.closed_error:
            continue  # --pure-only: not attempted
        if run is None:
            row.update(passed=False, verdict=f"FAIL: no run, {o.closed_error}")
            out.append(row)
            continue
        m = run.metrics()
        ok, claim = run.verdict()
        row.update({"final_error_m": m.final_error, "peak_error_m": m.peak_error, "time_to_5cm_s": m.time_to_5cm,
                    "peak_v_m_s": m.peak_v, "peak_w_rad_s": m.peak_w, "claim": claim})
        if run is o.pure:
            row.update(passed=ok, verdict=f"{'PASS' if ok else 'FAIL'}: {claim}")
        else:
            cmp = scenarios.comparison(run, o.pure)
            close = cmp["final_vs_pure_m"] < CLOSED_VS_PURE and not o.closed_error
            row.update(final_vs_pure_m=cmp["final_vs_pure_m"], passed=close,
                       verdict=f"{'PASS' if close else 'FAIL'}: ends < 5 cm from pure"
                               f"{' (' + o.closed_error + ')' if o.closed_error else ''}; "
                               f"chapter claim {'holds' if ok else 'missed'}")
        out.append(row)
    return out


COLUMNS = ["figure", "case", "run", "final_error_m", "peak_error_m", "time_to_5cm_s", "peak_v_m_s", "peak_w_rad_s",
           "final_vs_pure_m", "claim", "passed", "verdict"]


def _fmt(value: Any, key: str) -> str:
    if isinstance(value, float):
        if math.isinf(value):
            return "never"
        return f"{100 * value:.2f} cm" if key.endswith("_m") else f"{value:.2f}"
    return "" if value is None else str(value)


def write_tables(all_rows: list[dict[str, Any]], outcomes: list[Outcome], out: Path) -> str:
    with open(out / "report.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in all_rows:
            writer.writerow({k: row.get(k, "") for k in COLUMNS})
    heads = ["Fig.", "case", "run", "final error", "peak error", "t to 5 cm [s]", "peak abs v [m/s]",
             "peak abs w [rad/s]", "end vs pure", "verdict"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for row in all_rows:
        cells = [_fmt(row.get(k), k) for k in COLUMNS if k not in ("claim", "passed")]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    figures = "\n".join(
        f"- Fig. {o.case.figure} `{o.case.name}`: {o.case.title}. Start {tuple(round(v, 3) for v in o.case.start)}"
        f"{'; ' + o.case.note if o.case.note else ''}. ![{o.case.name}]({o.figure.name})"
        for o in outcomes if o.figure is not None)
    criteria = " ".join(line.strip() for line in (rows.__doc__ or "").splitlines())
    (out / "report.md").write_text(f"# trundle report\n\n{criteria}\n\n{table}\n\n## Figures\n\n{figures}\n")
    return table


def run(cfg: Config, args: argparse.Namespace) -> int:
    names = list(CASES) if not args.cases else [n.strip() for n in args.cases.split(",") if n.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown:
        log.error("unknown case %s; cases: %s", ", ".join(unknown), ", ".join(CASES))
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    drive = DiffDrive(cfg.robot.wheel_radius, cfg.robot.wheel_separation)
    outcomes: list[Outcome] = []
    started = time.monotonic()
    with tqdm(names, desc="report", unit="case", file=sys.stderr, dynamic_ncols=True) as bar:
        for name in bar:
            case = CASES[name]
            bar.set_postfix_str(f"{name}: pure simulation")
            o = Outcome(case, simulate_case(case, drive))
            if not args.pure_only:
                bar.set_postfix_str(f"{name}: closed loop, {case.run_duration(drive):.0f} s")
                run_dir, why = run_closed_loop(case, out, args)
                o.closed_error = why
                if run_dir is not None:
                    o.run_dir = str(run_dir)
                    o.closed = scenarios.load_run(run_dir / "run.mcap", case, drive, cfg.robot.namespace)
                    if o.closed is None:
                        o.closed_error = o.closed_error or "the log holds no start of the case"
            o.figure = plot_case(o, out)
            outcomes.append(o)
    all_rows = [r for o in outcomes for r in rows(o)]
    table = write_tables(all_rows, outcomes, out)
    (out / "report.json").write_text(json.dumps(all_rows, indent=2, default=str))
    print(table)
    bad = [r for r in all_rows if not r["passed"]]
    print(f"\n{len(outcomes)} cases in {time.monotonic() - started:.0f} s: figures, report.md and report.csv in {out}; "
          f"{len(bad)} of {len(all_rows)} runs fail their criterion")
    return 1 if bad else 0


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="report", help="output directory (default: report)")
    parser.add_argument("--cases", metavar="NAME,...", help=f"only these cases (default: all): {', '.join(CASES)}")
    parser.add_argument("--pure-only", action="store_true",
                        help="pure simulation only, no closed loop through the stack")


def main(argv: list[str] | None = None) -> int:
    return run_main("report", run, argv, DESCRIPTION, add_args)
