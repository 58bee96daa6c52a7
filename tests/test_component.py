"""The shared process shell: stop on SIGINT/SIGTERM, once, even when a second signal lands inside the handler."""

from __future__ import annotations

import signal
import threading

from trundle.component import stop_on_signals


def test_a_signal_inside_the_stop_handler_does_not_reenter_it():
    # PR_SET_PDEATHSIG can deliver SIGTERM again while the handler is inside Event.set() holding its lock; a handler
    # that calls set() again there deadlocks (here: recurses). Simulate the nested delivery from within set().
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    calls = []

    class NestedSignal(threading.Event):
        def set(self) -> None:
            calls.append(1)
            if len(calls) < 5:
                signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)  # the second signal, mid-set()
            super().set()

    try:
        stop = NestedSignal()
        stop_on_signals(stop, "test")
        signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        assert stop.is_set()
        assert len(calls) == 1
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def test_real_time_priority_is_set_by_the_real_time_commands_only(monkeypatch):
    import os

    from trundle import realtime
    from trundle.config import load_config

    calls: list[tuple[int, int, int]] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: calls.append(
        (pid, policy, param.sched_priority)))
    monkeypatch.setattr(realtime, "threads", lambda: [])
    cfg = load_config(None, [])
    for command in ("record", "view", "planning", "run"):
        assert realtime.apply(cfg, command) is False
    assert calls == []
    for command in ("emu", "bridge", "localization", "control"):
        assert realtime.apply(cfg, command) is True
    assert calls == [(0, os.SCHED_FIFO, 20)] * 4
    assert realtime.apply(load_config(None, ["realtime.priority=0"]), "bridge") is False and len(calls) == 4


def test_without_the_privilege_a_real_time_command_says_so_and_runs_normally(monkeypatch, caplog):
    import os

    from trundle import realtime
    from trundle.config import load_config

    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level("WARNING"):
        assert realtime.apply(load_config(None, []), "control") is False
    assert "no real-time priority" in caplog.text and "ulimit -r 20" in caplog.text
