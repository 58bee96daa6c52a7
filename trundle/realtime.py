"""Real-time scheduling of the processes on the real-time path (config section `realtime`).

The emulator, the bridge, localization and control take SCHED_FIFO at realtime.priority once ready, and are pinned
together to realtime.cpus if set; without the privilege they log once and run with normal scheduling.
Details: docs/runtime.md#realtime
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable

from trundle.config import Config

log = logging.getLogger(__name__)

REALTIME_COMMANDS = frozenset({"emu", "bridge", "localization", "control"})  # `trundle COMMAND`
command: str | None = None  # the `trundle COMMAND` this process runs as, set by run_main


def threads() -> list[int]:
    """The ids of this process's threads (Linux)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def on_every_thread(call: Callable[[int], None]) -> None:
    """`call(0)` for this process, then `call(tid)` for each of its threads that exist now (Zenoh's, numpy's BLAS
    pool: all of the process, not just this thread); threads started later inherit what was set. OSError goes up."""
    call(0)
    for tid in threads():
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            call(tid)


def pinned_cpus(wanted: list[int], allowed: set[int]) -> set[int]:
    """The CPUs of `wanted` (indexes into the sorted `allowed`, negative from the end; out of range ones dropped);
    empty for no pinning."""
    ordered = sorted(allowed)
    return {ordered[i] for i in wanted if -len(ordered) <= i < len(ordered)}


def pin(cfg: Config, component: str) -> set[int]:
    """Pin every thread of this process to realtime.cpus if command `component` is on the real-time path; the CPUs
    it is pinned to (empty: not pinned)."""
    if component not in REALTIME_COMMANDS or not cfg.realtime.cpus or not hasattr(os, "sched_setaffinity"):
        return set()
    cpus = pinned_cpus(cfg.realtime.cpus, os.sched_getaffinity(0))
    if not cpus:
        return set()
    try:
        on_every_thread(lambda tid: os.sched_setaffinity(tid, cpus))
    except OSError as exc:
        log.warning("%s: not pinned to CPUs %s (%s); set realtime.cpus = [] to silence this", component,
                    sorted(cpus), exc.strerror or exc)
        return set()
    log.info("%s: pinned to CPU %s", component, ",".join(map(str, sorted(cpus))))
    return cpus


def apply(cfg: Config, component: str) -> bool:
    """Pin this process (`pin`) and put it under SCHED_FIFO if command `component` is on the real-time path and
    realtime.priority > 0; whether it now runs under SCHED_FIFO."""
    pin(cfg, component)
    priority = cfg.realtime.priority
    if component not in REALTIME_COMMANDS or priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        on_every_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority)))
    except OSError as exc:
        log.warning("%s: no real-time priority (SCHED_FIFO %d refused: %s); running with normal scheduling, so other "
                    "work on this computer can delay it. Run as root, or grant rtprio (`ulimit -r %d`, "
                    "/etc/security/limits.conf), or set realtime.priority = 0 to silence this", component, priority,
                    exc.strerror or exc, priority)
        return False
    log.info("%s: SCHED_FIFO priority %d", component, priority)
    return True
