"""Log replay and log decoding speed, on a synthetic log with the message mix of a default 13 s run.

`trundle replay --max-speed` through real Zenoh (target >= 50x the log's pace), and read + CDR decode against raw
reading of the same file (target >= 50 % of the raw rate, on the column reader).
Details: docs/benchmarks.md#bench_replay
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from bench.stack import free_port
from trundle import msgs, topics
from trundle.config import ZenohConfig
from trundle.transport import open_session

DURATION = 13.0  # [s] of log
T0 = 1_700_000_000.0  # epoch of the synthetic run [s]
REPLAY_TARGET = 50.0  # speed factor
DECODE_TARGET = 0.5  # decode rate / raw read rate
PATH_POSES = 201
NS = "robot"

# Messages per topic in a default 13 s run (`trundle run`, recorded; the goal and path are kept alive at 1 Hz).
MIX: list[tuple[topics.Topic, bool, int]] = [
    (topics.CAN_RX, False, 4145), (topics.CAN_TX, False, 1952), (topics.ODOM, False, 954),
    (topics.GROUND_TRUTH, True, 1004), (topics.WHEEL_TICKS, False, 986), (topics.WHEEL_STATE, False, 1000),
    (topics.CMD_VEL, False, 650), (topics.WHEEL_CMD, False, 650), (topics.CONTROL_STATUS, False, 650),
    (topics.REFERENCE, False, 650), (topics.PLANNED_GOAL, False, 13), (topics.PLAN, False, 13),
    (topics.MOTOR_STATUS, False, 260), (topics.DIAGNOSTICS, False, 90),
]


def _message(topic: topics.Topic, i: int, t: float):
    """A realistic message of `topic`, the i-th of its stream, stamped t."""
    x, y, th = 0.1 * t, 0.05 * t, 0.1 * t
    if topic in (topics.CAN_RX, topics.CAN_TX):
        return msgs.can_frame(t, (i % 2) << 5 | (0x09 if i % 3 else 0x01), bytes((i + k) % 256 for k in range(8)))
    if topic in (topics.ODOM, topics.GROUND_TRUTH, topics.REFERENCE):
        return msgs.odometry(t, "odom", "base_link", x, y, th, 0.3, 0.1)
    if topic == topics.WHEEL_TICKS:
        return msgs.wheel_ticks(t, list(topics.WHEEL_JOINTS), [i * 40, i * 41], [i * 40 % 8192, i * 41 % 8192],
                                [81920.0, 81920.0])
    if topic in (topics.WHEEL_STATE, topics.WHEEL_CMD):
        return msgs.joint_state(t, list(topics.WHEEL_JOINTS), position=[0.1 * i, 0.11 * i], velocity=[6.0, 6.2])
    if topic == topics.CMD_VEL:
        return msgs.twist_stamped(t, "base_link", 0.3, 0.1)
    if topic == topics.PLANNED_GOAL:
        return msgs.pose_stamped(t, "odom", 2.0, 1.0, math.pi / 2)
    if topic == topics.PLAN:
        poses = [(2.0 * k / (PATH_POSES - 1), math.sin(k / 40), k / 100) for k in range(PATH_POSES)]
        return msgs.path(t, "odom", poses, [0.05 * k for k in range(PATH_POSES)])
    if topic == topics.CONTROL_STATUS:
        return msgs.diagnostic_array(t, [(msgs.OK, "control", "tracking", "posture",
                                          {"e_x": 0.01, "e_y": -0.02, "e_theta": 0.003, "scale": 1.0,
                                           "state": "tracking", "v": 0.3})])
    if topic == topics.MOTOR_STATUS:
        return msgs.diagnostic_array(t, [(msgs.OK, topics.WHEEL_JOINTS[i % 2], "CLOSED_LOOP_CONTROL, no error",
                                          f"odrive node {i % 2}",
                                          {"axis_state": 8, "axis_error": "0x00000000", "motor_error_flag": 0,
                                           "encoder_error_flag": 0, "controller_error_flag": 0})])
    if topic == topics.DIAGNOSTICS:
        return msgs.diagnostic_array(t, [(msgs.OK, "bridge", "running", "bridge",
                                          {"loops": 100 * i, "overruns": 0, "missed_deadlines": 0, "rx_frames": 400 * i,
                                           "tx_frames": 200 * i, "left_state": 8, "right_state": 8})])
    raise ValueError(topic)


def synthesize(path: Path, duration: float = DURATION) -> int:
    """Write the log; returns its message count. Each topic is spread evenly over `duration`, in log time order."""
    from tools.logs.mcap_log import McapSink

    events = []
    for topic, sim, count in MIX:
        key = topics.sim_key(topic, NS) if sim else topics.robot_key(NS, topic)
        offset = (zlib.crc32(topic.key.encode()) % 1000) * 1e-6  # topics do not all tick at the same instant
        for i in range(count):
            t = T0 + offset + i * duration / count
            events.append((t, key, topic, i))
    events.sort(key=lambda e: e[0])
    sink = McapSink(path, {"trundle": {"synthetic": "bench_replay"}})
    for t, key, topic, i in events:
        payload = msgs.encode(_message(topic, i, t), topic.type)
        ns = round(t * 1e9)
        sink.write(key, topic.type, payload, ns + 300_000, ns)
    sink.close()
    return len(events)


def bench_replay(path: Path, count: int) -> tuple[float, int, str]:
    """(speed factor, messages received, replay's own summary line)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohConfig(endpoint=endpoint))  # listens: the replay process connects to it
    times: list[float] = []
    done = threading.Event()
    clock = time.perf_counter

    def on_sample(_sample) -> None:  # one subscriber, so one callback thread: a plain append is safe
        times.append(clock())
        if len(times) >= count:
            done.set()

    subs = [session.declare_subscriber("**", on_sample)]
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "trundle", "replay", str(path), "--max-speed", "--zenoh", endpoint,
             "--wait-for-subscribers", "20", "--no-progress", "--log-level", "WARNING"],
            capture_output=True, text=True, timeout=120,
        )
        done.wait(10.0)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
    if proc.returncode != 0:
        raise RuntimeError(f"replay failed ({proc.returncode}): {proc.stderr.strip()}")
    got = list(times)
    summary = next((line for line in proc.stdout.splitlines() if line.startswith("replayed")), proc.stdout.strip())
    span = got[-1] - got[0] if len(got) > 1 else math.inf
    return DURATION / span, len(got), summary


def best_rate(fn, repeats: int = 3) -> tuple[float, int]:
    """(best messages per second, messages per pass) of fn(), which returns its message count."""
    best, n = 0.0, 0
    for _ in range(repeats):
        t = time.perf_counter()
        n = fn()
        best = max(best, n / (time.perf_counter() - t))
    return best, n


def bench_decode(path: Path) -> tuple[float, float, float, float]:
    """(raw read, column reader, message reader, mcap_ros2 decode) rates in messages per second."""
    from tools.logs.log_columns import read_columns
    from tools.logs.mcap_log import iter_decoded

    keys = [topics.sim_key(t, NS) if sim else topics.robot_key(NS, t) for t, sim, _n in MIX]

    def raw() -> int:
        with open(path, "rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages())

    def mcap_ros2() -> int:
        with open(path, "rb") as f:
            return sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())

    def columns() -> int:
        return sum(len(channel) for channel in read_columns(path, keys).values())

    def messages() -> int:
        return sum(1 for _ in iter_decoded(path, keys))

    total = sum(count for _t, _s, count in MIX)
    raw_rate, _ = best_rate(raw)
    rates = []
    for reader in (columns, messages):
        rate, n = best_rate(reader)
        if n != total:
            raise RuntimeError(f"{reader.__name__} reader decoded {n} of the {total} messages in the log")
        rates.append(rate)
    ros2_rate, _ = best_rate(mcap_ros2)
    return raw_rate, rates[0], rates[1], ros2_rate


def decode_shares(path: Path) -> dict[str, float]:
    """Share of rosbags' decode time per type (decoders warmed up first)."""
    store = msgs.typestore()
    with open(path, "rb") as f:
        records = [(schema.name, message.data) for schema, _channel, message in make_reader(f).iter_messages()]
    for name in {name for name, _ in records}:
        store.deserialize_cdr(next(d for n, d in records if n == name), name)
    cost: dict[str, float] = {}
    for name, data in records:
        t = time.perf_counter()
        store.deserialize_cdr(data, name)
        cost[name] = cost.get(name, 0.0) + time.perf_counter() - t
    total = sum(cost.values())
    return {name: c / total for name, c in sorted(cost.items(), key=lambda kv: -kv[1])}


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        count = synthesize(path)
        size = path.stat().st_size
        print(f"replay log: {count} messages on {len(MIX)} topics over {DURATION:.0f} s, {size / 1e6:.1f} MB "
              "(the message mix of a default run)")
        factor, received, summary = bench_replay(path, count)
        replay_ok = factor >= REPLAY_TARGET and received == count
        print(f"replay baseline: the log's real time, {DURATION:.1f} s (speed factor 1)")
        print(f"replay --max-speed (own process) through Zenoh to a subscriber here: {DURATION / factor:.3f} s, "
              f"{received}/{count} messages received, speed factor {factor:.0f}x (ratio to baseline "
              f"{1 / factor:.4f})  target >= {REPLAY_TARGET:.0f}x: {'PASS' if replay_ok else 'FAIL'}")
        print(f"replay's own report: {summary}")
        raw, columns, messages, ros2 = bench_decode(path)
        decode_ok = columns / raw >= DECODE_TARGET
        print(f"decode baseline: raw mcap read (iter_messages, no decoding)   {raw:9.0f} msg/s")
        print(f"decode trundle column reader (tools.logs.log_columns.read_columns) {columns:9.0f} msg/s  "
              f"ratio to baseline {columns / raw:.2f}  "
              f"target >= {DECODE_TARGET:.2f}: {'PASS' if decode_ok else 'FAIL'}")
        print(f"decode trundle message reader (tools.logs.mcap_log.iter_decoded)   {messages:9.0f} msg/s  "
              f"ratio to baseline {messages / raw:.2f}  (for comparison)")
        print(f"decode mcap_ros2 (DecoderFactory, iter_decoded_messages)      {ros2:9.0f} msg/s  ratio to baseline "
              f"{ros2 / raw:.2f}  (for comparison)")
        shares = decode_shares(path)
        paths = sum(n for topic, _sim, n in MIX if topic.type == msgs.PATH)
        print(f"decode: {msgs.PATH} ({paths} of the {count} messages, {PATH_POSES} poses each) takes "
              f"{shares.get(msgs.PATH, 0.0):.0%} of rosbags' decode time; heaviest types: "
              + ", ".join(f"{name.rsplit('/', 1)[-1]} {share:.0%}" for name, share in list(shares.items())[:4]))
    return 0 if replay_ok and decode_ok else 1


if __name__ == "__main__":
    sys.exit(main())
