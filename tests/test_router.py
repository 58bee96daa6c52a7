"""`trundle router` (tools.runtime.router): a real router-mode Zenoh process that routes between client sessions,
listens on loopback only unless allowed otherwise, and stops cleanly on SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from tests.support.procs import Lines, free_port, listening_addresses, processes_mentioning
from tools.runtime.router import router_config
from trundle.config import ConfigError, load_config
from trundle.transport import zenoh_config

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT = 30.0  # [s] for the router to listen (a Python start and a Zenoh session on a busy machine)


def client(endpoint: str) -> zenoh.Session:
    """A client-mode session that reaches the others only through the router at `endpoint`."""
    return zenoh.open(zenoh_config([], [endpoint], mode="client"))


@contextmanager
def router(*args: str) -> Iterator[tuple[subprocess.Popen[str], Lines]]:
    proc = subprocess.Popen([sys.executable, "-m", "trundle", "router", *args], cwd=ROOT, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        yield proc, Lines(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def test_the_router_routes_between_clients_on_loopback_and_stops_on_sigterm():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with router("--listen", endpoint) as (proc, lines):
        lines.wait_for(f"listening on {endpoint}", START_TIMEOUT)
        assert listening_addresses(port) == {"0100007F"}  # 127.0.0.1 only
        a, b = client(endpoint), client(endpoint)
        try:
            got: list[bytes] = []
            arrived = threading.Event()

            def on_sample(sample: zenoh.Sample) -> None:
                got.append(sample.payload.to_bytes())
                arrived.set()

            sub = b.declare_subscriber("robot/goal_pose", on_sample)
            lines.wait_for("serving 2 session(s): client", START_TIMEOUT)  # both clients linked to the router
            deadline = time.monotonic() + START_TIMEOUT
            while not arrived.is_set() and time.monotonic() < deadline:
                a.put("robot/goal_pose", b"goal")  # until the router has propagated b's subscription to a
                arrived.wait(0.2)
            assert got and got[0] == b"goal"  # carried by the router: two clients never link directly
            sub.undeclare()
        finally:
            a.close()
            b.close()
        lines.wait_for("serving 0 session(s)", START_TIMEOUT)
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - sent < 2.0, "the router took more than 2 s to stop on SIGTERM"
        lines.wait_for("router stopped", 1.0)
    assert processes_mentioning(endpoint) == []


def test_an_address_off_loopback_is_refused_without_allow_remote_naming_the_key():
    with pytest.raises(ConfigError, match=r"router.listen 'tcp/0.0.0.0:7448' is not on loopback.*allow_remote"):
        load_config(overrides=['router.listen=["tcp/0.0.0.0:7448"]'])
    with pytest.raises(ConfigError, match=r"router\.listen is empty"):
        load_config(overrides=["router.listen=[]"])
    allowed = load_config(overrides=['router.listen=["tcp/0.0.0.0:7448"]', "router.allow_remote=true"])
    assert allowed.router.listen == ["tcp/0.0.0.0:7448"]
    assert load_config().router.listen == ["tcp/127.0.0.1:7448"]  # the default: loopback

    port = free_port()
    with router("--listen", f"tcp/0.0.0.0:{port}") as (proc, lines):
        assert proc.wait(timeout=START_TIMEOUT) == 2
        lines.wait_for("is not on loopback", 1.0)
        assert listening_addresses(port) == set()


def test_a_router_config_is_router_mode_without_multicast():
    conf = router_config(["tcp/127.0.0.1:7448"], ["tcp/127.0.0.1:7449"])
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7449"]
