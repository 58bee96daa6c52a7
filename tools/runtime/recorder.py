"""Recorder process: every Zenoh message of the robot and sim namespaces into one MCAP file.

ROS 2 channels (ros2msg schemas, CDR payloads) that Foxglove, Rerun and ros2 bag open with no ROS installed, in
receive time, flushed every second, with each component's configuration as metadata for `trundle resim`.
Details: docs/tools.md#recorder
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import queue
import subprocess
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, NamedTuple

import zenoh

from tools.logs.mcap_log import McapSink
from trundle import topics
from trundle.component import Component, run_main
from trundle.config import Config
from trundle.transport import ALIVE_PREFIX, config_key, direct, publish_time_ns, typename_of

DESCRIPTION = """\
Recorder process: every Zenoh message of the robot and sim namespaces into one MCAP file.

Channels are ROS 2 topics (/robot/odom) with ros2msg schemas and CDR payloads, so Foxglove, Rerun, ros2 bag and the
mcap library's ROS 2 decoder open the file with no ROS installed. Each key's type comes with its samples, so the
recorder can join any running stack. Log time is the receive time, publish time the publisher's Zenoh timestamp.
The file is flushed every second: a hard kill loses at most the last second (`trundle log recover` rebuilds a
finished file from the rest).

Metadata: `trundle` (git revision, host, start time, recorded key expressions), `config` (the recorder's own) and,
for every component that announces itself while recording, `config/<component>`: the configuration it runs with.
`trundle resim` re-runs a component with that config.
Details: docs/tools.md#recorder
"""

log = logging.getLogger("record")

CONFIG_QUERY_TIMEOUT = 2.0  # [s] for a component to answer with its configuration

def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


INBOX_LIMIT = 200_000  # samples waiting to be written at most (minutes of a default run); beyond, counted and dropped
GAP_PERIODS = 10  # a stream silent for this many of its periods (and GAP_MIN_S) has a gap: said, and kept in the log
GAP_MIN_S = 0.25  # [s] below this a pause is scheduling jitter, not a gap (a busy host holds a 100 Hz stream 80 ms)


class Gap(NamedTuple):
    key: str
    start_ns: int  # receive time of the last message before the gap [ns]
    end_ns: int  # and of the first after it [ns]
    lost: int  # messages the stream's nominal rate puts in the gap, about

    @property
    def seconds(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9


class GapTracker:
    """Per topic of a nominal rate (`trundle.topics`), the pauses in what arrives: a link to the robot that went
    down, a process that stalled. Judged by receive time, since that is what the link delays."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace
        self.last_ns: dict[str, int] = {}
        self.limit_ns: dict[str, int | None] = {}
        self.rate: dict[str, float] = {}
        self.gaps: list[Gap] = []

    def _limit(self, key: str) -> int | None:
        if key not in self.limit_ns:
            topic = topics.by_key(key, self.namespace)
            hz = topic.nominal_hz if topic is not None else None
            self.limit_ns[key] = None if hz is None else round(1e9 * max(GAP_PERIODS / hz, GAP_MIN_S))
            self.rate[key] = hz or 0.0
        return self.limit_ns[key]

    def seen(self, key: str, received_ns: int) -> Gap | None:
        """Note a message of `key` received at `received_ns`; the gap it ends, if any."""
        limit = self._limit(key)
        last = self.last_ns.get(key)
        self.last_ns[key] = received_ns
        if limit is None or last is None or received_ns - last <= limit:
            return None
        gap = Gap(key, last, received_ns, max(0, round((received_ns - last) * 1e-9 * self.rate[key]) - 1))
        self.gaps.append(gap)
        return gap

    def per_topic(self) -> dict[str, dict[str, float]]:
        """For each topic that had a gap: how many, their total and longest [s], and messages lost, about."""
        out: dict[str, dict[str, float]] = {}
        for g in self.gaps:
            row = out.setdefault(g.key, {"gaps": 0, "total_s": 0.0, "longest_s": 0.0, "lost": 0})
            row["gaps"] += 1
            row["total_s"] = round(row["total_s"] + g.seconds, 3)
            row["longest_s"] = round(max(row["longest_s"], g.seconds), 3)
            row["lost"] += g.lost
        return out


class ReceiveQueue:
    """Received samples with their receive time, appended on Zenoh's receive thread (no Python thread in between,
    the receive time as exact as the wake-up), taken by the main loop."""

    def __init__(self, limit: int = INBOX_LIMIT) -> None:
        self.items: deque[tuple[Any, int]] = deque()
        self.limit = limit
        self.dropped = 0

    def on_sample(self, sample: Any) -> None:
        if len(self.items) >= self.limit:  # the writer has stalled (a full disk?): keep what is queued
            self.dropped += 1
            return
        self.items.append((sample, time.time_ns()))

    def take(self) -> list[tuple[Any, int]]:
        items = self.items
        out = []
        while items:
            out.append(items.popleft())
        return out


def run(cfg: Config, args: argparse.Namespace) -> int:
    out = Path(args.out)
    comp = Component("record", cfg)
    keys = args.topics or [f"{cfg.robot.namespace}/**", f"{topics.SIM_NAMESPACE}/{cfg.robot.namespace}/**"]
    metadata = {
        "trundle": {"git_revision": git_revision(), "host": platform.node(),
                    "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "topics": json.dumps(keys)},
        "config": {"config": cfg.to_json()},
    }
    sink = McapSink(out, metadata)
    inbox = ReceiveQueue()
    gaps = GapTracker(cfg.robot.namespace)
    subs = [comp.session.declare_subscriber(k, direct(inbox.on_sample)) for k in keys]
    # every component that announces itself gets its configuration recorded, as metadata "config/<component>", asked
    # for on a thread of its own: a component that does not answer must not hold up the writing
    configs = ConfigRecorder(comp)
    alive = f"{cfg.robot.namespace}/{ALIVE_PREFIX}/"

    def on_alive(sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            configs.joined.put(str(sample.key_expr)[len(alive):])

    subs.append(comp.session.liveliness().declare_subscriber(f"{alive}*", on_alive, history=True))
    configs.start()
    loop = comp.rate(20.0)
    comp.ready()
    log.info("recording %s to %s", ", ".join(keys), out)
    try:
        while not comp.stop.is_set():
            drain(inbox, sink, comp, gaps)
            configs.write_to(sink)
            sink.maybe_flush()
            comp.diagnostics(extra={"messages": sum(sink.counts.values()), "dropped": inbox.dropped,
                                    "gaps": len(gaps.gaps)})
            loop.sleep()
    finally:
        for sub in subs:
            sub.undeclare()
        configs.stop()
        drain(inbox, sink, comp, gaps)
        configs.write_to(sink)
        lost = gaps.per_topic()
        if lost:  # in the file too: what a link down or a stall cost, per topic
            sink.add_metadata("gaps", {key: json.dumps(row) for key, row in lost.items()})
        sink.close()
        log.info("wrote %d messages on %d topics to %s", sum(sink.counts.values()), len(sink.counts), out)
        for key, row in lost.items():
            log.warning("gaps on %s: %d, %.2f s in all (longest %.2f s), about %d messages lost", key, row["gaps"],
                        row["total_s"], row["longest_s"], row["lost"])
        if inbox.dropped:
            log.error("%d messages dropped: the writer fell more than %d messages behind", inbox.dropped,
                      inbox.limit)
        comp.close()
    return 0


class ConfigRecorder:
    """Asks each newly announced component for its configuration (answered by `Component.ready`), on a thread."""

    def __init__(self, comp: Component) -> None:
        self.comp = comp
        self.joined: queue.Queue[str | None] = queue.Queue()
        self.answers: queue.Queue[tuple[str, str]] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="config-queries", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self.joined.put(None)
        self._thread.join(timeout=CONFIG_QUERY_TIMEOUT + 1.0)

    def _run(self) -> None:
        done: set[str] = set()
        while (name := self.joined.get()) is not None:
            if name in done:
                continue
            for reply in self.comp.session.get(config_key(self.comp.ns, name), timeout=CONFIG_QUERY_TIMEOUT):
                if reply.ok is not None:
                    self.answers.put((name, reply.ok.payload.to_string()))
                    done.add(name)
                    break
            else:
                self.comp.counters.inc("config_not_recorded")
                log.warning("%s announced itself but did not answer with its config", name)

    def write_to(self, sink: McapSink) -> None:
        while True:
            try:
                name, config = self.answers.get_nowait()
            except queue.Empty:
                return
            sink.add_metadata(f"config/{name}", {"config": config})


def drain(inbox: ReceiveQueue, sink: McapSink, comp: Component, gaps: GapTracker) -> None:
    for sample, received in inbox.take():
        typename = typename_of(sample)
        if typename is None:
            comp.counters.inc("not_cdr")
            continue
        key = str(sample.key_expr)
        gap = gaps.seen(key, received)
        if gap is not None:
            log.warning("gap on %s: nothing for %.2f s, about %d messages lost", key, gap.seconds, gap.lost)
        try:
            sink.write(key, typename, sample.payload.to_bytes(), received, publish_time_ns(sample) or received)
        except Exception:  # an unknown type must not stop the recording of everything else
            comp.counters.inc("write_error")
            log.exception("cannot record a %s message on %s", typename, key)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=time.strftime("runs/%Y%m%d-%H%M%S/run.mcap"), help="MCAP file to write")
    parser.add_argument("--topics", nargs="+", metavar="KEYEXPR",
                        help="Zenoh key expressions to record (default: '<namespace>/**' and 'sim/**')")


def main(argv: list[str] | None = None) -> int:
    return run_main("record", run, argv, DESCRIPTION, add_args)
