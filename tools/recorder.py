"""Recorder process: every Zenoh message of the robot and sim namespaces into one MCAP file.

Channels are ROS 2 topics (``/robot/odom``) with ros2msg schemas and CDR payloads, so Foxglove, Rerun, ros2 bag and
the mcap library's ROS 2 decoder open the file with no ROS installed. The type of each key is read from the sample's
Zenoh encoding (``application/cdr;<type>``), so the recorder can join any running stack. Log time is the receive
time, publish time the publisher's Zenoh timestamp. Chunks are zstd-compressed and flushed every second, so a hard
kill loses at most the last second.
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

from mcap.writer import CompressionType, Writer

from trundle import msgs, topics
from trundle.component import Component, run_main
from trundle.config import Config
from trundle.transport import publish_time_ns, typename_of

log = logging.getLogger("recorder")

FLUSH_PERIOD = 1.0  # [s] bound on what a hard kill can lose


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class McapSink:
    """Owns the MCAP writer: lazily registers one schema per type and one channel per key."""

    def __init__(self, path: Path, metadata: dict[str, dict[str, str]]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="trundle")
        for name, data in metadata.items():
            self._writer.add_metadata(name, data)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self._last_flush = time.monotonic()

    def channel(self, key: str, typename: str) -> int:
        channel_id = self._channels.get(key)
        if channel_id is None:
            schema_id = self._schemas.get(typename)
            if schema_id is None:
                schema_id = self._writer.register_schema(typename, "ros2msg", msgs.msgdef(typename).encode())
                self._schemas[typename] = schema_id
            channel_id = self._writer.register_channel(f"/{key}", "cdr", schema_id)
            self._channels[key] = channel_id
        return channel_id

    def write(self, key: str, typename: str, payload: bytes, log_time: int, publish_time: int) -> None:
        channel_id = self.channel(key, typename)
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(channel_id, log_time, payload, publish_time, seq)
        self.counts[key] = self.counts.get(key, 0) + 1

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_PERIOD:
            self._writer.flush()
            self._last_flush = now

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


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
    loop = comp.rate(20.0)
    comp.ready()
    log.info("recording %s to %s", ", ".join(keys), out)
    try:
        while not comp.stop.is_set():
            drain(inbox, sink, comp)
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
