"""Processes under test: a free loopback port for a private Zenoh endpoint and the processes still running that
mention a text (the orphan check every multi-process test ends with), both the benches' own (`bench.stack`); a
process's stderr lines to wait on; the addresses a port listens on."""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from pathlib import Path
from typing import IO

from bench.stack import free_port, processes

__all__ = ["Lines", "free_port", "listening_addresses", "processes_mentioning"]


def processes_mentioning(text: str) -> list[int]:
    """The pids of the processes (this one aside) whose command line contains `text`."""
    return sorted(processes(text))


class Lines:
    """Collects a process's stderr lines in a thread, so the test can wait for one with a timeout (and learns at once
    when the process has exited instead)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.q: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self.ended = False
        assert proc.stderr is not None
        self._t = threading.Thread(target=self._pump, args=(proc.stderr,), daemon=True)
        self._t.start()

    def _pump(self, stream: IO[str]) -> None:
        for line in stream:
            self.q.put(line)
        self.q.put(None)  # the process closed its stderr: it has exited

    def wait_for(self, text: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while not self.ended and (left := deadline - time.monotonic()) > 0:
            try:
                line = self.q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                self.ended = True
                break
            self.seen.append(line)
            if text in line:
                return line
        why = "before the process exited" if self.ended else f"within {timeout:g} s"
        raise AssertionError(f"{text!r} not logged {why}; got:\n{''.join(self.seen)[-4000:]}")

    def text(self) -> str:
        """Everything logged so far."""
        while not self.q.empty():
            line = self.q.get_nowait()
            if line is not None:
                self.seen.append(line)
        return "".join(self.seen)

    def rest(self) -> str:
        """Everything logged, once the process has exited."""
        self._t.join(timeout=5)
        return self.text()


def listening_addresses(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on `port` (/proc/net/tcp and tcp6, hex as the kernel
    writes them: 0100007F is 127.0.0.1)."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, hexport = local.rsplit(":", 1)
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                out.add(addr)
    return out
