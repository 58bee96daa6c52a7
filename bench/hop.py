"""A bare one-way Zenoh hop between two processes: the baseline the stack's sensing-to-actuation latency is judged
against. The publisher (the caller's process) puts a stamped sensor_msgs/JointState at the stack's rate through
`trundle.transport` (the stack's own Zenoh configuration); a subscriber process decodes it in the stack's kind of
handler and records receive time minus send time. `python -m bench.hop ENDPOINT SECONDS` is that subscriber.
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


def subscriber(endpoint: str, seconds: float) -> int:
    latencies: list[float] = []
    with open_session(ZenohConfig(endpoint=endpoint)) as session:
        sub = subscribe(session, KEY, msgs.JOINT_STATE,
                        lambda m, arrival: latencies.append(arrival - msgs.to_seconds(m.header.stamp)), Counter(),
                        timed=True)
        print("ready", flush=True)
        time.sleep(seconds)  # the window the publisher sends in
        sub.undeclare()
    print(json.dumps(latencies), flush=True)
    return 0


def measure(endpoint: str, rate_hz: float, seconds: float) -> list[float]:
    """One-way latencies [s] of `rate_hz` messages for `seconds`, publisher here, subscriber in a child process."""
    with open_session(ZenohConfig(endpoint=endpoint)) as session:
        pub = Publisher(session, KEY, msgs.JOINT_STATE)
        child = subprocess.Popen([sys.executable, "-m", "bench.hop", endpoint, str(seconds + 2.0)],
                                 stdout=subprocess.PIPE, text=True)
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
    sys.exit(subscriber(sys.argv[1], float(sys.argv[2])))
