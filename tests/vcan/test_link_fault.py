"""The bus going away and coming back: `ip link set vcan0 down`, then up. The bridge reports the fault on its status
topic (robot/diagnostics, level ERROR), keeps running, and resumes when the link is up with no restart: the axes,
idled by their watchdogs during the outage, are re-armed and commands move the wheels again."""

from __future__ import annotations

import os
import time

import pytest

from tests.vcan.conftest import START_TIMEOUT, Latest, Procs, ip_link, link_restored
from tests.vcan.test_emulator_bridge import command, mean_velocity
from trundle import msgs, topics

pytestmark = [pytest.mark.timeout(300),
              pytest.mark.skipif(os.geteuid() != 0, reason="`ip link set vcan0 down` needs root (the VM runs as root)")]


def bridge_status(diag) -> tuple[int, str] | None:
    for st in diag.status:
        if st.name == "bridge":
            return int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level), st.message
    return None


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
    diagnostics.wait(lambda d: bridge_status(d) == (msgs.OK, "running"), 30, "bridge diagnostics OK again")
    bridge.wait_for("back after", 30)
    bridge.wait_for("re-arming left_wheel_joint", 30)
    restarted = time.monotonic()
    wheels.wait(lambda s: True, 20, "wheel state after the outage")
    command(session, 2.0, 2.0, seconds=4.0)
    left, right = mean_velocity(wheels.since(time.monotonic() - 1.0))
    assert left == pytest.approx(2.0, rel=0.05) and right == pytest.approx(2.0, rel=0.05)
    assert procs.procs["bridge"].poll() is None and wheels.since(restarted)
    link_lines = [line for line in bridge.text().splitlines() if "CAN bus" in line]
    assert sum("CAN bus fault" in line for line in link_lines) == 1, link_lines  # once, not once per failed frame
