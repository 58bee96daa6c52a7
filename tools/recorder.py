"""Recorder process: every Zenoh message of the robot and sim namespaces into one MCAP file.

Channels are ROS 2 topics (``/robot/odom``) with ros2msg schemas and CDR payloads, so Foxglove, Rerun, ros2 bag and
the mcap library's ROS 2 decoder open the file with no ROS installed. The type of each key is read from the sample's
Zenoh encoding (``application/cdr;<type>``), so the recorder can join any running stack. Log time is the receive
time, publish time the publisher's Zenoh timestamp. Chunks are zstd-compressed and flushed every second, so a hard
kill loses at most the last second (`trundle log recover` rebuilds a finished file from the rest).

Metadata: `trundle` (git revision, host, start time, recorded key expressions), `config` (the recorder's own) and,
for every component that announces itself while recording, `config/<component>`: the configuration it runs with,
asked of it over Zenoh (`<namespace>/_config/<component>`). `trundle resim` re-runs a component with that config.
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import queue
import subprocess
import time
from pathlib import Path
from typing import Any

import zenoh

from tools.mcap_log import McapSink
from trundle import topics
from trundle.component import Component, run_main
from trundle.config import Config
from trundle.transport import ALIVE_PREFIX, config_key, publish_time_ns, typename_of

log = logging.getLogger("recorder")

CONFIG_QUERY_TIMEOUT = 2.0  # [s] for a component to answer with its configuration

def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run(cfg: Config, args: argparse.Namespace) -> int:
    out = Path(args.out)
    comp = Component("recorder", cfg)
    keys = args.topics or [f"{cfg.robot.namespace}/**", f"{topics.SIM_NAMESPACE}/**"]
    metadata = {
        "trundle": {"git_revision": git_revision(), "host": platform.node(),
                    "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "topics": json.dumps(keys)},
        "config": {"config": cfg.to_json()},
    }
    sink = McapSink(out, metadata)
    inbox: queue.SimpleQueue[tuple[str, str, bytes, int, int] | None] = queue.SimpleQueue()

    def on_sample(sample: Any) -> None:
        typename = typename_of(sample)
        if typename is None:
            comp.counters.inc("not_cdr")
            return
        received = time.time_ns()
        inbox.put((str(sample.key_expr), typename, sample.payload.to_bytes(), received,
                   publish_time_ns(sample) or received))

    subs = [comp.session.declare_subscriber(k, on_sample) for k in keys]
    # every component that announces itself gets its configuration recorded, as metadata "config/<component>"
    joined: queue.SimpleQueue[str] = queue.SimpleQueue()
    alive = f"{cfg.robot.namespace}/{ALIVE_PREFIX}/"

    def on_alive(sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            joined.put(str(sample.key_expr)[len(alive):])

    subs.append(comp.session.liveliness().declare_subscriber(f"{alive}*", on_alive, history=True))
    configs_recorded: set[str] = set()
    loop = comp.rate(20.0)
    comp.ready()
    log.info("recording %s to %s", ", ".join(keys), out)
    try:
        while not comp.stop.is_set():
            drain(inbox, sink, comp)
            record_configs(comp, joined, configs_recorded, sink)
            sink.maybe_flush()
            comp.diagnostics(extra={"messages": sum(sink.counts.values())})
            loop.sleep()
    finally:
        for sub in subs:
            sub.undeclare()
        drain(inbox, sink, comp)
        sink.close()
        log.info("wrote %d messages on %d topics to %s", sum(sink.counts.values()), len(sink.counts), out)
        comp.close()
    return 0


def record_configs(comp: Component, joined: queue.SimpleQueue[str], done: set[str], sink: McapSink) -> None:
    """Ask each newly announced component for its configuration (answered by `Component.ready`) and record it."""
    while True:
        try:
            name = joined.get_nowait()
        except queue.Empty:
            return
        if name in done:
            continue
        for reply in comp.session.get(config_key(comp.ns, name), timeout=CONFIG_QUERY_TIMEOUT):
            if reply.ok is not None:
                sink.add_metadata(f"config/{name}", {"config": reply.ok.payload.to_string()})
                done.add(name)
                break
        else:
            comp.counters.inc("config_not_recorded")
            log.warning("%s announced itself but did not answer with its config", name)


def drain(inbox: queue.SimpleQueue[Any], sink: McapSink, comp: Component) -> None:
    while True:
        try:
            item = inbox.get_nowait()
        except queue.Empty:
            return
        try:
            sink.write(*item)
        except Exception:  # an unknown type must not stop the recording of everything else
            comp.counters.inc("write_error")
            log.exception("cannot record a %s message on %s", item[1], item[0])


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=time.strftime("runs/%Y%m%d-%H%M%S/run.mcap"), help="MCAP file to write")
    parser.add_argument("--topics", nargs="+", metavar="KEYEXPR",
                        help="Zenoh key expressions to record (default: '<namespace>/**' and 'sim/**')")


def main(argv: list[str] | None = None) -> int:
    return run_main("record", run, argv, __doc__ or "", add_args)
