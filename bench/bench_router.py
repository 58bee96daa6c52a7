"""Across `trundle router`: a robot and its base station on loopback, joined by a router in a process of its own.

Goal to motion, recording loss at the base, and the router's CPU and memory with one robot and with two, each
against the bare router hop measured in the same run; figures only, no targets.
Details: docs/benchmarks.md#bench_router
"""

from __future__ import annotations

import json
import math
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from bench import hop
from bench.stack import CLK_TCK, ROOT, free_port, median_spread, processes
from tools.logs.mcap_log import sent_and_recorded
from tools.runtime.launcher import Watch
from trundle import msgs, topics
from trundle.acl import ROBOT_PROCESSES
from trundle.config import ZenohConfig
from trundle.latency import summary
from trundle.transport import Counter, Publisher, open_session

RUNS = 3
WINDOW = 10.0  # [s] CPU window
START_S = 90.0  # [s] for everything to be up
GOALS = [(0.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.8, 0.3, 0.0)]
MB = 1024 * 1024


class Deployment:
    """A router, and per robot namespace a robot launcher and a base's planning and recorder, on loopback."""

    def __init__(self, namespaces: list[str], tmp: Path) -> None:
        self.router_ep = f"tcp/127.0.0.1:{free_port()}"
        self.marker = self.router_ep  # on every command line of the deployment
        self.tmp = tmp
        self.procs: list[subprocess.Popen[str]] = []
        self.lines: dict[int, list[str]] = {}
        self.router = self.spawn("router", "--listen", self.router_ep)
        self.wait_line(self.router, "listening on")
        for ns in namespaces:
            join = ["--set", f'zenoh.connect=["{self.router_ep}"]', "--set", f"robot.namespace={ns}"]
            robot = self.spawn("run", "--role", "robot", "--zenoh", f"tcp/127.0.0.1:{free_port()}", "--out-dir",
                               str(tmp / ns), *join)
            self.wait_line(robot, "serving until stopped")
            self.spawn("planning", "--role", "base", *join)
            self.spawn("record", "--role", "base", "--out", str(tmp / f"{ns}.mcap"), *join)
        self.session = open_session(ZenohConfig(mode="client", connect=[self.router_ep]))
        for ns in namespaces:
            watch = Watch(self.session, ns, Counter())
            deadline = time.monotonic() + START_S
            while watch.ready({"planning", "record", "control"}):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{ns}: not all up: {watch.ready({'planning', 'record', 'control'})}")
                time.sleep(0.05)  # polling liveliness
            watch.close()

    def spawn(self, *args: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen([sys.executable, "-m", "trundle", *args], cwd=ROOT, text=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        self.procs.append(proc)
        self.lines[proc.pid] = []
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()
        return proc

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            self.lines[proc.pid].append(line)

    def wait_line(self, proc: subprocess.Popen[str], text: str) -> None:
        deadline = time.monotonic() + START_S
        while not any(text in line for line in self.lines[proc.pid]):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"no '{text}':\n" + "".join(self.lines[proc.pid][-20:]))
            time.sleep(0.05)  # polling the process's log

    def router_load(self, seconds: float) -> tuple[float, float]:
        """The router's CPU [% of one core] over `seconds`, and its RSS [MB] at the end."""
        pid = self.router.pid
        before, t0 = processes(self.marker)[pid], time.monotonic()
        time.sleep(seconds)  # the measuring window
        after, dt = processes(self.marker)[pid], time.monotonic() - t0
        return (after.ticks - before.ticks) / CLK_TCK / dt * 100.0, after.rss / MB

    def close(self) -> None:
        self.session.close()
        for proc in reversed(self.procs):  # recorders before robots, the router last
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def goal_to_motion(session: zenoh.Session, ns: str, goal: tuple[float, float, float]) -> float:
    """[s] from the goal's put to the first non-zero wheel command seen back here; waits for the goal reached."""
    moving = threading.Event()
    sent_at = [math.inf]
    arrived = threading.Event()

    heard = threading.Event()

    def on_cmd(sample: zenoh.Sample) -> None:
        heard.set()
        m = msgs.decode(sample.payload.to_bytes(), msgs.JOINT_STATE)
        if not moving.is_set() and time.time() > sent_at[0] and any(abs(v) > 1e-6 for v in m.velocity):
            sent_at.append(time.time())
            moving.set()

    def on_status(sample: zenoh.Sample) -> None:
        m = msgs.decode(sample.payload.to_bytes(), msgs.DIAGNOSTIC_ARRAY)
        if moving.is_set() and m.status and m.status[0].message == "arrived":
            arrived.set()

    subs = [session.declare_subscriber(topics.robot_key(ns, topics.WHEEL_CMD), on_cmd),
            session.declare_subscriber(topics.robot_key(ns, topics.CONTROL_STATUS), on_status)]
    pub = Publisher(session, topics.robot_key(ns, topics.GOAL_POSE), topics.GOAL_POSE.type, block=True)
    if not heard.wait(10.0):  # control's commands (zeros at rest) reach this session: the route is there
        raise RuntimeError(f"no wheel commands of {ns} heard through the router")
    sent_at[0] = time.time()
    pub.put(msgs.pose_stamped(sent_at[0], "odom", *goal))
    ok = moving.wait(10.0) and arrived.wait(60.0)
    for s in subs:
        s.undeclare()
    if not ok:
        raise RuntimeError(f"goal {goal} not reached")
    return sent_at[1] - sent_at[0]


def recording_loss(path: Path, ns: str) -> dict[str, tuple[int, int]]:
    """Per robot topic: (sent, recorded), the log against the robot processes' own counts."""
    return sent_and_recorded(path, topics.robot_key(ns, topics.DIAGNOSTICS), ROBOT_PROCESSES)


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="trundle-bench-router-") as tmp:
        one = Deployment(["robot"], Path(tmp) / "one")
        try:
            # at rest after start-up, as the two robots below, and before the baseline's hops pass through it
            cpu1, rss1 = one.router_load(WINDOW)
            hops = [summary(hop.measure(f"tcp/127.0.0.1:{free_port()}", 100.0, WINDOW / 2, one.router_ep))
                    for _ in range(RUNS)]
            hop_p50 = statistics.median(h["p50"] for h in hops)
            print(f"baseline: bare one-way hop through the router at 100 Hz, p50 {1000 * hop_p50:.2f} ms (runs: "
                  + ", ".join(f"{1000 * h['p50']:.2f}" for h in hops) + ")", flush=True)
            motion = [goal_to_motion(one.session, "robot", g) for g in GOALS[:RUNS]]
            m, lo, hi = median_spread(motion)
            print(f"goal to motion, through the router and back: {1000 * m:.1f} ms [{1000 * lo:.1f} .. "
                  f"{1000 * hi:.1f}], {m / hop_p50:.0f} x the bare hop (planning and control's period are in it)")
        finally:
            one.close()
        loss = recording_loss(Path(tmp) / "one" / "robot.mcap", "robot")
        sent, kept = sum(s for s, _ in loss.values()), sum(r for _, r in loss.values())
        worst = max((abs(s - r) for s, r in loss.values()), default=0)
        print(f"recording at the base: {kept} robot messages recorded, {sent} sent by the robot processes' own counts; "
              f"per topic off by at most {worst} (counts are read between two diagnostics: a message put while they "
              f"were read lands on either side)")
        for topic, (s, r) in sorted(loss.items()):
            print(f"  {topic:<28} sent {s:>6}  recorded {r:>6}")
        two = Deployment(["r1", "r2"], Path(tmp) / "two")
        try:
            cpu2, rss2 = two.router_load(WINDOW)
        finally:
            two.close()
        print(f"router at default rates: one robot {cpu1:.1f} % CPU, {rss1:.1f} MB; two robots {cpu2:.1f} % CPU, "
              f"{rss2:.1f} MB")
        for ns in ("r1", "r2"):
            both = recording_loss(Path(tmp) / "two" / f"{ns}.mcap", ns)
            sent, kept = sum(s for s, _ in both.values()), sum(r for _, r in both.values())
            print(f"  with two robots, {ns} at its base: {kept} of {sent} messages recorded")
        out = ROOT / "runs" / "bench" / "router.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"hops": hops, "goal_to_motion_s": motion, "loss": loss,
                                   "router": {"one": [cpu1, rss1], "two": [cpu2, rss2]}}, indent=1))
        print(f"figures: {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
