"""bridge.bus_health: a fault is reported once when it starts and once when frames come back."""

from __future__ import annotations

import pytest

from bridge.bus_health import BusHealth


def test_errors_fault_once_and_the_next_frame_recovers_with_the_outage_duration():
    h = BusHealth(silence_timeout=0.5)
    assert h.frame(0.0) is None and not h.faulted
    first = h.error(1.0, "send failed: Network is down")
    assert first is not None and first.fault and "Network is down" in first.reason
    assert h.error(1.01, "receive failed: Network is down") is None  # the same fault: not reported again
    assert h.check(5.0) is None  # already faulted: silence adds nothing
    assert h.faulted and h.reason == "send failed: Network is down"
    back = h.frame(3.5)
    assert back is not None and not back.fault and back.duration == pytest.approx(2.5)
    assert not h.faulted and h.faults == 1
    assert h.error(4.0, "again") is not None and h.faults == 2


def test_silence_is_a_fault_only_once_frames_have_been_seen_and_only_past_the_timeout():
    h = BusHealth(silence_timeout=0.5)
    assert h.check(100.0) is None  # nothing ever heard: start-up, not a fault (bring-up reports that)
    h.frame(100.0)
    assert h.check(100.5) is None  # exactly the timeout: still fine
    change = h.check(100.51)
    assert change is not None and change.fault and "no frame received for 0.51 s" in change.reason
    assert h.frame(101.0) is not None and not h.faulted


def test_a_frame_queued_before_the_fault_does_not_end_it():
    h = BusHealth(silence_timeout=0.5)
    h.frame(10.0, stamp=1000.0)
    assert h.error(11.0, "receive failed: Network is down", stamp=1001.0) is not None
    assert h.frame(11.01, stamp=1000.9) is None and h.faulted  # sent before the link went down: still faulted
    back = h.frame(14.0, stamp=1004.0)
    assert back is not None and not back.fault and not h.faulted


def test_timeout_must_be_positive():
    with pytest.raises(ValueError, match="must be > 0"):
        BusHealth(0.0)


def test_a_bridge_that_did_not_run_does_not_call_the_bus_silent():
    h = BusHealth(silence_timeout=0.5)
    h.frame(10.0)
    assert h.check(10.2) is None
    assert h.check(10.9) is None  # 0.7 s between checks: the bridge was stopped, so that was not heard silence
    assert h.check(11.1) is None  # 0.4 s of silence heard since
    change = h.check(11.3)  # 0.6 s heard: the bus is silent
    assert change is not None and change.fault and "no frame received for 0.60 s" in change.reason
