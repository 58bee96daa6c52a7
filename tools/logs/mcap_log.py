"""The MCAP file a run is recorded to: ros2msg schemas, CDR payloads, zstd chunks flushed every FLUSH_PERIOD; and the
reading that the tools judging, re-simulating and viewing a log share (decoded messages by key, metadata, the
recorded configuration).

Kept free of Zenoh so that the tools that only read or write logs (`trundle log`, `trundle resim`) need no session.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.reader import FOOTER_SIZE, make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from trundle import msgs

FLUSH_PERIOD = 1.0  # [s] bound on what a hard kill of the recorder can lose
MAGIC = b"\x89MCAP0\r\n"
RECOVER_HINT = "run `trundle log recover {path}`"

log = logging.getLogger("log")


class McapSink:
    """Owns the MCAP writer: lazily registers one schema per type and one channel per key.

    The writer keeps an index entry per chunk (about 1.3 kB) for the summary it writes on close, and a chunk ends
    every FLUSH_PERIOD: memory grows with the length of a recording, about 4 MB an hour, not with its rate."""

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

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def flush(self) -> None:
        """End the chunk in progress, so what was written so far survives a hard kill."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= FLUSH_PERIOD:
            self.flush()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


class MessageDecoder:
    """How a logged payload becomes a message, for every reader of a log.

    Decoded by trundle.msgs (rosbags' typestore), the decoder the processes themselves use, so a re-simulation sees
    exactly the objects the live component saw (and it is about twice as fast as mcap_ros2's). A type the typestore
    does not know (a channel someone else recorded) falls back to mcap_ros2's decoder built from the schema text. A
    payload that does not decode is logged, once per channel, and answered with None: never fatal to the reading.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.known = msgs.typestore().types
        self.fallback = DecoderFactory()
        self.failed: set[int] = set()

    def __call__(self, schema: Any, channel: Any, data: bytes) -> Any | None:
        try:
            if schema is not None and schema.name in self.known:
                return msgs.decode(data, schema.name)
            decoder = self.fallback.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise ValueError(f"no decoder for encoding {channel.message_encoding!r}")
            return decoder(data)
        except Exception as exc:  # one bad record must not end the reading of a log
            if channel.id not in self.failed:
                self.failed.add(channel.id)
                log.error("%s: a message on %s does not decode (%s); skipped, and any further ones on it",
                          self.path, channel.topic, exc)
            return None


def iter_decoded(path: Path, keys: Iterable[str]) -> Iterator[tuple[str, Any]]:
    """(Zenoh key, decoded message) of the given keys in a log, in log order; MCAP channels are "/<key>".
    Decoded by MessageDecoder: one that does not decode is logged and skipped."""
    wanted = {f"/{k}": k for k in keys}
    decode = MessageDecoder(path)
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=list(wanted)):
            decoded = decode(schema, channel, message.data)
            if decoded is not None:
                yield wanted[channel.topic], decoded


def read_decoded(path: Path, keys: Iterable[str]) -> dict[str, list[Any]]:
    """The decoded messages of each given key, in log order (an empty list for a key the log does not hold)."""
    out: dict[str, list[Any]] = {k: [] for k in keys}
    for key, msg in iter_decoded(path, out):
        out[key].append(msg)
    return out


def sent_and_recorded(path: Path, diagnostics_key: str, publishers: Iterable[str],
                      until_ns: int | None = None) -> dict[str, tuple[int, int]]:
    """Per key that a process of `publishers` counts in its diagnostics (`sent.<key>`): (messages it says it sent,
    messages the log holds), both between its second and its last diagnostics logged before `until_ns` (the second:
    the recorder may have joined mid-second). A process with fewer than three such diagnostics is left out. This is
    how a log taken across a link is checked for loss against its publishers' own counts."""
    wanted = set(publishers)
    received: dict[str, list[int]] = {}
    diags: dict[str, list[tuple[int, dict[str, str]]]] = {}
    decode = MessageDecoder(path)
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            key = channel.topic.lstrip("/")
            received.setdefault(key, []).append(message.log_time)
            if key != diagnostics_key or (until_ns is not None and message.log_time >= until_ns):
                continue
            decoded = decode(schema, channel, message.data)
            for st in decoded.status if decoded is not None else ():
                if st.name in wanted:
                    diags.setdefault(st.name, []).append((message.log_time, msgs.diagnostic_values(st)))
    out: dict[str, tuple[int, int]] = {}
    for series in diags.values():
        if len(series) < 3:
            continue
        (t0, v0), (t1, v1) = series[1], series[-1]
        for k in (k for k in v1 if k.startswith("sent.") and k in v0):
            key = k[len("sent."):]
            out[key] = (int(v1[k]) - int(v0[k]), sum(1 for t in received.get(key, []) if t0 < t < t1))
    return out


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def recorded_config(metadata: dict[str, dict[str, str]], *components: str) -> dict[str, Any] | None:
    """The configuration a log records: that of the first of `components` found (`config/<component>`, asked of
    each component as it announced itself), else the recorder's own (`config`); None if there is none or it is not
    a JSON object."""
    for name in (*(f"config/{c}" for c in components), "config"):
        text = metadata.get(name, {}).get("config")
        if text is None:
            continue
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            return None
        return value if isinstance(value, dict) else None
    return None


class LogError(Exception):
    """A file this tool cannot read; the message says why and what to do."""


def check_magic(path: Path, head: bytes, size: int) -> None:
    if size == 0:
        raise LogError(f"{path}: empty file, no MCAP data (a recorder killed before its first flush leaves one): "
                       "nothing to recover")
    if head != MAGIC:
        if MAGIC.startswith(head):
            raise LogError(f"{path}: truncated inside the MCAP magic ({size} bytes): nothing to recover")
        raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")


def check_file(path: Path) -> int:
    """Size of an MCAP file that was finished (magic at both ends); LogError otherwise."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(0, size - len(MAGIC)))
            tail = f.read(len(MAGIC))
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    check_magic(path, head, size)
    if size < 2 * len(MAGIC) + FOOTER_SIZE or tail != MAGIC:
        raise LogError(f"{path}: truncated: no MCAP footer, the recorder did not finish the file (killed?); "
                       + RECOVER_HINT.format(path=path))
    return size
