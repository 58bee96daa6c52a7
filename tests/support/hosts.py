"""Test hosts: Linux network namespaces joined by veth pairs, made and removed by the test that uses them.

Each host has its own loopback, addresses and ports, so the processes of one cannot reach another's loopback: what
crosses goes over the veth link, and a link taken down (`set_link`) is a real link loss (this kernel has no netem, so
loss and delay are not available). Needs root and iproute2; `unavailable()` says why not, for a skip.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import time
from typing import Any


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


def unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2)"
    probe = f"trnprobe{os.getpid()}"
    made = _ip("netns", "add", probe)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


class Hosts:
    """Namespaces named trn<pid><name>, veth pairs between them; `close` kills what runs in them and removes them."""

    def __init__(self) -> None:
        self.tag = f"trn{os.getpid() % 100000}"
        self.names: list[str] = []
        self.procs: list[subprocess.Popen[Any]] = []
        self._links = 0

    def add(self, name: str) -> str:
        ns = f"{self.tag}{name}"
        done = _ip("netns", "add", ns)
        assert done.returncode == 0, done.stderr
        self.names.append(ns)
        assert _ip("-n", ns, "link", "set", "lo", "up").returncode == 0
        return ns

    def link(self, a: str, b: str, subnet: int) -> tuple[str, str, str, str]:
        """A veth pair between hosts a and b, addressed 10.231.<subnet>.1 (a) and .2 (b); (ip_a, ip_b, dev_a, dev_b)."""
        self._links += 1
        dev_a, dev_b = f"{self.tag}a{self._links}", f"{self.tag}b{self._links}"
        for args in (("link", "add", dev_a, "type", "veth", "peer", "name", dev_b),
                     ("link", "set", dev_a, "netns", a), ("link", "set", dev_b, "netns", b),
                     ("-n", a, "addr", "add", f"10.231.{subnet}.1/24", "dev", dev_a),
                     ("-n", b, "addr", "add", f"10.231.{subnet}.2/24", "dev", dev_b),
                     ("-n", a, "link", "set", dev_a, "up"), ("-n", b, "link", "set", dev_b, "up")):
            done = _ip(*args)
            assert done.returncode == 0, f"ip {' '.join(args)}: {done.stderr}"
        return f"10.231.{subnet}.1", f"10.231.{subnet}.2", dev_a, dev_b

    def set_link(self, host: str, dev: str, up: bool) -> None:
        done = _ip("-n", host, "link", "set", dev, "up" if up else "down")
        assert done.returncode == 0, done.stderr

    def popen(self, host: str, argv: list[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start `argv` in `host` (ip netns exec execs it: the pid is the program's own)."""
        proc = subprocess.Popen(["ip", "netns", "exec", host, *argv], **kwargs)
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
        for ns in self.names:  # whatever else still runs there (the launchers' children)
            pids = _ip("netns", "pids", ns).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        for ns in self.names:
            while _ip("netns", "pids", ns).stdout.split() and time.monotonic() < deadline:
                time.sleep(0.05)  # the killed processes are reaped by their parents
            _ip("netns", "del", ns)  # the veth pairs go with their namespaces
        for proc in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5)
