"""Replay a recorded MCAP log: republish it on Zenoh, or send its received CAN frames onto a CAN bus.

Payloads as recorded, at the recorded pace scaled by --speed on absolute deadlines, nothing dropped; with --can the
log stands in for the motor controllers. What the stack acts on is left out while a bridge is live.
Details: docs/tools.md#replay
"""

from __future__ import annotations

import argparse
import fnmatch
import logging
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import zenoh
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel
from tqdm import tqdm

from tools.logs.mcap_log import LogError, check_file
from trundle import msgs, topics
from trundle.canbus import open_bus, send_frames
from trundle.component import run_main, stop_on_signals
from trundle.config import Config
from trundle.transport import alive_key, encoding_for, open_session

DESCRIPTION = """\
Replay a recorded MCAP log: republish it on Zenoh, or send its received CAN frames onto a CAN bus.

Zenoh (default): every selected message goes out on its original key (the channel topic without the leading slash),
encoding application/cdr;<type>, payload bytes exactly as recorded, in log time order and at the recorded pace
scaled by --speed (--max-speed: as fast as Zenoh takes them). Ground truth (sim/...) is replayed like every other
topic. Nothing is dropped; a message that goes out more than 2 ms after its deadline is counted late.

--can (hardware-in-the-loop replay): instead of Zenoh topics, the raw frames the bridge RECEIVED (robot/can/rx) are sent
onto the configured python-can bus (can.interface, can.channel, default the Zenoh virtual bus), with their recorded
timing: the log stands in for the motor controllers, so a bridge and the stack can run against a recorded motor
controller. Frames the bus delivers to the replay (the bridge's commands) are read and discarded.

The selection is read into memory first (a default run is a few MB; --start/--end bound it). --wait-for-subscribers
SECONDS waits, up to that long, for a subscriber on every key (with --can on the Zenoh virtual bus: a receiver on
the bus); keys still without one after the timeout are named and replayed anyway.

A replay into a running robot: while a bridge is live on the endpoint, the topics the stack acts on (wheels/cmd, ticks,
odometry, goals, trajectories: `trundle.topics.ACTED_ON`) are left out, with a warning, unless --allow-commands.

Exit status: 0 when done (or stopped by Ctrl-C), 2 for a missing or unreadable file, a file that is not MCAP, or an
empty selection; 1 if the Zenoh session or the CAN bus cannot be opened.

examples:
  trundle replay runs/20250101-120000/run.mcap
  trundle replay run.mcap --speed 4 --topics 'robot/odom' 'sim/*'
  trundle replay run.mcap --max-speed --start 2.5 --end 8
  trundle replay run.mcap --can --loop          # then: trundle bridge, trundle localization, ...
Details: docs/tools.md#replay
"""

log = logging.getLogger("replay")

CAN_TYPES = (msgs.CAN_FRAME_ARRAY, msgs.CAN_FRAME)  # can/rx as recorded now, and before the bridge batched it

LATE_TOLERANCE = 0.002  # [s] a message sent later than this after its deadline is counted late
PROGRESS_PERIOD = 0.1  # [s] of wall time between progress bar refreshes
STOP_CHECK_EVERY = 256  # messages between stop-flag checks at --max-speed
WAIT_POLL = 0.01  # [s] poll period of the matching status while waiting for subscribers


# ---- reading the log ---------------------------------------------------------------------------------------------


@dataclass
class Selection:
    """The selected channels and messages of a log, in memory, in log time order."""

    path: Path
    log_start: int  # [ns] log time of the first message in the file: --start and --end count from it
    channels: dict[int, Channel]
    typenames: dict[int, str]  # channel id -> ROS 2 type (the schema name)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # (log time ns, channel id, payload)

    @property
    def span(self) -> float:
        """[s] of log time from the first to the last selected message."""
        return (self.messages[-1][0] - self.messages[0][0]) / 1e9 if self.messages else 0.0

    def keys(self) -> list[str]:
        return sorted({key_of(c) for c in self.channels.values()})

    def without(self, keys: set[str]) -> Selection:
        """This selection less the channels on `keys`."""
        channels = {cid: c for cid, c in self.channels.items() if key_of(c) not in keys}
        return Selection(self.path, self.log_start, channels, {cid: self.typenames[cid] for cid in channels},
                         [m for m in self.messages if m[1] in channels])


def key_of(channel: Channel) -> str:
    return channel.topic.lstrip("/")


def topic_matches(topic: str, patterns: Sequence[str] | None) -> bool:
    """fnmatch glob on the topic name, with or without its leading slash (`*` also matches `/`)."""
    if not patterns:
        return True
    bare = topic.lstrip("/")
    return any(fnmatch.fnmatchcase(topic, p) or fnmatch.fnmatchcase(bare, p) for p in patterns)


def read_selection(path: Path, patterns: Sequence[str] | None, start: float | None, end: float | None,
                   can_key: str | None = None) -> Selection:
    """Read the messages of the channels whose topic matches `patterns` (or exactly `can_key`) with
    start <= log time - log start < end [s]."""
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if not path.is_file():
        raise LogError(f"{path}: not a file")
    check_file(path)  # an MCAP file, and a finished one (a killed recording is told how to recover)
    try:
        with open(path, "rb") as stream:
            reader = SeekingReader(stream)
            try:
                summary = reader.get_summary()
            except (McapError, ValueError, EOFError, OSError, struct.error) as exc:  # killed recording: no footer
                summary = None
                log.debug("no summary: %s", exc)
            if summary is None:
                raise LogError(f"{path}: the MCAP file has no summary section (a killed recording?); recover it "
                               "first (trundle log)")
            log_start = _log_start(summary)
            if log_start is None:
                raise LogError(f"{path}: the log holds no messages")
            channels: dict[int, Channel] = {}
            typenames: dict[int, str] = {}
            for cid, channel in summary.channels.items():
                wanted = channel.topic == f"/{can_key}" if can_key else topic_matches(channel.topic, patterns)
                if not wanted:
                    continue
                schema = summary.schemas.get(channel.schema_id)
                if channel.message_encoding != "cdr" or schema is None:
                    log.warning("skipping %s: not a CDR channel with a schema (%s)", channel.topic,
                                channel.message_encoding)
                    continue
                if can_key and schema.name not in CAN_TYPES:
                    raise LogError(f"{path}: {channel.topic} holds {schema.name}, not {msgs.CAN_FRAME_ARRAY}")
                channels[cid] = channel
                typenames[cid] = schema.name
            if not channels:
                available = ", ".join(sorted(c.topic for c in summary.channels.values())) or "none"
                what = f"no /{can_key} channel" if can_key else f"no topic matches {' '.join(patterns or [])}"
                raise LogError(f"{path}: empty selection, {what} (topics in the log: {available})")
            bounds: dict[str, int] = {}
            if start is not None:
                bounds["starting_at"] = log_start + round(start * 1e9)
            if end is not None:
                bounds["ending_before"] = log_start + round(end * 1e9)
            selected = Selection(path, log_start, channels, typenames)
            # File order, then a stable sort: the recorder writes in (nearly) log time order, which timsort takes in
            # one pass, where the reader's own log-time merge compares every message in Python.
            selected.messages = [
                (m.log_time, m.channel_id, m.data)
                for _schema, _channel, m in reader.iter_messages(
                    topics=[c.topic for c in channels.values()], log_time_order=False, **bounds)
                if m.channel_id in channels  # a skipped channel may share a topic name with a selected one
            ]
            selected.messages.sort(key=lambda item: item[0])
    except LogError:
        raise
    except McapError as exc:
        raise LogError(f"{path}: not an MCAP file, or a damaged one: {exc}") from None
    except (OSError, ValueError, EOFError, struct.error) as exc:  # a short read is a struct.error
        raise LogError(f"{path}: not an MCAP file, or a damaged one ({type(exc).__name__}: {exc})") from None
    if not selected.messages:
        window = f"between {start or 0.0:g} s and {'the end' if end is None else f'{end:g} s'}"
        raise LogError(f"{path}: empty selection, no message of {', '.join(selected.keys())} {window}")
    return selected


def _log_start(summary: Any) -> int | None:
    if summary.statistics is not None and summary.statistics.message_count > 0:
        return int(summary.statistics.message_start_time)
    starts = [c.message_start_time for c in summary.chunk_indexes]
    return min(starts) if starts else None


# ---- timing ------------------------------------------------------------------------------------------------------


@dataclass
class PassResult:
    sent: int = 0
    late: int = 0
    log_time: float = 0.0  # [s] of log time replayed: first to last message sent
    wall_time: float = 0.0  # [s] first message sent to last sent


class Progress:
    """A tqdm bar of log time replayed [s], on stderr; disabled when stderr is not a terminal or on request."""

    def __init__(self, total: float, enabled: bool) -> None:
        self._bar = tqdm(total=round(total, 2), unit="s", desc="replay", file=sys.stderr, dynamic_ncols=True,
                         disable=None if enabled else True, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s log "
                         "[{elapsed}<{remaining}]")

    def show(self, log_seconds: float) -> None:
        self._bar.update(round(log_seconds, 2) - self._bar.n)

    def restart(self, desc: str) -> None:
        self._bar.reset()
        self._bar.set_description(desc)

    def close(self) -> None:
        self._bar.close()


def play(items: Sequence[tuple[int, Callable[[Any], None], Any]], speed: float | None, stop: threading.Event,
         progress: Progress | None = None, clock: Callable[[], float] = time.perf_counter) -> PassResult:
    """Send every item (log time ns, send, argument) by calling send(argument) at its deadline.

    Deadlines are absolute: the first item goes out at once, item i at (log_i - log_0) / speed after it. With speed
    None there is no waiting. Stops early, between two items, once `stop` is set.
    """
    result = PassResult()
    if not items:
        return result
    first = items[0][0]
    last = first
    t0 = clock()
    next_show = t0 + PROGRESS_PERIOD
    if speed is None:
        for i, (log_ns, send, arg) in enumerate(items):
            send(arg)
            last = log_ns
            if i % STOP_CHECK_EVERY == 0:
                if stop.is_set():
                    result.sent = i + 1
                    break
                if progress is not None and clock() >= next_show:
                    progress.show((log_ns - first) / 1e9)
                    next_show = clock() + PROGRESS_PERIOD
        else:
            result.sent = len(items)
    else:
        scale = 1e-9 / speed
        for log_ns, send, arg in items:
            deadline = t0 + (log_ns - first) * scale
            wait = deadline - clock()
            if wait > 0.0 and stop.wait(wait):
                break
            if stop.is_set():
                break
            now = clock()
            if now - deadline > LATE_TOLERANCE:
                result.late += 1
            send(arg)
            result.sent += 1
            last = log_ns
            if progress is not None and now >= next_show:
                progress.show((log_ns - first) / 1e9)
                next_show = now + PROGRESS_PERIOD
    result.wall_time = clock() - t0
    result.log_time = (last - first) / 1e9
    if progress is not None:
        progress.show(result.log_time)
    return result


# ---- outputs -----------------------------------------------------------------------------------------------------


class ZenohOutput:
    """One publisher per (key, type) on the session given (closed with this output); payloads go out untouched, with
    the encoding of their type."""

    def __init__(self, cfg: Config, sel: Selection, session: Any) -> None:
        self.description = f"Zenoh {cfg.zenoh.endpoint}"
        self._session = session
        self._pubs: dict[tuple[str, str], Any] = {}
        self._by_channel: dict[int, Callable[[bytes], None]] = {}
        try:
            for cid, channel in sel.channels.items():
                ident = (key_of(channel), sel.typenames[cid])
                pub = self._pubs.get(ident)
                if pub is None:
                    # BLOCK: a full local queue waits (the message is then late) instead of dropping the message.
                    pub = self._session.declare_publisher(ident[0], encoding=encoding_for(ident[1]),
                                                          congestion_control=zenoh.CongestionControl.BLOCK)
                    self._pubs[ident] = pub
                self._by_channel[cid] = pub.put
        except BaseException:
            self._session.close()
            raise

    def unmatched(self) -> list[str]:
        return sorted(key for (key, _type), pub in self._pubs.items() if not pub.matching_status.matching)

    def items(self, sel: Selection) -> list[tuple[int, Callable[[Any], None], Any]]:
        by_channel = self._by_channel
        return [(log_ns, by_channel[cid], data) for log_ns, cid, data in sel.messages]

    def restart(self) -> None:
        pass

    def report(self) -> str | None:
        return None

    def close(self) -> None:
        # Close the session while the publishers are still referenced: undeclaring (or dropping) a publisher first
        # sends its undeclaration on the control priority, ahead of the data still queued, and the remote end then
        # drops that data (its key is gone). The session's close delivers what is queued.
        self._session.close()
        self._by_channel.clear()
        self._pubs.clear()


class CanOutput:
    """Recorded can/rx frames -> python-can frames on the configured bus, stamped on the replay clock. Frames read off
    the bus together (one trundle_msgs/CanFrameArray) are sent together; logs of single can_msgs/Frame messages
    (before the bridge batched them) replay too."""

    def __init__(self, cfg: Config, speed: float | None) -> None:
        self.description = f"CAN {cfg.can.interface} channel {cfg.can.channel}"
        self.bus = open_bus(cfg.can, cfg.zenoh, namespace=cfg.robot.namespace)
        self.speed = speed
        self.send_errors = 0
        self.bus_frames = 0  # frames the bus delivered to the replay (e.g. the bridge's commands), discarded
        self._origin: tuple[float, float] | None = None  # (wall time of the pass's first frame, its recorded stamp)

    def unmatched(self) -> list[str]:
        listening = getattr(self.bus, "has_receivers", None)  # the Zenoh virtual bus knows; a real bus: no waiting
        return [] if listening is None or listening else [self.description]

    def items(self, sel: Selection) -> list[tuple[int, Callable[[Any], None], Any]]:
        out = []
        bad = 0
        for log_ns, cid, data in sel.messages:
            try:
                typename = sel.typenames[cid]
                decoded = msgs.decode(data, typename)
                frames = decoded.frames if typename == msgs.CAN_FRAME_ARRAY else [decoded]
                batch = [(msgs.to_seconds(f.header.stamp), self.message(f)) for f in frames]
            except Exception as exc:  # a damaged record is skipped, not fatal
                bad += 1
                log.debug("skipping a malformed frame at log time %d: %s", log_ns, exc)
                continue
            if batch:
                out.append((log_ns, self.send, batch))
        if bad:
            log.warning("skipped %d malformed can/rx records", bad)
        return out

    @staticmethod
    def message(frame: Any) -> can.Message:
        dlc = int(frame.dlc)
        return can.Message(
            arbitration_id=int(frame.id), is_extended_id=bool(frame.is_extended),
            is_remote_frame=bool(frame.is_rtr), is_error_frame=bool(frame.is_error), dlc=dlc,
            data=b"" if frame.is_rtr else bytes(frame.data[:dlc]), check=True,
        )

    def restart(self) -> None:
        self._origin = None

    def send(self, batch: list[tuple[float, can.Message]]) -> None:
        now = time.time()
        for stamp, message in batch:
            if self.speed is None or stamp <= 0.0:
                message.timestamp = now
            else:
                if self._origin is None:
                    self._origin = (now, stamp)
                message.timestamp = self._origin[0] + (stamp - self._origin[1]) / self.speed
        self._drain()
        try:
            send_frames(self.bus, [m for _, m in batch], timeout=0.1)
        except can.CanError as exc:
            self.send_errors += 1
            if self.send_errors == 1:
                log.error("CAN send failed (further failures only counted): %s", exc)

    def _drain(self) -> None:
        try:
            while self.bus.recv(timeout=0.0) is not None:
                self.bus_frames += 1
        except can.CanError:
            pass

    def report(self) -> str | None:
        return f"CAN: {self.send_errors} send errors, {self.bus_frames} frames received from the bus (discarded)"

    def close(self) -> None:
        self._drain()
        self.bus.shutdown()


# ---- the command -------------------------------------------------------------------------------------------------


def wait_for_subscribers(output: Any, timeout: float, stop: threading.Event) -> None:
    if timeout <= 0.0:
        return
    deadline = time.monotonic() + timeout
    missing = output.unmatched()
    while missing and time.monotonic() < deadline and not stop.wait(WAIT_POLL):
        missing = output.unmatched()
    if missing:
        log.warning("no subscriber after %.1f s on %s: replaying anyway", timeout, ", ".join(missing))


def summary_line(total: PassResult, passes: int, speed: float | None) -> str:
    factor = f"{total.log_time / total.wall_time:.2f}x" if total.wall_time > 0 and total.log_time > 0 else "n/a"
    asked = "max speed" if speed is None else f"requested {speed:g}x"
    loops = f" in {passes} passes" if passes > 1 else ""
    return (f"replayed {total.sent} messages{loops}: {total.log_time:.3f} s of log in {total.wall_time:.3f} s real "
            f"time, speed factor {factor} ({asked}), {total.late} late (> {LATE_TOLERANCE * 1e3:g} ms behind "
            "schedule)")


def bridge_is_live(session: Any, namespace: str, timeout: float = 1.0) -> bool:
    """Whether a bridge of this robot namespace announces itself (its liveliness token) on the session's endpoint."""
    replies = session.liveliness().get(alive_key(namespace, "bridge"), timeout=timeout)
    return any(reply.ok is not None for reply in replies)


def without_acted_on(sel: Selection, session: Any, cfg: Config) -> Selection:
    """`sel` less what the stack acts on (`topics.ACTED_ON`) when a bridge is live: a replay must not drive a robot."""
    acted = {topics.robot_key(cfg.robot.namespace, t) for t in topics.ACTED_ON}
    risky = acted.intersection(sel.keys())
    if not risky or not bridge_is_live(session, cfg.robot.namespace):
        return sel
    log.warning("a bridge is live on %s: not replaying %s, which the stack would act on and move the robot "
                "(--allow-commands replays them anyway)", cfg.zenoh.endpoint, ", ".join(sorted(risky)))
    return sel.without(risky)


def run(cfg: Config, args: argparse.Namespace) -> int:
    speed = None if args.max_speed else args.speed
    can_key = topics.robot_key(cfg.robot.namespace, topics.CAN_RX) if args.can else None
    stop = threading.Event()
    stop_on_signals(stop, "replay")  # from here on Ctrl-C stops cleanly, with the summary
    t_load = time.perf_counter()
    try:
        sel = read_selection(Path(args.file), args.topics, args.start, args.end, can_key)
    except LogError as exc:
        log.error("%s", exc)
        return 2
    log.info("loaded %d messages on %d topics (%.3f s of log) in %.2f s", len(sel.messages), len(sel.keys()),
             sel.span, time.perf_counter() - t_load)

    output: ZenohOutput | CanOutput
    try:
        if args.can:
            output = CanOutput(cfg, speed)
        else:
            session = open_session(cfg.zenoh, component="replay", namespace=cfg.robot.namespace)
            if not args.allow_commands:
                sel = without_acted_on(sel, session, cfg)
            if not sel.messages:
                session.close()
                log.error("nothing left to replay")
                return 2
            output = ZenohOutput(cfg, sel, session)
    except (can.CanError, zenoh.ZError) as exc:
        log.error("%s", exc)
        return 1
    log.info("replaying %s onto %s", ", ".join(sel.keys()), output.description)
    items = output.items(sel)
    total = PassResult()
    passes = 0
    progress = Progress(sel.span, enabled=not args.no_progress)
    try:
        wait_for_subscribers(output, args.wait_for_subscribers, stop)
        while not stop.is_set():
            if passes:
                progress.restart(f"replay {passes + 1}")
                output.restart()
            result = play(items, speed, stop, progress)
            passes += 1
            total.sent += result.sent
            total.late += result.late
            total.log_time += result.log_time
            total.wall_time += result.wall_time
            if not args.loop:
                break
    finally:
        progress.close()
        output.close()
    print(summary_line(total, passes, speed))
    extra = output.report()
    if extra:
        print(extra)
    return 0


def positive(text: str) -> float:
    value = float(text)
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return value


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="MCAP log to replay (trundle record / trundle run)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=positive, default=1.0, metavar="X",
                      help="time scale: 2 replays twice as fast, 0.5 at half speed (default 1)")
    pace.add_argument("--max-speed", action="store_true", help="publish as fast as possible, no waiting")
    parser.add_argument("--topics", nargs="+", metavar="GLOB",
                        help="replay only topics matching these fnmatch globs, with or without the leading slash "
                             "('robot/odom', '/sim/*', 'robot/wheels/*'); default all")
    parser.add_argument("--start", type=non_negative, metavar="T",
                        help="skip messages before T seconds from the start of the log")
    parser.add_argument("--end", type=non_negative, metavar="T",
                        help="stop at T seconds from the start of the log (messages before T)")
    parser.add_argument("--loop", action="store_true", help="replay again and again until Ctrl-C")
    parser.add_argument("--can", action="store_true",
                        help="hardware-in-the-loop replay: send the recorded frames the bridge received "
                             "(<namespace>/can/rx) onto the configured CAN bus (can.interface, can.channel; default "
                             "the Zenoh virtual bus) as the recorded motor controller, instead of publishing topics; "
                             "run a bridge and the stack against it")
    parser.add_argument("--wait-for-subscribers", type=non_negative, default=0.0, metavar="SECONDS",
                        help="before starting, wait up to SECONDS until Zenoh's matching status shows a subscriber "
                             "on every replayed key (with --can on the Zenoh bus: another node on the bus); "
                             "default 0, start at once")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--allow-commands", action="store_true",
                        help="replay what the stack acts on (wheel commands, ticks, odometry, goals, trajectories) "
                             "even when a bridge is live: by default they are left out then, so a replay cannot "
                             "drive a robot")


def checked_run(cfg: Config, args: argparse.Namespace) -> int:
    if args.can and args.topics:
        log.error("--topics does not apply to --can (it replays the recorded can/rx frames)")
        return 2
    if args.start is not None and args.end is not None and args.end <= args.start:
        log.error("empty selection: --end %g is not after --start %g", args.end, args.start)
        return 2
    return run(cfg, args)


def main(argv: list[str] | None = None) -> int:
    return run_main("replay", checked_run, argv, DESCRIPTION, add_args)
