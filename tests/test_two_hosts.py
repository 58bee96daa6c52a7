"""The robot and its base station on two hosts (network namespaces joined by a veth pair), through `trundle router`.

The robot's host runs `trundle run --role robot` (emulator, bridge, localization, control); the base's host runs the
router and `trundle run --role base` (planning, recorder, viewer, the goal). The goal is sent from the base, reached,
and recorded at the base; mid-run the link goes down for 3 s. Root only (CI is): skipped elsewhere, saying why.
"""

from __future__ import annotations

import datetime
import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from stack.core.geometry import Pose2D
from tests.support import hosts
from tests.support.logs import read_mcap
from tests.support.procs import Lines
from tools.logs.mcap_log import read_metadata, sent_and_recorded
from trundle import msgs, topics

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[1]
REASON = hosts.unavailable()
START_S = 60.0  # [s] for a launcher to have its components up (Python starts on a busy 2-core machine)
RUN_S = 120.0  # [s] for the base's run to end
LINK_DOWN_S = 3.0  # [s] the fault: the link between the hosts down this long
ROBOT_LOOP = ("emu", "bridge", "localization", "control")  # the robot's processes that publish
GOAL = Pose2D(2.5, 0.5, 0.0)  # about 10 s of driving: the link goes down mid-way

# Prints "moved" once the robot's ground truth is 5 cm from where it started and every process of the robot has sent
# 4 diagnostics since this began (the base's recorder, started before, has them too: a window to count before the
# link goes down), "still" if not within argv[2] s.
WATCH = """
import sys, threading, math, zenoh
from trundle import msgs
from trundle.transport import zenoh_config
first, diags, moved, done = [], {}, [False], threading.Event()
def check():
    if moved[0] and len(diags) == 4 and min(diags.values()) >= 4: done.set()
def on_truth(s):
    p = msgs.decode(s.payload.to_bytes(), msgs.ODOMETRY).pose.pose.position
    first or first.append((p.x, p.y))
    moved[0] = moved[0] or math.hypot(p.x - first[0][0], p.y - first[0][1]) > 0.05
    check()
def on_diag(s):
    for st in msgs.decode(s.payload.to_bytes(), msgs.DIAGNOSTIC_ARRAY).status:
        if st.name in ("emu", "bridge", "localization", "control"):
            diags[st.name] = diags.get(st.name, 0) + 1
    check()
with zenoh.open(zenoh_config([], [sys.argv[1]], mode="client")) as s:
    subs = [s.declare_subscriber("sim/robot/ground_truth", on_truth),
            s.declare_subscriber("robot/diagnostics", on_diag)]
    print("moved" if done.wait(float(sys.argv[2])) else "still", flush=True)
"""


@pytest.fixture
def net() -> Iterator[hosts.Hosts]:
    if REASON is not None:
        pytest.skip(REASON)
    h = hosts.Hosts()
    try:
        yield h
    finally:
        h.close()


def trundle(net: hosts.Hosts, host: str, *args: str) -> tuple[subprocess.Popen[str], Lines]:
    """`trundle ARGS` in `host`; its log (stderr) read by Lines, its summary (stdout) left out: summary.json has it."""
    proc = net.popen(host, [sys.executable, "-m", "trundle", *args], cwd=ROOT, text=True,
                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return proc, Lines(proc)


def log_times(path: Path, text: str) -> list[int]:
    """The times [ns, wall clock] of a component's log lines that contain `text` (the logging format's local time)."""
    out = []
    for line in path.read_text().splitlines():
        if text in line:
            stamp = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
            out.append(round(stamp.timestamp() * 1e9))
    return out


def test_goal_from_the_base_reached_on_the_robot_through_a_router_and_a_link_that_goes_down(net, tmp_path):
    base, robot = net.add("base"), net.add("robot")
    base_ip, _robot_ip, _base_dev, robot_dev = net.link(base, robot, 1)
    router_ep = f"tcp/{base_ip}:7448"
    joined = ["--set", f'zenoh.connect=["{router_ep}"]']
    router, router_log = trundle(net, base, "router", "--listen", router_ep, "--set", "router.allow_remote=true")
    router_log.wait_for(f"listening on {router_ep}", START_S)

    robot_run, robot_log = trundle(net, robot, "run", "--role", "robot", "--out-dir", str(tmp_path / "robot"),
                                   *joined)
    robot_log.wait_for("serving until stopped", START_S)
    base_run, base_log = trundle(net, base, "run", "--role", "base", "--out-dir", str(tmp_path / "base"),
                                 "--goal", f"{GOAL.x},{GOAL.y},{GOAL.theta}", *joined)
    base_log.wait_for("goal sent", START_S)
    watch = net.popen(base, [sys.executable, "-c", WATCH, router_ep, "30"], cwd=ROOT, text=True,
                      stdout=subprocess.PIPE)
    assert watch.communicate(timeout=60)[0].strip() == "moved"
    net.set_link(robot, robot_dev, up=False)
    down_ns = time.time_ns()
    time.sleep(LINK_DOWN_S)  # the fault itself: the link stays down this long
    net.set_link(robot, robot_dev, up=True)
    up_ns = time.time_ns()

    base_run.wait(timeout=RUN_S)
    assert base_run.returncode == 0, base_log.text()[-8000:]
    robot_run.send_signal(signal.SIGINT)
    robot_run.wait(timeout=30)
    assert robot_run.returncode == 0, robot_log.text()[-8000:]
    router.send_signal(signal.SIGTERM)
    router.wait(timeout=10)

    # the robot's loop never waited on the link: no axis stalled, and while the link was down control never found
    # its odometry late (a host that stalls its processes may make it so at other times: that is control's guard
    # doing its job, and not the link's doing)
    robot_dir = next((tmp_path / "robot").iterdir())
    robot_summary = json.loads((robot_dir / "summary.json").read_text())
    assert robot_summary["served"] and robot_summary["stalls"] == {}, robot_summary
    late = [t for t in log_times(robot_dir / "logs" / "control.log", "stale") if down_ns <= t <= up_ns + 500_000_000]
    assert late == [], (late, down_ns, up_ns)

    run_dir = next((tmp_path / "base").iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["reached"] and summary["goal_position_error_m"] < 0.02, summary
    recorded = read_mcap(run_dir / "run.mcap")
    # every robot topic crossed to the base's log (a goal run sends no reference path and tracks no reference)
    expected = {f"/robot/{t.key}" for t in topics.ROBOT_TOPICS} | {f"/sim/robot/{t.key}" for t in topics.SIM_TOPICS}
    expected -= {f"/robot/{topics.REFERENCE_PATH.key}", f"/robot/{topics.REFERENCE.key}"}
    assert not expected - set(recorded), sorted(expected - set(recorded))

    # before the link went down nothing was lost: what the log holds between two diagnostics of a robot process is
    # what that process says it sent in between (give or take a message put while its counts were read)
    counts = sent_and_recorded(run_dir / "run.mcap", "robot/diagnostics", ROBOT_LOOP, until_ns=down_ns - 500_000_000)
    # each of the four processes had at least three diagnostics in that window, so its topics are there
    assert {"robot/wheels/ticks", "robot/odom", "robot/wheels/cmd", "sim/robot/ground_truth"} <= set(counts), counts
    for channel, (sent, logged) in counts.items():
        assert abs(logged - sent) <= 2, (channel, sent, logged)
    assert len(counts) >= 10, counts  # wheels state, ticks, status, can rx/tx, odom, cmd, cmd_vel, status, truth

    # the recorder says what the link cost, per topic; and it rejoined: the streams go on after the link is back
    gaps = {k: json.loads(v) for k, v in read_metadata(run_dir / "run.mcap").get("gaps", {}).items()}
    odom_gap = gaps.get("robot/odom")
    assert odom_gap is not None and LINK_DOWN_S - 0.5 < odom_gap["longest_s"] < LINK_DOWN_S + 8, gaps
    assert "gap on robot/odom" in (run_dir / "logs" / "record.log").read_text()
    after = [m.log_time for m, _ in recorded["/robot/odom"] if m.log_time > up_ns]
    assert len(after) > 100, len(after)
    # and meanwhile the robot drove on by itself, on the goal it had: ground truth stamped across the outage
    truth = [(msgs.to_nanoseconds(d.header.stamp), d.pose.pose.position)
             for _, d in recorded["/sim/robot/ground_truth"]]
    before_down = [p for t, p in truth if t < down_ns][-1]
    after_up = next(p for t, p in truth if t > up_ns)
    assert math.hypot(after_up.x - before_down.x, after_up.y - before_down.y) > 0.1, (before_down, after_up)


# Run in robot r2's host as r2's bridge is (a peer on its loopback that joins the router with the bridge's certificate):
# counts the puts on r2/wheels/cmd asking 7.77 rad/s (the other robot's) and the markers that robot r1 puts after
# each; prints both once 20 markers came (or 30 s).
CROSS_WATCH = """
import json, sys, threading, zenoh
from trundle import msgs
from trundle.transport import zenoh_config
seen, done = {"cross": 0, "markers": 0}, threading.Event()
def on_cmd(s):
    v = msgs.decode(s.payload.to_bytes(), msgs.JOINT_STATE).velocity
    seen["cross"] += int(len(v) > 0 and abs(v[0] - 7.77) < 1e-9)
def on_marker(s):
    if s.payload.to_bytes() != b"marker": return  # r1's own diagnostics, on the same key
    seen["markers"] += 1
    if seen["markers"] >= 20: done.set()
with zenoh.open(zenoh_config(["tcp/127.0.0.1:0"], sys.argv[1:3], tls=(sys.argv[3], "r2.bridge"))) as s:
    subs = [s.declare_subscriber("r2/wheels/cmd", on_cmd), s.declare_subscriber("r1/diagnostics", on_marker)]
    print("ready", flush=True)
    done.wait(30.0)
    print(json.dumps(seen), flush=True)
"""

# Run in robot r1's host with r1's control's certificate, through the router: wheel commands for r2, each followed by a
# marker on a key of r1's own, which the router lets through (its diagnostics), until killed.
CROSS_PUSH = """
import sys, time, zenoh
from trundle import msgs
from trundle.transport import zenoh_config
with zenoh.open(zenoh_config([], [sys.argv[1]], mode="client", tls=(sys.argv[2], "r1.control"))) as s:
    cmd = msgs.encode(msgs.joint_state(time.time(), ["l", "r"], velocity=[7.77, 7.77]), msgs.JOINT_STATE)
    while True:
        s.put("r2/wheels/cmd", cmd)
        s.put("r1/diagnostics", b"marker")
        time.sleep(0.05)
"""


def test_two_robots_behind_one_router_each_reach_their_goal_and_neither_can_command_the_other(net, tmp_path):
    from tools.runtime import certs

    base, r1, r2 = net.add("base"), net.add("r1"), net.add("r2")
    ip1, _, _, _ = net.link(base, r1, 2)
    ip2, _, _, _ = net.link(base, r2, 3)
    d = tmp_path / "certs"
    certs.write_certs(d, ["router", "base", *certs.robot_roles(["r1", "r2"])], [ip1, ip2])
    tls = lambda ip: f"tls/{ip}:7448"  # noqa: E731
    _router, router_log = trundle(net, base, "router", "--listen", tls(ip1), "--listen", tls(ip2), "--set",
                                 "router.allow_remote=true", "--set", f'router.certs="{d}"', "--set",
                                 'router.robots=["r1", "r2"]')
    router_log.wait_for("access control on", START_S)

    def joined(ns: str, ip: str) -> list[str]:  # the profiles name the certificates (r1.control, ..., base)
        return ["--set", f"robot.namespace={ns}", "--set", f'zenoh.connect=["{tls(ip)}"]', "--set",
                f'zenoh.certs="{d}"']

    robots = []
    for host, ns, ip in ((r1, "r1", ip1), (r2, "r2", ip2)):
        proc, lines = trundle(net, host, "run", "--role", "robot", "--out-dir", str(tmp_path / ns), *joined(ns, ip))
        robots.append((proc, lines))
    for _proc, lines in robots:
        lines.wait_for("serving until stopped", START_S)
    goals = {"r1": Pose2D(0.8, 0.3, 0.0), "r2": Pose2D(-0.6, -0.4, 0.0)}
    bases = {ns: trundle(net, base, "run", "--role", "base", "--viewer", "off", "--out-dir", str(tmp_path / f"b{ns}"),
                         "--goal", f"{g.x},{g.y},{g.theta}", *joined(ns, ip))
             for (ns, g), ip in zip(goals.items(), (ip1, ip2), strict=True)}

    watch = net.popen(r2, [sys.executable, "-c", CROSS_WATCH, "tcp/127.0.0.1:7447", tls(ip2), str(d)], cwd=ROOT,
                      text=True, stdout=subprocess.PIPE)
    assert watch.stdout is not None and watch.stdout.readline().strip() == "ready"
    pusher = net.popen(r1, [sys.executable, "-c", CROSS_PUSH, tls(ip1), str(d)], cwd=ROOT)
    seen = json.loads(watch.communicate(timeout=60)[0].strip().splitlines()[-1])
    pusher.kill()
    assert seen["markers"] >= 20 and seen["cross"] == 0, seen  # r1's puts reached r2's host, its commands did not

    for ns, (proc, lines) in bases.items():
        proc.wait(timeout=RUN_S)
        assert proc.returncode == 0, ns + lines.text()[-8000:]
        summary = json.loads(next((tmp_path / f"b{ns}").glob("*/summary.json")).read_text())
        assert summary["reached"] and summary["goal_position_error_m"] < 0.02, (ns, summary)
        final = Pose2D(*summary["final_ground_truth"])
        assert final.distance_to(goals[ns]) < 0.02  # each its own goal, from its own ground truth
    for proc, lines in robots:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        assert proc.returncode == 0, lines.text()[-4000:]
