"""Bridge throughput on a saturated bus: at least 9,000 frames/s sustained with zero loss, against bare python-can.

`bench.canload` fills a 1 Mbit/s virtual bus around the robot's two axes, sent in turn to a bare python-can receiver
(the baseline) and to the bridge (no frame shed), counted on its can/rx mirror.
Details: docs/benchmarks.md#bench_bridge
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

from bench.stack import CLK_TCK, ROOT, free_port, processes
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.latency import summary, unpack
from trundle.odrive import protocol
from trundle.odrive.protocol import Cmd
from trundle.transport import Counter, alive_key, open_session, subscribe

RATE = 9000.0  # frames/s
SECONDS = float(os.environ.get("TRUNDLE_BENCH_LOAD_SECONDS", "6"))
PY = sys.executable


def send(endpoint: str) -> int:
    done = subprocess.run([PY, "-m", "bench.canload", "send", endpoint, str(RATE), str(SECONDS)], cwd=ROOT,
                          capture_output=True, text=True, timeout=SECONDS + 60)
    return int(done.stdout.split()[0])


def bare(endpoint: str) -> tuple[int, int, float]:
    """(sent, received, frames/s) through a bare python-can receiver."""
    counter = subprocess.Popen([PY, "-m", "bench.canload", "count", endpoint, str(SECONDS + 30)], cwd=ROOT,
                               stdout=subprocess.PIPE, text=True)
    assert counter.stdout is not None and counter.stdout.readline().strip() == "ready"
    sent = send(endpoint)
    received, first, last = counter.communicate(timeout=60)[0].split()
    span = float(last) - float(first)
    return sent, int(received), int(received) / span if span > 0 else 0.0


def through_bridge(endpoint: str) -> tuple[int, int, float, dict[str, float], float]:
    """(sent, frames on can/rx, frames/s, frame age at the bridge, bridge CPU %) with the bridge on the bus."""
    lock = threading.Lock()
    seen: list[tuple[float, int]] = []  # (arrival, load frames in one can/rx message)
    ready = threading.Event()

    def on_rx(m: object) -> None:
        n = sum(1 for f in m.frames if int(f.id) & protocol.CMD_MASK != Cmd.HEARTBEAT)  # type: ignore[attr-defined]
        with lock:
            seen.append((time.monotonic(), n))

    with open_session(ZenohConfig(endpoint=endpoint)) as session:
        sub = subscribe(session, topics.robot_key("robot", topics.CAN_RX), msgs.CAN_FRAME_ARRAY, on_rx, Counter())
        token = session.liveliness().declare_subscriber(alive_key("robot", "bridge"), lambda _s: ready.set(),
                                                        history=True)
        bridge = subprocess.Popen([PY, "-m", "trundle", "bridge", "--zenoh", endpoint,
                                   "--set", "bridge.max_frame_lag=0", "--set", "bridge.startup_timeout=60"], cwd=ROOT,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(3.0)  # the bridge starts (imports) before the load: start-up is not its throughput
            before = processes(f"bridge --zenoh {endpoint}")
            t0 = time.monotonic()
            sent = send(endpoint)
            after, dt = processes(f"bridge --zenoh {endpoint}"), time.monotonic() - t0
            cpu = sum((p.ticks - before[pid].ticks) for pid, p in after.items() if pid in before) / CLK_TCK / dt * 100
            ages: list[float] = []
            for reply in session.get(f"robot/_stats/bridge?since={time.time() - dt - 5}", timeout=10.0):
                if reply.ok is not None:
                    ages = [lat for _t, lat in unpack(json.loads(reply.ok.payload.to_string())["frame_age"])]
            quiet = time.monotonic()
            while time.monotonic() - quiet < 1.5:  # until the mirror has been quiet for 1.5 s
                with lock:
                    newest = seen[-1][0] if seen else 0.0
                quiet = max(quiet, newest)
                time.sleep(0.1)  # polling the mirror's subscriber
        finally:
            bridge.send_signal(signal.SIGINT)
            bridge.wait(timeout=30)
            token.undeclare()
            sub.undeclare()
    with lock:
        total = sum(n for _t, n in seen)
        span = seen[-1][0] - seen[0][0] if len(seen) > 1 else 0.0
    return sent, total, total / span if span > 0 else 0.0, summary(ages), cpu


def main() -> int:
    print(f"load: {RATE:.0f} frames/s for {SECONDS:g} s through python-can's send on the Zenoh virtual bus")
    sent, received, rate = bare(f"tcp/127.0.0.1:{free_port()}")
    print(f"baseline: bare python-can receiver   {received}/{sent} frames, {rate:8.0f} frames/s")
    sent_b, total, rate_b, age, cpu = through_bridge(f"tcp/127.0.0.1:{free_port()}")
    ok = total == sent_b and rate_b >= RATE * 0.99
    print(f"bridge (decoded, mirrored on can/rx) {total}/{sent_b} frames, {rate_b:8.0f} frames/s (ratio to baseline "
          f"{rate_b / rate if rate else float('nan'):.2f}), frame age p50 {1e3 * age['p50']:.2f} ms p99 "
          f"{1e3 * age['p99']:.2f} ms, bridge CPU {cpu:.0f} %  target >= 9000 frames/s, zero loss: "
          f"{'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
