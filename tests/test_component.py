"""The shared process shell: stop on SIGINT/SIGTERM, once, even when a second signal lands inside the handler."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

from trundle.component import glue_negative_lists, stop_on_signals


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


def test_the_stop_signal_also_sets_the_events_main_threads_wait_on():
    # planning's main thread waits on its own wake-up event (up to 1 s); without it being set on the signal, each
    # stop of planning took 0.5-1.0 s
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        stop, wakes = threading.Event(), [threading.Event(), threading.Event()]
        stop_on_signals(stop, "test", wakes)
        assert not any(w.is_set() for w in wakes)
        signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)
        assert stop.is_set() and all(w.is_set() for w in wakes)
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
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: None)  # never pin the test process itself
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
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: None)
    with caplog.at_level("WARNING"):
        assert realtime.apply(load_config(None, []), "control") is False
    assert "no real-time priority" in caplog.text and "ulimit -r 20" in caplog.text


def test_realtime_cpus_pins_the_real_time_path_and_nothing_else(monkeypatch, caplog):
    import os

    from trundle import realtime
    from trundle.config import load_config

    assert realtime.pinned_cpus([-1], {0, 1, 2, 3}) == {3}
    assert realtime.pinned_cpus([0, -1], {2, 5}) == {2, 5}
    assert realtime.pinned_cpus([7], {0, 1}) == set()  # out of range: not pinned rather than refused at start
    pinned: list[tuple[int, set[int]]] = []
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: pinned.append((pid, set(cpus))))
    monkeypatch.setattr(realtime, "threads", lambda: [101, 102])  # Zenoh's threads, say
    assert realtime.pin(load_config(None, []), "bridge") == set() and pinned == []  # off by default
    cfg = load_config(None, ["realtime.cpus=[-1]"])
    for command in ("record", "view", "planning", "run"):
        assert realtime.pin(cfg, command) == set()
    assert pinned == []
    assert realtime.pin(cfg, "bridge") == {1}
    assert pinned == [(0, {1}), (101, {1}), (102, {1})]  # the process and every thread it has
    assert realtime.pin(load_config(None, ["realtime.cpus=[]"]), "control") == set() and len(pinned) == 3

    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    with caplog.at_level("WARNING"):
        assert realtime.pin(cfg, "control") == set()
    assert "not pinned to CPUs [1]" in caplog.text and "realtime.cpus = []" in caplog.text


def test_a_list_with_a_negative_first_value_is_the_option_s_value_not_an_option():
    assert glue_negative_lists(["--goal", "-1,2,0"]) == ["--goal=-1,2,0"]
    assert glue_negative_lists(["--from", "-0.5,-1e-3,-1.2", "--to", "1,2,0"]) == [
        "--from=-0.5,-1e-3,-1.2", "--to", "1,2,0"]
    assert glue_negative_lists(["--goal", "-h"]) == ["--goal", "-h"]  # an option stays an option
    assert glue_negative_lists(["--goal=-1,2,0", "-1,2"]) == ["--goal=-1,2,0", "-1,2"]  # already has its value
    assert glue_negative_lists(["-1,2,0"]) == ["-1,2,0"]


def test_poses_with_negative_coordinates_are_accepted_as_typed():
    plan = subprocess.run([sys.executable, "-m", "trundle", "plan", "--from", "-0.5,-1,-1.2", "--to", "-1,2,0"],
                          capture_output=True, text=True, timeout=120)
    assert plan.returncode == 0, plan.stderr
    assert "x=-0.500 m  y=-1.000 m  theta=-1.2000 rad" in plan.stdout
    assert "x=-1.000 m  y=2.000 m" in plan.stdout
    # the launcher takes the goal the same way: it gets as far as the config (refused here), not an argparse error
    run = subprocess.run([sys.executable, "-m", "trundle", "run", "--goal", "-1,2,0", "--set", "control.rate_hz=0"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "expected one argument" not in run.stderr
    assert "'control.rate_hz' must be > 0" in run.stderr
