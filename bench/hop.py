"""A bare one-way Zenoh hop between two processes: the baseline the stack's sensing-to-actuation latency is judged
against. The publisher (the caller's process) puts a stamped sensor_msgs/JointState at the stack's rate through
`trundle.transport` (the stack's own Zenoh configuration); a subscriber process decodes it in the stack's kind of
handler and records receive time minus send time. `python -m bench.hop ENDPOINT SECONDS [ROUTER]` is that
subscriber; with ROUTER (a `trundle router`'s endpoint) it is a client of that router, and the publisher a peer that
joins it, so the hop is the two legs through the router.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

from trundle import msgs
from trundle.config import ZenohConfig
from trundle.transport import Counter, Publisher, open_session, subscribe

KEY = "bench/hop"


def subscriber(endpoint: str, seconds: float, router: str | None = None) -> int:
    latencies: list[float] = []
    cfg = ZenohConfig(endpoint=endpoint) if router is None else ZenohConfig(mode="client", connect=[router])
    with open_session(cfg) as session:
        sub = subscribe(session, KEY, msgs.JOINT_STATE,
                        lambda m, arrival: latencies.append(arrival - msgs.to_seconds(m.header.stamp)), Counter(),
                        timed=True)
        print("ready", flush=True)
        time.sleep(seconds)  # the window the publisher sends in
        sub.undeclare()
    print(json.dumps(latencies), flush=True)
    return 0


def measure(endpoint: str, rate_hz: float, seconds: float, router: str | None = None) -> list[float]:
    """One-way latencies [s] of `rate_hz` messages for `seconds`, publisher here, subscriber in a child process
    (through `router` if given)."""
    cfg = ZenohConfig(endpoint=endpoint, connect=[] if router is None else [router])
    with open_session(cfg) as session:
        pub = Publisher(session, KEY, msgs.JOINT_STATE)
        child = subprocess.Popen([sys.executable, "-m", "bench.hop", endpoint, str(seconds + 2.0),
                                  *([] if router is None else [router])], stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        while not pub._pub.matching_status.matching:  # the subscriber's declaration reached this session
            time.sleep(0.01)
        time.sleep(0.5)  # the link's first messages pay for its set-up: not part of a hop
        period, start, k = 1.0 / rate_hz, time.monotonic(), 0
        pause = threading.Event()
        while time.monotonic() - start < seconds:
            k += 1
            pub.put(msgs.joint_state(time.time(), ["a", "b"], velocity=[1.0, 2.0]))
            pause.wait(max(0.0, start + k * period - time.monotonic()))
        out, _ = child.communicate(timeout=seconds + 30)
    return list(json.loads(out.strip().splitlines()[-1]))


if __name__ == "__main__":
    sys.exit(subscriber(sys.argv[1], float(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else None))
