"""The launcher stops every component on Ctrl-C and SIGTERM, and even a SIGKILLed launcher leaves no process behind."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests.support.procs import free_port, processes_mentioning

pytestmark = pytest.mark.e2e


def start_until_ready(tmp_path) -> tuple[subprocess.Popen[str], str, list[str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "trundle", "run", "--zenoh", endpoint, "--out-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    lines: list[str] = []
    ready = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "all components ready" in line:
                ready.set()

    threading.Thread(target=pump, daemon=True).start()
    if not ready.wait(timeout=60):
        proc.kill()
        pytest.fail("stack not ready within 60 s:\n" + "".join(lines[-30:]))
    return proc, endpoint, lines


def wait_gone(endpoint: str, timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = processes_mentioning(endpoint)
        if not left:
            return []
        time.sleep(0.1)  # polling /proc for exits under a deadline
    return processes_mentioning(endpoint)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_everything(tmp_path, sig):
    proc, endpoint, lines = start_until_ready(tmp_path)
    assert len(processes_mentioning(endpoint)) >= 7  # the launcher's children, each its own process
    proc.send_signal(sig)
    code = proc.wait(timeout=40)
    assert code == 130, "".join(lines[-30:])
    assert wait_gone(endpoint, 5.0) == []
    run_dir = next(tmp_path.iterdir())
    assert (run_dir / "run.mcap").stat().st_size > 0  # the recorder closed its file on the way out
    shutdown = json.loads((run_dir / "summary.json").read_text())["shutdown_s"]
    assert set(shutdown) >= {"control", "planning", "localization", "bridge", "emu", "record", "view"}
    assert max(shutdown.values()) <= 2.0, shutdown  # each process, once asked, stopped within 2 s


def test_killed_launcher_leaves_no_orphans(tmp_path):
    proc, endpoint, _ = start_until_ready(tmp_path)
    proc.kill()
    proc.wait(timeout=10)
    assert wait_gone(endpoint, 15.0) == []

