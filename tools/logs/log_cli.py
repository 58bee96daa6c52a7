"""`trundle log`: inspect a recorded MCAP (`info`) or recover one whose recorder was killed (`recover`).

`info` summarises a log per topic (rates against the topic table, longest gaps) and its metadata; `recover` copies
every complete record of an unfinished file, in order, into a finished one.
Details: docs/tools.md#log_cli
"""

from __future__ import annotations

import argparse
import io
import json
import os
import struct
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from tools.logs.mcap_log import FLUSH_PERIOD, MAGIC, RECOVER_HINT, LogError, check_file, check_magic, recorded_config
from trundle import topics

DESCRIPTION = """\
`trundle log`: inspect a recorded MCAP (`info`) or recover one whose recorder was killed (`recover`).

info FILE [--json]
  Duration, start and end (UTC), message count and file size; per topic its type, count, mean rate [Hz] (over the
  topic's own span, its first to its last message: a component that starts after the recorder is not slow), the
  nominal rate [Hz] of the topic table, the longest gap between consecutive messages [s] and where it starts
  [s since the log's first message]. All times are log times (when the recorder received a message). A FLAG line is
  printed for a topic with a nominal rate whose mean rate is below 90 % of it, and for one whose longest gap exceeds
  5 nominal periods; topics without a nominal rate (on demand, varying) are never flagged. Then the metadata
  records: git revision, host and start time of the recording, the config as a one-line summary (all of it with
  --json). Exit 0 when the file reads, 2 when it is not an MCAP file or is unfinished.

recover IN [--out OUT]
  For a log without its summary and footer (the recorder was killed: SIGKILL, out of memory, power cut), which
  readers refuse and `trundle log info` says to recover. Reads IN from the start, one record at a time, and copies
  every schema, channel, metadata record, attachment and message that reads whole (a chunk only if it also
  decompresses with a matching CRC), in order, into a finished file: first OUT.part, renamed to OUT when complete.
  It stops at the first record that is incomplete or corrupt and prints where and why; a hard kill of the recorder
  loses at most the messages of its last flush period, 1 s. It prints the last recovered log time: the recording
  ended some time after it. Default OUT: IN with the suffix .recovered.mcap. Exit 0 when OUT was written, 2 when IN
  is not an MCAP file.
Details: docs/tools.md#log_cli
"""

RECORD_HEAD = 9  # opcode (1 byte) and length (8 bytes) in front of every record
RATE_FRACTION = 0.9  # a mean rate below this fraction of the nominal rate is flagged
GAP_PERIODS = 5.0  # a gap longer than this many nominal periods is flagged
# Errors a damaged file can raise from the mcap library, struct or the decompressor.
READ_ERRORS = (McapError, struct.error, ValueError, KeyError, IndexError, EOFError, zstandard.ZstdError)


# ---- info ---------------------------------------------------------------------------------------------------------


def utc(ns: int | None) -> str | None:
    if ns is None:
        return None
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def config_summary(metadata: dict[str, dict[str, str]]) -> str:
    text = metadata.get("config", {}).get("config", "")
    cfg = recorded_config(metadata)
    if cfg is None:
        return f"{len(text)} bytes, not JSON"
    picks = [("robot", "namespace"), ("zenoh", "endpoint"), ("localization", "method"), ("planning", "planner"),
             ("control", "controller"), ("control", "rate_hz")]
    parts = [f"{s}.{k}={cfg[s][k]}" for s, k in picks if isinstance(cfg.get(s), dict) and k in cfg[s]]
    return ", ".join(parts) + f" ({len(cfg)} sections, {len(text)} bytes; --json for all)"


def topic_stats(name: str, schema_name: str, log_times: np.ndarray, count: int, start: int, duration: float,
                namespace: str) -> dict[str, Any]:
    topic = topics.by_key(name, namespace)
    nominal = topic.nominal_hz if topic is not None else None
    times = np.sort(log_times)
    stats: dict[str, Any] = {
        "topic": name, "type": schema_name, "count": count,
        "rate_hz": (len(times) - 1) / ((int(times[-1]) - int(times[0])) / 1e9)
        if len(times) >= 2 and times[-1] > times[0] else None,
        "nominal_hz": nominal,
        "first_s": (int(times[0]) - start) / 1e9 if len(times) else None,
        "last_s": (int(times[-1]) - start) / 1e9 if len(times) else None,
        "max_gap_s": None, "max_gap_at_s": None, "long_gaps": 0, "flags": [],
    }
    if len(times) >= 2:
        gaps = np.diff(times)
        i = int(np.argmax(gaps))
        stats["max_gap_s"] = int(gaps[i]) / 1e9
        stats["max_gap_at_s"] = (int(times[i]) - start) / 1e9
        if nominal is not None:
            stats["long_gaps"] = int(np.count_nonzero(gaps > GAP_PERIODS / nominal * 1e9))
    if nominal is not None:
        rate = stats["rate_hz"]
        if rate is not None and rate < RATE_FRACTION * nominal:
            stats["flags"].append({"kind": "rate", "message": f"mean rate {rate:.2f} Hz is below "
                                   f"{RATE_FRACTION:.0%} of the nominal {nominal:g} Hz"})
        limit = GAP_PERIODS / nominal
        if stats["max_gap_s"] is not None and stats["max_gap_s"] > limit:
            stats["flags"].append({"kind": "gap", "message": f"longest gap {stats['max_gap_s']:.3f} s at "
                                   f"+{stats['max_gap_at_s']:.3f} s exceeds {GAP_PERIODS:g} nominal periods "
                                   f"({limit:.3f} s); {stats['long_gaps']} gap(s) that long"})
    return stats


def read_info(path: Path) -> dict[str, Any]:
    size = check_file(path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            schemas: dict[int, Schema] = dict(summary.schemas) if summary else {}
            channels: dict[int, Channel] = dict(summary.channels) if summary else {}
            stats = summary.statistics if summary else None
            times: dict[int, list[int]] = {}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                channels.setdefault(channel.id, channel)
                if schema is not None:
                    schemas.setdefault(schema.id, schema)
                times.setdefault(message.channel_id, []).append(message.log_time)
            counts = {cid: len(t) for cid, t in times.items()}
    except READ_ERRORS as exc:
        raise LogError(f"{path}: corrupt ({exc}); " + RECOVER_HINT.format(path=path)) from None
    arrays = {cid: np.asarray(t, dtype=np.int64) for cid, t in times.items()}
    firsts = [int(a.min()) for a in arrays.values() if len(a)]
    lasts = [int(a.max()) for a in arrays.values() if len(a)]
    start = stats.message_start_time if stats is not None and stats.message_count else min(firsts, default=None)
    end = stats.message_end_time if stats is not None and stats.message_count else max(lasts, default=None)
    duration = (end - start) / 1e9 if start is not None and end is not None else 0.0
    cfg = recorded_config(metadata)
    robot = cfg.get("robot") if cfg else None
    namespace = robot.get("namespace", "robot") if isinstance(robot, dict) else "robot"
    per_topic = []
    for cid, channel in sorted(channels.items(), key=lambda item: item[1].topic):
        schema = schemas.get(channel.schema_id)
        log_times = arrays.get(cid, np.zeros(0, np.int64))
        per_topic.append(topic_stats(channel.topic, schema.name if schema else "", log_times, counts.get(cid, 0),
                                     start or 0, duration, namespace))
    return {
        "file": str(path), "size_bytes": size, "profile": header.profile, "library": header.library,
        "summary": summary is not None,
        "start_ns": start, "end_ns": end, "start_utc": utc(start), "end_utc": utc(end), "duration_s": duration,
        "message_count": sum(counts.values()),
        "uncompressed_bytes": sum(c.uncompressed_size for c in summary.chunk_indexes) if summary else None,
        "topics": per_topic,
        "flags": [{"topic": t["topic"], **flag} for t in per_topic for flag in t["flags"]],
        "metadata": metadata,
        "config": cfg,
    }


def fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def print_info(info: dict[str, Any]) -> None:
    print(f"file      {info['file']}  ({info['size_bytes'] / 1e6:.3f} MB, profile {info['profile'] or '-'}, "
          f"library {info['library'] or '-'}{'' if info['summary'] else ', no summary'})")
    print(f"start     {info['start_utc'] or '-'}")
    print(f"end       {info['end_utc'] or '-'}")
    print(f"duration  {info['duration_s']:.3f} s")
    print(f"messages  {info['message_count']} on {len(info['topics'])} topics")
    for name, record in info["metadata"].items():
        if name == "config":
            text = config_summary(info["metadata"])
        else:
            text = ", ".join(f"{k}={v if len(v) <= 80 else v[:77] + '...'}" for k, v in record.items())
        print(f"metadata  {name}: {text}")
    print()
    width = max([len(t["topic"]) for t in info["topics"]] + [5])
    type_width = max([len(t["type"]) for t in info["topics"]] + [4])
    print(f"{'topic':<{width}}  {'type':<{type_width}}  {'count':>7}  {'rate [Hz]':>9}  {'nominal [Hz]':>12}  "
          f"{'max gap [s]':>11}  {'at [s]':>8}")
    for t in info["topics"]:
        print(f"{t['topic']:<{width}}  {t['type']:<{type_width}}  {t['count']:>7}  {fmt(t['rate_hz'], '.2f'):>9}  "
              f"{fmt(t['nominal_hz'], 'g'):>12}  {fmt(t['max_gap_s'], '.3f'):>11}  {fmt(t['max_gap_at_s'], '.3f'):>8}")
    print()
    for flag in info["flags"]:
        print(f"FLAG {flag['topic']}: {flag['message']}")
    if not info["flags"]:
        print("no flags: every topic with a nominal rate is within 90 % of it, with no gap over 5 periods")


# ---- recover ------------------------------------------------------------------------------------------------------


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown (opcode 0x{opcode:02x})"


@dataclass
class Recovery:
    source: Path
    out: Path
    size: int  # [bytes] of the source
    stopped_at: int  # [bytes] offset of the first record not recovered
    reason: str
    chunks: int = 0
    messages: dict[str, int] = field(default_factory=dict)  # per topic
    first_log_time: int | None = None  # [ns]
    last_log_time: int | None = None  # [ns]
    orphans: int = 0  # messages on a channel never defined (dropped)


class Copier:
    """Copies records into a new MCAP, mapping the source's schema and channel ids to the writer's."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.writer: Writer | None = None
        self._schemas: dict[int, int] = {}
        self._channels: dict[int, tuple[int, str]] = {}

    def start(self, header: Header | None) -> Writer:
        if self.writer is None:
            self.writer = Writer(self._f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
            self.writer.start(profile=header.profile if header else "", library=header.library if header else "")
        return self.writer

    def add(self, record: Any, result: Recovery) -> None:
        writer = self.start(None)
        if isinstance(record, Schema):
            if record.id not in self._schemas:
                self._schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            if record.id not in self._channels:
                schema_id = self._schemas.get(record.schema_id, 0)
                self._channels[record.id] = (writer.register_channel(record.topic, record.message_encoding, schema_id,
                                                                     dict(record.metadata)), record.topic)
        elif isinstance(record, Message):
            mapped = self._channels.get(record.channel_id)
            if mapped is None:
                result.orphans += 1
                return
            channel_id, topic = mapped
            writer.add_message(channel_id, record.log_time, record.data, record.publish_time, record.sequence)
            result.messages[topic] = result.messages.get(topic, 0) + 1
            if result.first_log_time is None or record.log_time < result.first_log_time:
                result.first_log_time = record.log_time
            if result.last_log_time is None or record.log_time > result.last_log_time:
                result.last_log_time = record.log_time
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)


def default_out(source: Path) -> Path:
    return source.with_name(source.stem + ".recovered.mcap") if source.suffix else source.with_name(
        source.name + ".recovered.mcap")


def recover(source: Path, out: Path) -> Recovery:
    """Copy every complete record of `source` into a finished MCAP at `out` (docs/tools.md#log_cli)."""
    try:
        size = source.stat().st_size
        src = open(source, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogError(f"{source}: cannot read: {exc.strerror or exc}") from None
    part = out.with_name(out.name + ".part")
    with src:
        check_magic(source, src.read(len(MAGIC)), size)
        if out.resolve() == source.resolve():
            raise LogError(f"{out}: the output must not be the input")
        result = Recovery(source, out, size, len(MAGIC), "")
        try:
            with open(part, "wb") as dst:
                copy_records(src, Copier(dst), result)
        except OSError as exc:
            part.unlink(missing_ok=True)
            raise LogError(f"{out}: cannot write: {exc.strerror or exc}") from None
        except BaseException:
            part.unlink(missing_ok=True)
            raise
    os.replace(part, out)
    return result


def copy_records(src: io.BufferedReader, copier: Copier, result: Recovery) -> None:
    """Copy what mcap's StreamReader reads from `src` (just past the magic) until the first record it cannot read."""
    # emit_chunks: one whole record per step, so src.tell() between steps is the start of the next record. Chunk CRCs
    # are checked by breakup_chunk below (StreamReader's own CRC check is the data end's, off with skip_magic).
    records = StreamReader(src, skip_magic=True, emit_chunks=True, record_size_limit=result.size).records
    while True:
        result.stopped_at = src.tell()
        head = src.peek(1)[:1]
        if not head:
            result.reason = "end of file, after a complete record"
            break
        # Guard: StreamReader skips opcode 0 (reserved) as an unknown record; a zero-filled tail (blocks allocated but
        # never written) would be read as empty records and anything after it as if it were data.
        if head == b"\x00":
            result.reason = "opcode 0 (zeros where the file was not written?)"
            break
        what = opcode_name(head[0])
        try:
            record = next(records)
            # a chunk counts whole or not at all: all of it is read before any of it is copied
            inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
        except READ_ERRORS as exc:
            name = type(exc).__qualname__ if type(exc).__module__ == "builtins" else \
                f"{type(exc).__module__}.{type(exc).__qualname__}"
            text = f"{name}: {exc}" if str(exc) else name
            # a read came short (EndOfFile, or struct.error unpacking it): the file ends inside this record
            result.reason = f"incomplete {what} record, the file ends inside it ({text})" \
                if isinstance(exc, (EndOfFile, struct.error)) else f"corrupt {what} record ({text})"
            break
        if isinstance(record, (DataEnd, Footer)):
            result.reason = f"{what} reached: the file was finished, nothing was missing"
            break
        if isinstance(record, Header):
            copier.start(record)
            continue
        for item in inner:
            copier.add(item, result)
        result.chunks += isinstance(record, Chunk)
    copier.start(None).finish()


def print_recovery(r: Recovery) -> None:
    total = sum(r.messages.values())
    print(f"recovered {total} messages on {len(r.messages)} topics from {r.chunks} chunks of {r.source} into {r.out}")
    width = max([len(t) for t in r.messages] + [5])
    for topic_name, count in sorted(r.messages.items()):
        print(f"  {topic_name:<{width}}  {count:>7}")
    if r.orphans:
        print(f"dropped {r.orphans} messages on channels the file never defines")
    print(f"stopped at byte {r.stopped_at} of {r.size} ({r.size - r.stopped_at} bytes not recovered): {r.reason}")
    if r.last_log_time is None:
        print("no complete chunk: no message recovered")
    else:
        span = (r.last_log_time - (r.first_log_time or r.last_log_time)) / 1e9
        print(f"last recovered log time: {utc(r.last_log_time)} ({r.last_log_time} ns, +{span:.3f} s after the first "
              f"message); the recording went on for an unknown time after it (a hard kill loses at most the last "
              f"flush period, {FLUSH_PERIOD:g} s)")


# ---- command line -------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trundle log", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="{info,recover}")
    info = sub.add_parser(
        "info", help="duration, topics, counts, rates [Hz], longest gaps [s]; FLAGs slow or gappy topics",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Summarise a finished MCAP log. Times are log (receive) times; rates in Hz, gaps in s, positions "
                    "in s since the first message.\nFLAG: mean rate < 90 % of the topic table's nominal rate, or a "
                    "gap > 5 nominal periods (topics without a nominal rate are not flagged).\nExit 0 when the file "
                    "reads, 2 when it is not MCAP or unfinished (then run `trundle log recover`).")
    info.add_argument("file", type=Path, metavar="FILE", help="MCAP file written by `trundle record`")
    info.add_argument("--json", action="store_true", help="print everything as JSON, the full config included")
    rec = sub.add_parser(
        "recover", help="copy what a killed recorder left (complete chunks) into a finished MCAP",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Read an unfinished MCAP record by record and copy every schema, channel, metadata record and "
                    "message of complete chunks into a new, finished MCAP (zstd chunks, indexes, summary). Stops "
                    "at the first incomplete or corrupt record; a hard kill loses at most the last flush period "
                    f"({FLUSH_PERIOD:g} s).\nExit 0 when OUT was written, 2 when IN is not an MCAP file.")
    rec.add_argument("file", type=Path, metavar="IN", help="the unfinished MCAP file")
    rec.add_argument("--out", type=Path, metavar="OUT", help="where to write (default: IN with suffix .recovered.mcap)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "info":
            info = read_info(args.file)
            if args.json:
                print(json.dumps(info, indent=2))
            else:
                print_info(info)
        else:
            print_recovery(recover(args.file, args.out or default_out(args.file)))
    except LogError as exc:
        print(f"trundle log {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `trundle log info run.mcap | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(main())
