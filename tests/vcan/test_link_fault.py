"""The bus going away and coming back: `ip link set vcan0 down`, then up. The bridge reports the fault on its status
topic (robot/diagnostics, level ERROR), keeps running, and resumes when the link is up with no restart: the axes,
idled by their watchdogs during the outage, are re-armed once fresh commands flow (bridge.rearm = watchdog, the
default) and commands move the wheels again."""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator

import pytest

from tests.vcan.conftest import START_TIMEOUT, Latest, Procs, command, ip_link, link_restored, mean_velocity
from trundle import msgs, topics

pytestmark = [pytest.mark.timeout(300),
              pytest.mark.skipif(os.geteuid() != 0, reason="`ip link set vcan0 down` needs root (the VM runs as root)")]


def bridge_status(diag) -> tuple[int, str] | None:
    for st in diag.status:
        if st.name == "bridge":
            return int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level), st.message
    return None


@contextlib.contextmanager
def commanding(session, left: float, right: float, rate_hz: float = 10.0) -> Iterator[None]:
    """wheels/cmd [rad/s] at rate_hz from a thread while the block runs, as a live control process sends them."""
    stop = threading.Event()
    key = topics.robot_key("robot", topics.WHEEL_CMD)

    def run() -> None:
        while not stop.wait(1 / rate_hz):  # pacing a publisher, not synchronisation
            msg = msgs.joint_state(time.time(), list(topics.WHEEL_JOINTS), velocity=[left, right])
            session.put(key, msgs.encode(msg, msgs.JOINT_STATE))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


def test_link_down_is_reported_survived_and_recovered_without_a_restart(session, procs: Procs):
    diagnostics = Latest(session, topics.DIAGNOSTICS)
    wheels = Latest(session, topics.WHEEL_STATE)
    procs.start("emu")
    bridge = procs.start("bridge")
    bridge.wait_for("both axes in CLOSED_LOOP_CONTROL", START_TIMEOUT)
    diagnostics.wait(lambda d: bridge_status(d) == (msgs.OK, "running"), 30, "bridge diagnostics OK")

    with link_restored("vcan0"):
        ip_link("vcan0", "down")
        fault = diagnostics.wait(lambda d: (bridge_status(d) or (0, ""))[0] == msgs.ERROR, 20, "bridge fault")
        assert "CAN bus fault" in bridge_status(fault)[1] and "Network is down" in bridge_status(fault)[1]
        time.sleep(2.0)  # an outage longer than the controllers' watchdog timeout
        assert procs.procs["bridge"].poll() is None, "the bridge died on a downed link"
        ip_link("vcan0", "up")
    bridge.wait_for("back after", 30)
    with commanding(session, 0.0, 0.0):  # control, alive all along, keeps commanding: fresh commands flow
        bridge.wait_for("re-arming left_wheel_joint", 30)
        diagnostics.wait(lambda d: bridge_status(d) == (msgs.OK, "running"), 30, "bridge diagnostics OK again")
    restarted = time.monotonic()
    wheels.wait(lambda s: True, 20, "wheel state after the outage")
    command(session, 2.0, 2.0, seconds=4.0)
    left, right = mean_velocity(wheels.since(time.monotonic() - 1.0))
    assert left == pytest.approx(2.0, rel=0.05) and right == pytest.approx(2.0, rel=0.05)
    assert procs.procs["bridge"].poll() is None and wheels.since(restarted)
    link_lines = [line for line in bridge.text().splitlines() if "CAN bus" in line]
    assert sum("CAN bus fault" in line for line in link_lines) == 1, link_lines  # once, not once per failed frame
