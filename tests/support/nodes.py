"""One process under test on a private Zenoh endpoint: `launched` starts `trundle <component>` and waits for its
liveliness token, `Stream` collects one topic's messages to wait on, `stamp_key` tells outputs apart by the stamp of
the input they came from, `retries` waits for a queryable to answer."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tests.support.procs import free_port
from trundle import topics
from trundle.config import ZenohConfig
from trundle.transport import Counter, alive_key, open_session, subscribe

NS = "robot"  # the robot namespace every single-process test runs in


class Stream:
    """Every message of one topic, in arrival order; `wait_for` blocks until one matches (or a deadline)."""

    def __init__(self, session: Any, topic: topics.Topic) -> None:
        self.items: list[Any] = []
        self.cond = threading.Condition()
        self.sub = subscribe(session, topics.robot_key(NS, topic), topic.type, self._on, Counter())

    def _on(self, msg: Any) -> None:
        with self.cond:
            self.items.append(msg)
            self.cond.notify_all()

    def count(self) -> int:
        with self.cond:
            return len(self.items)

    def snapshot(self, start: int = 0) -> list[Any]:
        with self.cond:
            return list(self.items[start:])

    def wait_index(self, pred: Callable[[Any], bool], timeout: float = 30.0, start: int = 0) -> int | None:
        """The index of the first message from `start` on that satisfies `pred`, or None at the deadline."""
        deadline = time.monotonic() + timeout
        i = start
        with self.cond:
            while True:
                while i < len(self.items):
                    if pred(self.items[i]):
                        return i
                    i += 1
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self.cond.wait(remaining)

    def wait_for(self, pred: Callable[[Any], bool], timeout: float = 30.0, start: int = 0) -> Any:
        """The first message from index `start` on that satisfies `pred`, or None at the deadline."""
        i = self.wait_index(pred, timeout, start)
        return None if i is None else self.snapshot(i)[0]

    def wait_count(self, n: int, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        with self.cond:
            return self.cond.wait_for(lambda: len(self.items) >= n, max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        self.sub.undeclare()


@contextlib.contextmanager
def launched(component: str, log_file: Path, *overrides: str) -> Iterator[Any]:
    """`trundle <component>` on a free endpoint, ready (liveliness token seen); SIGINT at the end must exit 0."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohConfig(endpoint=endpoint))
    cmd = [sys.executable, "-m", "trundle", component, "--zenoh", endpoint]
    for override in overrides:
        cmd += ["--set", override]
    with open(log_file, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True)
    ready = threading.Event()
    token_sub = session.liveliness().declare_subscriber(alive_key(NS, component), lambda _s: ready.set(),
                                                        history=True)
    try:
        assert ready.wait(60), f"{component} did not announce itself:\n{log_file.read_text()}"
        yield session
    finally:
        token_sub.undeclare()
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait(timeout=10)
        session.close()
        assert code == 0, f"{component} exited {code}:\n{log_file.read_text()}"


def stamp_key(m: Any) -> tuple[int, int]:
    s = m if hasattr(m, "nanosec") else m.header.stamp
    return int(s.sec), int(s.nanosec)


def retries(timeout: float = 30.0, pace: float = 0.05):
    """Attempts until a deadline, `pace` apart: a new peer link takes a moment before samples get through."""
    deadline = time.monotonic() + timeout
    pause = threading.Event()
    while time.monotonic() < deadline:
        yield
        pause.wait(pace)
