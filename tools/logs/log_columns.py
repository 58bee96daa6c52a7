"""Column-wise reading of a log: all the messages of a channel decoded at once into numpy columns.

Messages that share one CDR byte layout are decoded by one numpy structured dtype in a single `frombuffer`, the rest
message by message with rosbags; columns are named by dotted field paths (`pose.pose.position.x`).
Details: docs/tools.md#log_columns
"""

from __future__ import annotations

import functools
import logging
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from rosbags.interfaces import Nodetype

from tools.logs.mcap_log import MessageDecoder
from trundle import msgs

log = logging.getLogger("log")

CDR_LE = b"\x00\x01"  # encapsulation header of little-endian plain CDR (the last two bytes are options)
HEADER = 4
_NUMPY = {"bool": "?", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
          "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8"}
_U32 = struct.Struct("<I")


class LayoutError(Exception):
    """The type, or this payload, has no fixed layout this module can decode at once."""


@dataclass
class Channel:
    """One recorded key: receive (log) and publish times [ns] and the decoded messages, in log order.

    `columns` holds the messages as columns; `messages` holds them decoded one by one (rosbags objects) for a type
    that cannot be laid out. Exactly one of the two is filled.
    """

    key: str
    typename: str
    log_time: np.ndarray
    publish_time: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    messages: list[Any] | None = None

    def __len__(self) -> int:
        return len(self.log_time)

    def stamp_ns(self, prefix: str = "header.stamp") -> np.ndarray:
        """builtin_interfaces/Time at `prefix` as int64 nanoseconds (exact, like msgs.to_nanoseconds)."""
        return self.columns[f"{prefix}.sec"].astype(np.int64) * 1_000_000_000 + self.columns[f"{prefix}.nanosec"]

    def stamp(self, prefix: str = "header.stamp") -> np.ndarray:
        """The same stamps in float seconds."""
        return self.columns[f"{prefix}.sec"] + self.columns[f"{prefix}.nanosec"] * 1e-9


# ---- layout of one message -------------------------------------------------------------------------------------


ONE, REPEATED, SEQUENCE = "one", "repeated", "sequence"  # a leaf: once; once per item of a sequence/array; an array


@dataclass
class _Layout:
    size: int
    leaves: list[tuple[str, int, str, tuple[int, ...], str]] = field(default_factory=list)  # path, offset, dtype,
    lengths: list[int] = field(default_factory=list)  # offsets of the uint32 lengths         shape, mode
    empty: dict[str, tuple[str, tuple[int, ...]]] = field(default_factory=dict)  # paths of an empty sequence


def _align(pos: int, size: int) -> int:
    return HEADER + ((pos - HEADER + size - 1) & -size)


class _Walker:
    def __init__(self, store: Any, data: bytes) -> None:
        self.store, self.data, self.layout = store, data, _Layout(len(data))

    def u32(self, pos: int) -> int:
        if pos + 4 > len(self.data):
            raise LayoutError("payload ends inside a length field")
        return _U32.unpack_from(self.data, pos)[0]

    def struct(self, typename: str, pos: int, prefix: str, mode: str, in_seq: bool) -> int:
        for name, desc in self.store.fielddefs[typename][1]:
            pos = self.field(desc, pos, f"{prefix}{name}", mode, in_seq)
        return pos

    def field(self, desc: Any, pos: int, path: str, mode: str, in_seq: bool) -> int:
        kind, spec = desc
        if kind == Nodetype.NAME:
            return self.struct(spec, pos, f"{path}.", mode, in_seq)
        if kind == Nodetype.BASE:
            return self.base(spec[0], pos, path, (), mode)
        if kind == Nodetype.ARRAY:
            sub, count = spec
            if sub[0] == Nodetype.BASE and sub[1][0] != "string":
                return self.base(sub[1][0], pos, path, (count,), mode)
            for _ in range(count):
                pos = self.field(sub, pos, path, REPEATED, in_seq)
            return pos
        sub = spec[0]  # a sequence
        if in_seq:
            raise LayoutError("a sequence inside a sequence")
        pos = _align(pos, 4)
        count = self.u32(pos)
        self.layout.lengths.append(pos)
        pos += 4
        if sub[0] == Nodetype.BASE and sub[1][0] != "string":
            return self.base(sub[1][0], pos, path, (count,), SEQUENCE)
        if count == 0:
            self.layout.empty.update(_leaf_types(self.store, sub, path))
        for _ in range(count):
            pos = self.field(sub, pos, path, REPEATED, True)
        return pos

    def base(self, typ: str, pos: int, path: str, shape: tuple[int, ...], mode: str) -> int:
        if typ == "string":
            pos = _align(pos, 4)
            n = self.u32(pos)
            if n == 0:
                raise LayoutError("a string without its NUL")
            self.layout.lengths.append(pos)
            self.layout.leaves.append((path, pos + 4, f"S{n - 1}", (), mode))
            pos += 4 + n
        else:
            if typ not in _NUMPY:
                raise LayoutError(f"primitive {typ}")
            size = np.dtype(_NUMPY[typ]).itemsize
            count = shape[0] if shape else 1
            if count:  # an empty sequence aligns nothing
                pos = _align(pos, min(size, 8))
            self.layout.leaves.append((path, pos, _NUMPY[typ], shape, mode))
            pos += size * count
        if pos > len(self.data):
            raise LayoutError("payload shorter than its layout")
        return pos


def _leaf_types(store: Any, desc: Any, path: str) -> dict[str, tuple[str, tuple[int, ...]]]:
    """{path: (dtype, item shape)} of every leaf under `desc`: the columns of a sequence that happens to be empty."""
    kind, spec = desc
    if kind == Nodetype.NAME:
        out: dict[str, tuple[str, tuple[int, ...]]] = {}
        for name, sub in store.fielddefs[spec][1]:
            out.update(_leaf_types(store, sub, f"{path}.{name}"))
        return out
    if kind == Nodetype.BASE:
        return {path: ("U1" if spec[0] == "string" else _NUMPY.get(spec[0], "O"), ())}
    sub, count = spec
    if sub[0] == Nodetype.BASE and sub[1][0] != "string":
        return {path: (_NUMPY.get(sub[1][0], "O"), (count,))}
    return _leaf_types(store, sub, path)


def _layout(store: Any, typename: str, data: bytes) -> _Layout:
    if len(data) < HEADER or data[:2] != CDR_LE:
        raise LayoutError("not little-endian plain CDR")
    walker = _Walker(store, data)
    end = walker.struct(typename, HEADER, "", ONE, False)
    if end + 3 < len(data):  # as rosbags: at most alignment padding may follow
        raise LayoutError("payload longer than its layout")
    return walker.layout


# ---- a channel -------------------------------------------------------------------------------------------------


def _decode_group(layout: _Layout, rows: np.ndarray) -> dict[str, Any]:
    """Columns of messages sharing `layout`, given as rows of bytes (n, layout.size): {path: array (n, ...)}
    (repeated paths stacked on axis 1)."""
    names, formats, offsets = [], [], []
    per_path: dict[str, list[str]] = {}
    modes: dict[str, tuple[str, bool]] = {}
    for i, (path, offset, fmt, shape, mode) in enumerate(layout.leaves):
        names.append(f"f{i}")
        formats.append((fmt, shape) if shape else fmt)
        offsets.append(offset)
        per_path.setdefault(path, []).append(f"f{i}")
        modes[path] = (mode, fmt.startswith("S"))
    rec = np.ascontiguousarray(rows).view(np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": layout.size}))[:, 0]
    out: dict[str, Any] = {}
    for path, fields in per_path.items():
        mode, is_string = modes[path]
        cols = [np.char.decode(rec[f], "utf-8") if is_string else rec[f] for f in fields]
        out[path] = np.stack(cols, axis=1) if mode == REPEATED else np.ascontiguousarray(cols[0])
    for path, (fmt, shape) in layout.empty.items():
        out[path] = np.empty((len(rows), 0, *shape), dtype=fmt)
    return out


Group = tuple[_Layout, np.ndarray, np.ndarray]  # layout, indices of its messages, their bytes (n, layout.size)


def _groups(store: Any, typename: str, payloads: list[bytes]) -> tuple[list[Group], list[int]]:
    """Messages grouped by shared layout, and the indices that have none. The messages of one size are joined into
    rows of bytes once; groups take their rows from there."""
    by_size: dict[int, list[int]] = {}
    for i, p in enumerate(payloads):
        by_size.setdefault(len(p), []).append(i)
    groups: list[Group] = []
    loose: list[int] = []
    for size, members in by_size.items():
        pending = np.array(members)
        rows = np.frombuffer(b"".join(payloads[i] for i in members), dtype=np.uint8).reshape(-1, size)
        while len(pending):
            first = int(pending[0])
            try:
                layout = _layout(store, typename, payloads[first])
            except LayoutError:
                loose.append(first)
                pending, rows = pending[1:], rows[1:]
                continue
            at = (np.array(layout.lengths, dtype=int)[:, None] + np.arange(4)).ravel()
            same = (rows[:, at] == rows[0, at]).all(axis=1)
            if same.all():
                groups.append((layout, pending, rows))
                break
            groups.append((layout, pending[same], rows[same]))
            pending, rows = pending[~same], rows[~same]
    return groups, sorted(loose)


def _merge(n: int, parts: list[tuple[np.ndarray, dict[str, Any]]]) -> dict[str, np.ndarray]:
    """Columns of the whole channel from its groups' columns, rows back in log order."""
    paths: list[str] = []
    for _idx, cols in parts:
        paths += [p for p in cols if p not in paths]
    out: dict[str, np.ndarray] = {}
    for path in paths:
        pieces = [(idx, cols[path]) for idx, cols in parts if path in cols]
        shapes = {c.shape[1:] for _i, c in pieces}
        if len(pieces) == len(parts) and len(shapes) == 1:
            col = np.empty((n, *shapes.pop()), dtype=np.result_type(*(c.dtype for _i, c in pieces)))
            for idx, c in pieces:
                col[idx] = c
        else:  # lengths differ between groups (or a path only some groups have): one array per message
            col = np.empty(n, dtype=object)
            for idx, c in pieces:
                for j, row in zip(idx, c, strict=True):
                    col[j] = row
        out[path] = col
    return out


def decode_columns(typename: str, payloads: list[bytes]) -> tuple[dict[str, np.ndarray], list[int]]:
    """Columns of `payloads` (CDR messages of `typename`), and the indices of the ones that could not be laid out.

    Raises LayoutError for a type with no fixed layout at all (a sequence inside a sequence)."""
    store = msgs.typestore()
    if _nested_sequence(store, typename, False):
        raise LayoutError(f"{typename} has a sequence inside a sequence")
    groups, loose = _groups(store, typename, payloads)
    parts = [(idx, _decode_group(layout, rows)) for layout, idx, rows in groups]
    if loose:
        keep = np.setdiff1d(np.arange(len(payloads)), loose)
        remap = np.full(len(payloads), -1)
        remap[keep] = np.arange(len(keep))
        parts = [(remap[idx], cols) for idx, cols in parts]
        return _merge(len(keep), parts), loose
    return _merge(len(payloads), parts), loose


def _nested_sequence(store: Any, typename: str, in_seq: bool) -> bool:
    for _name, (kind, spec) in store.fielddefs[typename][1]:
        sub = spec[0] if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) else (kind, spec)
        if kind == Nodetype.SEQUENCE and in_seq:
            return True
        if sub[0] == Nodetype.NAME and _nested_sequence(store, sub[1], in_seq or kind == Nodetype.SEQUENCE):
            return True
    return False


# ---- a log -----------------------------------------------------------------------------------------------------


def read_columns(path: Path, keys: Iterable[str]) -> dict[str, Channel]:
    """Every message of the given keys in a log, decoded by channel (docs/tools.md#log_columns); keys the log does
    not hold are absent. A message that decodes neither way is logged and left out, with its times."""
    wanted = {f"/{k}": k for k in keys}
    raw: dict[str, tuple[Any, Any, list[bytes], list[int], list[int]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=list(wanted)):
            entry = raw.get(channel.topic)
            if entry is None:
                entry = raw[channel.topic] = (schema, channel, [], [], [])
            entry[2].append(message.data)
            entry[3].append(message.log_time)
            entry[4].append(message.publish_time)
    store = msgs.typestore()
    decoder = MessageDecoder(path)
    out: dict[str, Channel] = {}
    for topic, (schema, channel, payloads, log_times, publish_times) in raw.items():
        key, typename = wanted[topic], schema.name if schema else ""
        if typename not in store.types:
            log.error("%s: %s has type %r, which trundle's messages do not define; not read", path, topic, typename)
            continue
        one_by_one = functools.partial(_one_by_one, decoder, schema, channel, payloads)
        channel_out = Channel(key, typename, np.array([], np.int64), np.array([], np.int64))
        try:
            channel_out.columns, loose = decode_columns(typename, payloads)
        except LayoutError:
            channel_out.messages, loose = one_by_one(range(len(payloads)))
        else:
            if loose and len(one_by_one(loose)[1]) < len(loose):
                # some decode, just not at once (big-endian CDR, say): the whole channel message by message then
                channel_out.columns = {}
                channel_out.messages, loose = one_by_one(range(len(payloads)))
        bad = set(loose)
        channel_out.log_time = np.array([t for i, t in enumerate(log_times) if i not in bad], dtype=np.int64)
        channel_out.publish_time = np.array([t for i, t in enumerate(publish_times) if i not in bad], dtype=np.int64)
        out[key] = channel_out
    return out


def join_channels(parts: list[Channel]) -> Channel:
    """One key's channels from several logs (a run's recordings, in the order they were written) as one."""
    first = parts[0]
    if len(parts) == 1:
        return first
    if any(p.typename != first.typename for p in parts):
        raise ValueError(f"{first.key} changes type across the logs: {sorted({p.typename for p in parts})}")
    joined = Channel(first.key, first.typename, np.concatenate([p.log_time for p in parts]),
                     np.concatenate([p.publish_time for p in parts]))
    if all(p.messages is None for p in parts) and all(p.columns.keys() == first.columns.keys() for p in parts):
        joined.columns = {name: np.concatenate([p.columns[name] for p in parts]) for name in first.columns}
    else:  # laid out in one log, message by message in another: the messages are what both have
        raise ValueError(f"{first.key}: the logs decoded it differently (columns in one, messages in another)")
    return joined


def _one_by_one(decode: MessageDecoder, schema: Any, channel: Any, payloads: list[bytes],
                indices: Iterable[int]) -> tuple[list[Any], list[int]]:
    """(messages at `indices` that decode, indices of those that do not)."""
    decoded, bad = [], []
    for i in indices:
        msg = decode(schema, channel, payloads[i])
        if msg is None:
            bad.append(i)
        else:
            decoded.append(msg)
    return decoded, bad
