"""The thin shell every process shares: CLI options, logging, signals, Zenoh session, liveliness, diagnostics.

A component computes when its input arrives: a subscriber handler (on Zenoh's receive thread) calls the pure core and
publishes, and the main thread only guards staleness and sends the 1 Hz diagnostics. `Component` owns everything
around that so each process module stays short: the session, the stop flag, counters, the stages' latency
(`stage`, served as JSON on `<namespace>/_stats/<component>` and summarised in the diagnostics) and readiness.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from trundle import msgs, realtime, topics
from trundle.config import PYTHON_CAN, ROLES, Config, ConfigError, load_config, role_profile
from trundle.latency import LatencyStats
from trundle.rate import FixedRate
from trundle.transport import (
    Counter,
    Publisher,
    alive_key,
    config_key,
    decode_sample,
    encoding_for,
    open_session,
    stats_key,
    subscribe,
)

log = logging.getLogger(__name__)


def add_common_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="TOML file overriding the embedded defaults")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value, e.g. --set control.params.posture.k1=0.8 (repeatable)")
    parser.add_argument("--zenoh", metavar="ENDPOINT", help="Zenoh rendezvous endpoint (default tcp/127.0.0.1:7447)")
    parser.add_argument("--role", choices=ROLES, default="all",
                        help="deployment role: robot or base applies the shipped profile (trundle/profiles/ROLE.toml: "
                        "which components, the router to join) under --config and --set; all (default): one computer")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def add_can_args(parser: argparse.ArgumentParser) -> None:
    """--can-interface/--can-channel/--bitrate: shorthands for --set can.* (config_from_args applies them)."""
    group = parser.add_argument_group("CAN bus (shorthands for --set can.interface=, can.channel=, can.bitrate=)")
    group.add_argument("--can-interface", metavar="NAME", help='python-can interface: socketcan, pcan, kvaser, ...; '
                       f'"{PYTHON_CAN}" for python-can\'s own configuration (default: zenoh, the virtual bus)')
    group.add_argument("--can-channel", metavar="CHANNEL", help="e.g. can0, vcan0, PCAN_USBBUS1")
    group.add_argument("--bitrate", type=int, metavar="BIT_S", help="bus bitrate [bit/s] (default 1000000; SocketCAN "
                       "takes it from `ip link set can0 type can bitrate ...` instead)")


def can_overrides(args: argparse.Namespace) -> list[str]:
    """The --set overrides the shorthands of add_can_args stand for."""
    out = []
    for attr, key in (("can_interface", "interface"), ("can_channel", "channel")):
        value = getattr(args, attr, None)
        if value is not None:
            out.append(f"can.{key}={json.dumps(value)}")
    if getattr(args, "bitrate", None) is not None:
        out.append(f"can.bitrate={int(args.bitrate)}")
    return out


def config_from_args(args: argparse.Namespace) -> Config:
    overrides = list(args.overrides) + can_overrides(args)
    if getattr(args, "zenoh", None):
        overrides.append(f'zenoh.endpoint="{args.zenoh}"')
    return load_config(args.config, overrides, base=role_profile(getattr(args, "role", "all")) or None)


def setup_logging(level: str, name: str) -> None:
    logging.basicConfig(level=getattr(logging, level), format=f"%(asctime)s {name} %(levelname)s %(message)s")


def stop_on_signals(stop: threading.Event, name: str, wakes: list[threading.Event] | None = None) -> None:
    """SIGINT and SIGTERM set `stop`, once, and then each event of `wakes` (the ones a main thread waits on instead
    of `stop`: it sees the stop at once, not when its wait times out).

    A second signal can arrive while the handler is inside Event.set() holding its lock (PR_SET_PDEATHSIG, Ctrl-C
    pressed twice); re-entering Event.set() there deadlocks the process, so later signals only see the flag.
    """
    signalled = [False]

    def handler(signum: int, _frame: Any) -> None:
        if signalled[0]:
            return
        signalled[0] = True
        log.info("%s: received %s, stopping", name, signal.Signals(signum).name)
        stop.set()
        for wake in wakes or ():
            wake.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


class Latest:
    """The newest message of one subscription and its monotonic receive time; written by a callback thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._msg: Any = None
        self._received = 0.0

    def put(self, msg: Any) -> None:
        with self._lock:
            self._msg, self._received = msg, time.monotonic()

    def get(self) -> tuple[Any, float]:
        """(message or None, monotonic receive time)."""
        with self._lock:
            return self._msg, self._received

    def take(self) -> Any:
        """The message, once: later calls return None until a new one arrives."""
        with self._lock:
            msg, self._msg = self._msg, None
            return msg


class Component:
    """Session, stop flag, counters and the 1 Hz diagnostics of one process."""

    def __init__(self, name: str, cfg: Config) -> None:
        self.name = name
        self.cfg = cfg
        self.ns = cfg.robot.namespace
        self.counters = Counter()
        self.stop = threading.Event()
        self._publishers: list[Publisher] = []  # their counts go out with the diagnostics, as sent.<key>
        self.session = open_session(cfg.zenoh, component=name, namespace=self.ns)
        self._diag = self.publisher(topics.DIAGNOSTICS)
        self._last_diag = 0.0
        self._extra: dict[str, Any] = {}
        self._token: Any = None
        self._config_queryable: Any = None
        self._stats_queryable: Any = None
        self._subs: list[Any] = []
        self._realtime_done = False
        self.loops: list[FixedRate] = []
        self.stages: list[LatencyStats] = []
        self._stop_wakes: list[threading.Event] = []
        self._await_s = cfg.zenoh.await_subscribers  # see await_subscribers
        stop_on_signals(self.stop, name, self._stop_wakes)

    def wake_on_stop(self, event: threading.Event) -> None:
        """Set `event` too when the process is told to stop: for a main thread that waits on it, not on `stop`."""
        self._stop_wakes.append(event)

    def key(self, topic: topics.Topic) -> str:
        return topics.robot_key(self.ns, topic)

    def key_name(self, name: str) -> str:
        """A key under the robot namespace that is not a topic (a queryable)."""
        return f"{self.ns}/{name}"

    def publisher(self, topic: topics.Topic, sim: bool = False, block: bool = False) -> Publisher:
        key = topics.sim_key(topic, self.ns) if sim else self.key(topic)
        pub = Publisher(self.session, key, topic.type, block)
        if topic is not topics.DIAGNOSTICS:
            self._publishers.append(pub)
        return pub

    def subscribe(self, topic: topics.Topic, callback: Any, timed: bool = False,
                  decode: Callable[[bytes], Any] | None = None) -> None:
        """Call `callback(msg)` (`callback(msg, arrival)` when timed) on each message, on Zenoh's receive thread;
        `decode` replaces rosbags' decoder of the topic's type."""
        self._subs.append(subscribe(self.session, self.key(topic), topic.type, callback, self.counters, timed,
                                    decode))

    def latest(self, topic: topics.Topic) -> Latest:
        holder = Latest()
        self.subscribe(topic, holder.put)
        return holder

    def answer(self, topic: topics.Topic, newest: Any) -> None:
        """Answer queries on `topic`'s key with `newest()`, the newest message of it in CDR (None: no reply, so the
        asker's get ends empty). A value wanted once, or by a late joiner, need not be a stream."""
        key, encoding = self.key(topic), encoding_for(topic.type)

        def on_query(query: Any) -> None:
            payload = newest()
            if payload is not None:
                query.reply(key, payload, encoding=encoding)

        self._subs.append(self.session.declare_queryable(key, on_query))

    def fetch(self, topic: topics.Topic, timeout: float = 1.0) -> Any:
        """The newest `topic` message by a query on its key (see `answer`), or None if nobody answered within
        `timeout` [s]. Blocks: call it off Zenoh's threads (a reply arrives on one of them)."""
        for reply in self.session.get(self.key(topic), timeout=timeout):
            msg = self._reply_message(topic, reply)
            if msg is not None:
                return msg
        return None

    def ask(self, topic: topics.Topic, callback: Any, timeout: float = 1.0) -> None:
        """`fetch` without waiting: `callback(msg)` is called on Zenoh's thread for each answer that decodes."""
        def on_reply(reply: Any) -> None:
            msg = self._reply_message(topic, reply)
            if msg is not None:
                callback(msg)
        self.session.get(self.key(topic), on_reply, timeout=timeout)

    def _reply_message(self, topic: topics.Topic, reply: Any) -> Any:
        return None if reply.ok is None else decode_sample(reply.ok, topic.type, self.counters)

    def rate(self, rate_hz: float) -> FixedRate:
        loop = FixedRate(rate_hz)
        self.loops.append(loop)
        return loop

    def stage(self, name: str, budget: float = math.inf) -> LatencyStats:
        """Latency of one stage [s]; a sample above `budget` [s] is an overrun (an age, with no budget, has none)."""
        stats = LatencyStats(name, budget)
        self.stages.append(stats)
        return stats

    def stats_json(self, since: float = float("-inf")) -> str:
        """Every stage's kept latency samples after wall time `since`: {stage: {budget, count, overruns, at,
        latency}}, the samples packed (`LatencyStats.packed`; `trundle.latency.unpack` reads them)."""
        return json.dumps({s.name: {"budget": s.budget if math.isfinite(s.budget) else None, "count": s.count,
                                    "overruns": s.overruns, **s.packed(since)} for s in self.stages})

    def await_subscribers(self) -> bool:
        """Wait up to zenoh.await_subscribers until every publisher declared so far has a subscriber (`Publisher.
        matched`): what is put before that reaches no one, so a recorder would miss the first messages. Once per
        process; True when all are matched (or the wait is off)."""
        timeout, self._await_s = self._await_s, 0.0
        if timeout <= 0:
            return True
        deadline = time.monotonic() + timeout
        while unmatched := [p.key for p in self._publishers if not p.matched]:
            if time.monotonic() >= deadline:
                log.warning("%s: no subscriber after %g s for %s (zenoh.await_subscribers): their first messages "
                            "may be missing from a recording", self.name, timeout, ", ".join(unmatched))
                return False
            if self.stop.wait(0.005):  # polling Zenoh's matching status, at start only
                return False
        return True

    def ready(self) -> None:
        """Announce readiness: the launcher waits for this liveliness token. The effective config is then served on
        `<namespace>/_config/<name>` (JSON), so a recorder joining later records every component's configuration.
        First the publishers are given their subscribers (`await_subscribers`)."""
        self.await_subscribers()
        config_json = self.cfg.to_json()
        self._config_queryable = self.session.declare_queryable(
            config_key(self.ns, self.name), lambda query: query.reply(query.key_expr, config_json))
        self._stats_queryable = self.session.declare_queryable(stats_key(self.ns, self.name), self._on_stats_query)
        self._token = self.session.liveliness().declare_token(alive_key(self.ns, self.name))
        gc.freeze()  # what start-up built lives as long as the process: later collections need not walk it again
        self.go_realtime()
        log.info("%s ready", self.name)

    def go_realtime(self) -> None:
        """Take real-time priority now (once), if this process runs as a real-time command (`trundle.realtime`): at
        ready, or earlier for a process whose duty starts before it (the bridge feeds the armed axes' watchdogs)."""
        if realtime.command is not None and not self._realtime_done:
            self._realtime_done = True
            realtime.apply(self.cfg, realtime.command)

    def _on_stats_query(self, query: Any) -> None:
        try:
            since = float(dict(query.parameters).get("since", "-inf"))
        except ValueError:
            query.reply_err("since must be a wall-clock time [s]")
            return
        query.reply(stats_key(self.ns, self.name), self.stats_json(since))  # its own key: replies to a wildcard query
        # from every component stay apart

    def diagnostics(self, extra: dict[str, Any] | None = None, level: int = msgs.OK, message: str = "running",
                    force: bool = False) -> None:
        """Publish loop and error counters, at most once per second unless forced."""
        if extra is not None:
            self._extra = extra  # the final diagnostics at close repeat the newest process-specific values
        now = time.monotonic()
        if not force and now - self._last_diag < 1.0:
            return
        self._last_diag = now
        values: dict[str, Any] = {
            "loops": sum(loop.ticks for loop in self.loops) + sum(stage.count for stage in self.stages),
            "overruns": sum(loop.overruns for loop in self.loops) + sum(stage.overruns for stage in self.stages),
            "missed_deadlines": sum(loop.missed for loop in self.loops),
        }
        for stage in self.stages:
            values.update(stage.diagnostics())
        values.update(self.counters.snapshot())
        values.update({f"sent.{pub.key}": pub.sent for pub in self._publishers})
        values.update(self._extra)
        self._diag.put(msgs.diagnostic_array(time.time(), [(level, self.name, message, self.name, values)]))

    def close(self) -> None:
        try:
            self.diagnostics(force=True, message="stopped")
        except Exception:  # the session may already be gone
            log.debug("final diagnostics not sent", exc_info=True)
        for sub in self._subs:
            sub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        for queryable in (self._config_queryable, self._stats_queryable):
            if queryable is not None:
                queryable.undeclare()
        self.session.close()


_NUMBER = r"-?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_NEGATIVE_LIST = re.compile(rf"-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?:,{_NUMBER})+")


def glue_negative_lists(argv: list[str] | None) -> list[str]:
    """`argv` (None: the process's) with `--goal -1,2,0` as `--goal=-1,2,0`: argparse takes a value that starts with
    '-' for an option unless it is a plain number, so a pose typed with a negative first coordinate was refused
    ("expected one argument")."""
    out: list[str] = []
    for token in sys.argv[1:] if argv is None else argv:
        if (out and _NEGATIVE_LIST.fullmatch(token) and out[-1].startswith("--") and "=" not in out[-1]):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def parse_config(parser: argparse.ArgumentParser, argv: list[str] | None,
                 name: str) -> tuple[argparse.Namespace, Config | None]:
    """Parse a command line, set up logging as `name`, load the config; (args, None) after logging why the config
    is refused (the command then exits 2)."""
    args = parser.parse_args(glue_negative_lists(argv))
    setup_logging(args.log_level, name)
    try:
        return args, config_from_args(args)
    except ConfigError as exc:
        log.error("%s", exc)
        return args, None


def run_main(name: str, build: Any, argv: list[str] | None, description: str, extra_args: Any = None) -> int:
    """Parse args, build the component's runner and run it; config errors exit 2 with the reason."""
    parser = argparse.ArgumentParser(prog=f"trundle {name}", description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    if extra_args is not None:
        extra_args(parser)
    args, cfg = parse_config(parser, argv, name)
    if cfg is None:
        return 2
    realtime.command = name  # the process takes real-time priority, if its command has it, once it is ready
    return int(build(cfg, args) or 0)
