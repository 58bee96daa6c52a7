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
