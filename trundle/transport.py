"""Zenoh transport: sessions bound to loopback, typed CDR publishers and subscribers, liveliness.

Discovery through a rendezvous endpoint, no multicast; payloads are ROS 2 messages in CDR typed by the Zenoh encoding;
handlers run on Zenoh's receive thread (`subscribe`) or drain its queue (`Inbox`).
Details: docs/runtime.md#transport
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import zenoh

from trundle import msgs
from trundle.config import ZenohConfig, endpoint_host, tls_files
from trundle.log_budget import LogBudget

log = logging.getLogger(__name__)
_bad_payloads = LogBudget(log)  # one line per malformed payload, up to a budget: a flood must not fill the disk

ALIVE_PREFIX = "_alive"
CONFIG_PREFIX = "_config"  # <namespace>/_config/<component>: a queryable answering the component's config as JSON
STATS_PREFIX = "_stats"  # <namespace>/_stats/<component>: a queryable answering its latency samples (JSON, packed)


TX_QUEUE_BATCHES = 16  # data queue per link, in 64 kB batches (Zenoh's default: 2), see zenoh_config
# Zenoh's runtimes (receive with two worker threads, transmit, acceptor, network, application) each woke for every
# delivery or put: one thread running them all does the same work with a third of the wake-ups. Read once, when the
# process opens its first session; a ZENOH_RUNTIME set by the user wins.
ZENOH_RUNTIME = "(rx: (worker_threads: 1), acc: (handover: rx), net: (handover: rx), tx: (handover: rx), " \
                "app: (handover: rx))"


def zenoh_config(listen: list[str], connect: list[str], mode: str = "peer",
                 tls: tuple[str, str] | None = None) -> zenoh.Config:
    """The Zenoh config of every session of the stack (peer), of `trundle router` (router) and of a client; with
    `tls` = (certs folder, identity) its tls/ links are mutual TLS (`tls_config`)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    # Samples carry the publisher's HLC time: the recorder logs it as the MCAP publish time.
    conf.insert_json5("timestamping/enabled", "true")
    # Streams drop a sample when a link's queue stays full (1 ms); the default data queue of 2 batches fills with one
    # planned path (up to 64 kB), and the reference sample published right after it was lost to the recorder. 16
    # batches (1 MB per link) absorb such bursts.
    conf.insert_json5("transport/link/tx/queue/size/data", json.dumps(TX_QUEUE_BATCHES))
    if tls is not None:
        tls_config(conf, *tls)
    return conf


def tls_config(conf: zenoh.Config, certs: str, identity: str) -> zenoh.Config:
    """Mutual TLS for a Zenoh config: the CA of `certs` (a folder `trundle certs` wrote) as the only root, and
    `identity`'s certificate and key to listen and to connect with. Only its tls/ endpoints use them.
    ConfigError if a file is missing."""
    ca, crt, key = tls_files(certs, identity)
    for k, v in (("root_ca_certificate", ca), ("listen_certificate", crt), ("listen_private_key", key),
                 ("connect_certificate", crt), ("connect_private_key", key)):
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    conf.insert_json5("transport/link/tls/enable_mtls", "true")
    return conf


_log_initialised = False


class EndpointInUseError(RuntimeError):
    """The rendezvous endpoint is taken, and this session had to own it."""


def identity(cfg: ZenohConfig, component: str, namespace: str) -> str:
    """The certificate a process presents (zenoh.identity with {namespace} and {component} filled in)."""
    return cfg.identity.format(namespace=namespace, component=component or "tool")


def open_session(cfg: ZenohConfig, rendezvous: bool = True, must_own: bool = False, component: str = "",
                 namespace: str = "robot") -> zenoh.Session:
    """Open a peer session; listen on the rendezvous endpoint if it is free, otherwise connect to it.

    With `must_own` the endpoint must be free (the launcher: two stacks must never mix on one endpoint). In client
    mode (zenoh.mode) the session joins the routers of `cfg.connect` alone and listens nowhere. With zenoh.certs its
    TLS links present the certificate of `component` of robot `namespace` (`identity`).
    """
    global _log_initialised
    if not _log_initialised:
        os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
        zenoh.init_log_from_env_or("error")
        _log_initialised = True
    proto = cfg.endpoint.split("/", 1)[0]
    ephemeral = f"{proto}/{endpoint_host(cfg.endpoint)}:0"
    tls = (cfg.certs, identity(cfg, component, namespace)) if cfg.certs else None
    if cfg.mode == "client":
        return zenoh.open(zenoh_config([], list(cfg.connect), mode="client", tls=tls))
    if rendezvous:
        try:
            return zenoh.open(zenoh_config([cfg.endpoint], list(cfg.connect), tls=tls))
        except zenoh.ZError as exc:
            if "in use" not in str(exc):
                raise
            if must_own:
                raise EndpointInUseError(
                    f"{cfg.endpoint} is already in use (another stack running?); stop it or choose another endpoint, "
                    "e.g. --zenoh tcp/127.0.0.1:7450"
                ) from None
    return zenoh.open(zenoh_config([ephemeral], [cfg.endpoint, *cfg.connect], tls=tls))


def encoding_for(typename: str) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_CDR.with_schema(typename)


def typename_of(sample: zenoh.Sample) -> str | None:
    """ROS 2 type name from a sample's encoding, or None if it is not a CDR message."""
    enc = str(sample.encoding)
    if not enc.startswith(msgs.CDR_ENCODING_PREFIX):
        return None
    return enc[len(msgs.CDR_ENCODING_PREFIX):]


def publish_time_ns(sample: zenoh.Sample) -> int | None:
    ts = sample.timestamp
    if ts is None:
        return None
    return round(ts.get_time().timestamp() * 1e6) * 1000


class Counter:
    """Thread-safe named counters: messages, bad inputs, overruns."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


class Publisher:
    """Publishes one ROS 2 type on one key, CDR encoded.

    Streams drop a sample rather than wait when a link's queue is full (Zenoh's default for puts: the next sample
    supersedes it). A command sent once (a goal, a whole reference path of a few hundred kB) must not be lost that
    way: `block=True` waits for queue space instead.
    """

    def __init__(self, session: zenoh.Session, key: str, typename: str, block: bool = False) -> None:
        self.key = key
        self.typename = typename
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = session.declare_publisher(key, encoding=encoding_for(typename), congestion_control=congestion)
        self.sent = 0  # messages put, for the diagnostics: a log across a router is checked against it
        msgs.prepare(typename)

    def put(self, msg: Any) -> None:
        self._pub.put(msgs.encode(msg, self.typename))
        self.sent += 1

    def put_bytes(self, payload: bytes) -> None:
        """A message of this publisher's type, already in CDR (`trundle.canbus.wire`)."""
        self._pub.put(payload)
        self.sent += 1

    @property
    def matched(self) -> bool:
        """Whether a subscriber is known for this key (Zenoh's matching status): a put before that reaches no one."""
        return bool(self._pub.matching_status.matching)


def subscribe(
    session: zenoh.Session,
    key: str,
    typename: str,
    callback: Callable[..., None],
    counters: Counter,
    timed: bool = False,
    decode: Callable[[bytes], Any] | None = None,
) -> zenoh.Subscriber:
    """Subscribe and decode; a payload that does not decode is logged and counted, never raised.

    The handler runs on Zenoh's receive thread (see `direct`). With `timed` it is called as callback(msg, arrival),
    arrival being the wall-clock time [s] the sample came in, before decoding: a stage's latency starts there.
    `decode` replaces rosbags' decoder of `typename` (`trundle.fast_cdr` reads what the loop needs of a message).
    """
    msgs.prepare(typename)

    def on_sample(sample: zenoh.Sample) -> None:
        arrival = time.time()
        msg = decode_sample(sample, typename, counters, decode)
        if msg is None:
            return
        try:
            if timed:
                callback(msg, arrival)
            else:
                callback(msg)
        except Exception:
            counters.inc("callback_error")
            log.exception("handler for %s failed", key)

    return session.declare_subscriber(key, direct(on_sample))


def decode_sample(sample: Any, typename: str, counters: Counter,
                  decode: Callable[[bytes], Any] | None = None) -> Any:
    """The message of a sample (or a query's reply), or None for a payload that does not decode: logged and counted
    (bad_payload), never raised, since a malformed payload must not kill the process."""
    try:
        payload = sample.payload.to_bytes()
        return msgs.decode(payload, typename) if decode is None else decode(payload)
    except Exception as exc:
        counters.inc("bad_payload")
        _bad_payloads.log(logging.ERROR, "dropping malformed %s payload on %s: %s", typename, sample.key_expr, exc)
        return None


def direct(callback: Callable[[Any], None]) -> Any:
    """A handler Zenoh calls on its own receive thread. zenoh-python otherwise hands every sample to a Python thread
    of its own per subscription: one more thread wake-up per message, and a thread per subscriber."""
    return zenoh.handlers.Callback(callback, indirect=False)


class Inbox:
    """The newest samples of one key expression, kept by Zenoh (a ring of `capacity`) until the owner drains them.

    Nothing runs in Python per received sample, so a tool that looks at a stream a few times a second pays only the
    delivery. A full ring drops its oldest sample: a tool that stalls, or forgets to drain, loses samples and never
    holds up Zenoh. (A full FIFO channel blocks the session's receive thread, and with it every link of the
    process: the soak found the launcher's diagnostics queue full after 2.5 minutes, every real-time process then
    stalling 40-70 ms every 14 s on its link to the launcher, and no new session able to join.) Size it for the
    longest pause of the draining loop, and no larger: the ring's `capacity` slots (about 170 bytes each) are
    allocated at once and first touched as it wraps, so RSS rises by up to capacity x 170 B over capacity / rate
    seconds (a slow stream's ring keeps a process's RSS rising for minutes).
    """

    def __init__(self, session: zenoh.Session, key: str, capacity: int = 1000) -> None:
        self.key = key
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))

    def drain(self, limit: int = 100_000) -> list[zenoh.Sample]:
        """The samples received since the last call, oldest first (at most `limit`)."""
        out: list[zenoh.Sample] = []
        recv = self._sub.try_recv
        while len(out) < limit:
            sample = recv()
            if sample is None:
                break
            out.append(sample)
        return out

    def messages(self, typename: str, counters: Counter) -> list[Any]:
        """`drain`, decoded as `typename`; bad payloads are left out, logged and counted (`decode_sample`)."""
        return list(self.each(typename, counters))

    def each(self, typename: str, counters: Counter, limit: int = 100_000) -> Iterator[Any]:
        """`messages` one at a time: a sample is taken from the queue and decoded only when the next is asked for.

        A consumer that keeps only what each message contributes then holds one decoded message at a time, however
        long the backlog: the backlog stays in Zenoh's ring as raw samples. (Drained and decoded at once, a backlog
        raises the process's memory to a high-water mark for good: the viewer's RSS rose 2.8 MB after an 8 s
        stall.)"""
        recv = self._sub.try_recv
        for _ in range(limit):
            sample = recv()
            if sample is None:
                return
            if (m := decode_sample(sample, typename, counters)) is not None:
                yield m

    def undeclare(self) -> None:
        self._sub.undeclare()


class Newest:
    """The newest message of one key: Zenoh keeps the newest sample (a ring of one), decoded only when asked for.

    For a watcher that looks a few times a second at a stream published at 100 Hz: one decode per look, nothing run
    in Python per message received. Call `get` from one thread."""

    def __init__(self, session: zenoh.Session, key: str, typename: str, counters: Counter) -> None:
        self.key = key
        self.typename = typename
        self._counters = counters
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        self._msg: Any = None
        msgs.prepare(typename)

    def get(self) -> Any:
        """The newest message received so far, or None."""
        sample = None
        while (newer := self._sub.try_recv()) is not None:
            sample = newer
        if sample is not None:
            msg = decode_sample(sample, self.typename, self._counters)
            if msg is not None:
                self._msg = msg
        return self._msg

    def undeclare(self) -> None:
        self._sub.undeclare()


def alive_key(namespace: str, component: str) -> str:
    return f"{namespace}/{ALIVE_PREFIX}/{component}"


def config_key(namespace: str, component: str) -> str:
    return f"{namespace}/{CONFIG_PREFIX}/{component}"


def stats_key(namespace: str, component: str) -> str:
    return f"{namespace}/{STATS_PREFIX}/{component}"
