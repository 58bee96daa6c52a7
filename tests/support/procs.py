"""Processes under test: a free loopback port for a private Zenoh endpoint, the processes still running that
mention a text (the orphan check every multi-process test ends with), and a process's stderr lines to wait on."""

from __future__ import annotations

import os
import queue
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import IO


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def processes_mentioning(text: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            pids.append(int(entry.name))
    return pids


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
