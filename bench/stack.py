"""Measuring a running stack from the outside: start it, let it settle, read CPU and memory per process from /proc,
ask every component for its latency samples, stop it. Shared by the real-time benchmarks.

A stack is `trundle run` on a private Zenoh endpoint (so its processes are told apart by that endpoint on their
command lines), driving to a goal far away so that the whole window is steady motion. Waiting for the window is a
measurement, not a synchronisation: the figures are taken over it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trundle.config import ZenohConfig
from trundle.latency import summary, unpack
from trundle.transport import STATS_PREFIX, open_session

ROOT = Path(__file__).resolve().parents[1]
FAR_GOAL = "40,0,0"  # [m] far enough to drive for minutes at the default speed bound
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
STACK = ("emu", "bridge", "localization", "planning", "control")
ROBOT = ("bridge", "localization", "planning", "control")  # the robot's own computer; the emulator stands for hardware


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Proc:
    pid: int
    name: str  # the trundle command: emu, bridge, ..., run (the launcher)
    ticks: int  # utime + stime [clock ticks]
    rss: int  # [bytes]


def processes(marker: str) -> dict[int, Proc]:
    """Every process whose command line contains `marker`, with its CPU ticks and resident memory."""
    out: dict[int, Proc] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if marker not in cmd:
                continue
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            rss = int(Path(f"/proc/{entry}/statm").read_text().split()[1]) * PAGE
        except (OSError, IndexError, ValueError):
            continue
        m = re.search(r"-m trundle (\S+)", cmd)
        out[int(entry)] = Proc(int(entry), m.group(1) if m else cmd[:30], int(stat[11]) + int(stat[12]), rss)
    return out


def steal_ticks() -> int:
    """[clock ticks] of CPU time the hypervisor took from this machine's CPUs so far (/proc/stat; 0 on bare metal)."""
    with open("/proc/stat") as f:
        return int(f.readline().split()[8])


def cpu_steal() -> float:
    """[s] of CPU time the hypervisor took from this machine's CPUs so far."""
    return steal_ticks() / CLK_TCK


@dataclass
class Window:
    """What a stack did over a measuring window."""

    seconds: float
    cpu: dict[str, float]  # [% of one core] per process name
    rss: dict[str, int]  # [bytes] at the end of the window
    stages: dict[str, dict[str, list[float]]] = field(default_factory=dict)  # component -> stage -> latencies [s]
    overruns: dict[str, dict[str, int]] = field(default_factory=dict)
    steal: float = 0.0  # [s] of CPU time the hypervisor took from all CPUs over the window: what no stack controls

    def total(self, names: tuple[str, ...] | None = None) -> float:
        return sum(v for k, v in self.cpu.items() if names is None or k in names)

    def latency(self, component: str, stage: str) -> dict[str, float]:
        return summary(self.stages.get(component, {}).get(stage, []))


class StackRun:
    """`trundle run` to a far goal on a private endpoint; `measure(seconds)` once it drives."""

    def __init__(self, *overrides: str, viewer: str = "none", emulator: bool = True, extra: tuple[str, ...] = ()):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.tmp = tempfile.TemporaryDirectory(prefix="trundle-bench-")
        argv = [sys.executable, "-m", "trundle", "run", "--zenoh", self.endpoint, "--out-dir", self.tmp.name,
                "--viewer", viewer, "--goal", FAR_GOAL, "--set", "scenario.timeout=600", *extra]
        for o in overrides:
            argv += ["--set", o]
        if not emulator:
            argv.append("--no-emulator")
        self.argv = argv
        self.proc: subprocess.Popen[str] | None = None
        self.session: Any = None
        self.lines: list[str] = []
        self._driving = threading.Event()

    def __enter__(self) -> StackRun:
        self.proc = subprocess.Popen(self.argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)
        threading.Thread(target=self._read, daemon=True).start()
        if not self._driving.wait(120):
            self.stop()
            raise RuntimeError("the stack did not start driving within 120 s:\n" + "".join(self.lines[-20:]))
        self.session = open_session(ZenohConfig(endpoint=self.endpoint))  # discovers the stack while it settles
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)
            if "goal sent" in line:
                self._driving.set()

    def pids(self, names: tuple[str, ...]) -> list[int]:
        return [p.pid for p in processes(self.endpoint).values() if p.name in names]

    def measure(self, seconds: float, settle: float = 3.0) -> Window:
        """CPU and memory per process, and every stage's latency, over `seconds` after `settle` of driving."""
        time.sleep(settle)  # start-up transients (the first plan, the viewer's first refresh) stay out of the window
        before, t0, wall0, steal0 = processes(self.endpoint), time.monotonic(), time.time(), cpu_steal()
        time.sleep(seconds)
        after, dt, steal = processes(self.endpoint), time.monotonic() - t0, cpu_steal() - steal0
        cpu: dict[str, float] = {}
        rss: dict[str, int] = {}
        for pid, p in after.items():
            if pid in before:
                cpu[p.name] = cpu.get(p.name, 0.0) + (p.ticks - before[pid].ticks) / CLK_TCK / dt * 100.0
                rss[p.name] = max(rss.get(p.name, 0), p.rss)
        window = Window(dt, cpu, rss, steal=steal)
        for component, stages in self.stats(wall0).items():
            window.stages[component] = {s: [lat for t, lat in unpack(d) if t <= wall0 + dt]
                                        for s, d in stages.items()}
            window.overruns[component] = {s: int(d["overruns"]) for s, d in stages.items()}
        return window

    def stats(self, since: float) -> dict[str, dict[str, Any]]:
        """Every component's latency samples after wall time `since`, asked of the running stack (once more if one
        of the stack's components did not answer in time)."""
        out: dict[str, dict[str, Any]] = {}
        deadline = time.monotonic() + 20.0
        pause = threading.Event()
        while time.monotonic() < deadline:  # until every component has answered (a new session discovers them)
            for reply in self.session.get(f"robot/{STATS_PREFIX}/*?since={since}", timeout=10.0):
                if reply.ok is not None:
                    out[str(reply.ok.key_expr).rsplit("/", 1)[-1]] = json.loads(reply.ok.payload.to_string())
            if set(STACK) <= set(out):  # a component answers under its command name
                break
            pause.wait(0.2)
        return out

    def stop(self) -> int | None:
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return self.proc.returncode

    def __exit__(self, *_exc: object) -> None:
        self.stop()
        self.tmp.cleanup()


@contextlib.contextmanager
def hogs(n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """`n` busy loops at default priority, as other work on the machine (yields them, to check they ran all along)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


def median_spread(values: list[float]) -> tuple[float, float, float]:
    """(median, min, max)."""
    if not values:
        return math.nan, math.nan, math.nan
    ordered = sorted(values)
    n = len(ordered)
    mid = ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])
    return mid, ordered[0], ordered[-1]
