"""Access control at the router (trundle.acl): who may publish what, as generated from the topic table, and as a
real router with mutual TLS enforces it on sessions told apart by their certificates."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from tests.support.procs import free_port
from tools.runtime import certs
from tools.runtime.router import router_config
from trundle import acl, topics
from trundle.config import ConfigError, RouterConfig, load_config
from trundle.transport import zenoh_config

WAIT_S = 10.0  # [s] for subscriptions to propagate through the router


def test_every_topic_has_an_owner_and_commands_belong_to_control_goals_to_the_base():
    for topic in (*topics.ROBOT_TOPICS, *topics.SIM_TOPICS):
        assert acl.side_of(topic)  # a topic no side publishes could not cross at all
    keys = {p: set(acl.robot_keys("r1", p)) for p in acl.ROBOT_PROCESSES}
    base = set(acl.base_keys(["r1", "r2"]))
    assert "r1/wheels/cmd" in keys["control"] and not [p for p in keys if p != "control" and "r1/wheels/cmd" in keys[p]]
    assert {"r1/wheels/state", "r1/wheels/ticks"} <= keys["bridge"]
    assert not [p for p in keys if p != "bridge" and keys[p] & {"r1/wheels/state", "r1/wheels/ticks"}]
    assert "r1/odom" in keys["localization"] and keys["emu"] == {"sim/r1/ground_truth", "r1/diagnostics"}
    assert keys["launcher"] == {"r1/diagnostics"}  # the robot's launcher publishes nothing else
    robot = set().union(*keys.values())
    assert {"r1/goal_pose", "r1/reference_path", "r1/planning/goal", "r1/planning/trajectory",
            "r2/goal_pose"} <= base
    assert not {k for k in base if "wheels" in k or "odom" in k}  # no base puts what moves wheels or says where
    assert not {k for k in robot if "goal" in k or "reference_path" in k or "planning" in k}
    assert not [k for k in robot | base if k.startswith("vcan")]  # a robot's CAN wire never crosses
    assert not [k for k in robot if not k.startswith(("r1/", "sim/r1/"))]  # a robot publishes its own keys only
    section = acl.access_control(["r1", "r2"], ["base"])
    assert section["enabled"] and section["default_permission"] == "deny"
    cns = {s["id"]: s["cert_common_names"] for s in section["subjects"]}
    assert cns["base"] == ["base"] and cns["r2.control"] == ["r2.control"] and len(cns) == 1 + 2 * 5


def test_the_router_config_needs_certificates_a_tls_endpoint_and_distinct_names(tmp_path):
    with pytest.raises(ConfigError, match="no tls/ endpoint"):
        load_config(overrides=[f'router.certs="{tmp_path}"'])
    with pytest.raises(ConfigError, match="distinct"):
        load_config(overrides=[f'router.certs="{tmp_path}"', 'router.listen=["tls/127.0.0.1:7448"]',
                               'router.robots=["base"]'])
    with pytest.raises(ConfigError, match=r"set zenoh\.certs"):  # a TLS link with no certificate to present
        load_config(overrides=['zenoh.connect=["tls/127.0.0.1:7448"]'])
    with pytest.raises(ConfigError, match=r"set zenoh\.connect"):  # a client with no router to join
        load_config(overrides=['zenoh.mode="client"'])
    cfg = load_config(overrides=['zenoh.connect=["tls/127.0.0.1:7448"]', f'zenoh.certs="{tmp_path}"',
                                 'zenoh.identity="robot"'])
    with pytest.raises(ConfigError, match="trundle certs"):  # loaded (a log may name another machine's files),
        zenoh_config([], cfg.zenoh.connect, tls=(cfg.zenoh.certs, cfg.zenoh.identity))  # refused when used


@pytest.fixture(scope="module")
def secured(tmp_path_factory) -> Iterator[tuple[str, Path]]:
    """A router with mutual TLS and access control for robots "robot" and "r2", in this process."""
    d = tmp_path_factory.mktemp("certs")
    certs.write_certs(d, ["router", "base", *certs.robot_roles(["robot", "r2"])], [])
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config([endpoint], [], RouterConfig(listen=[endpoint], certs=str(d),
                                                                   robots=["robot", "r2"])))
    try:
        yield endpoint, d
    finally:
        router.close()


def session(endpoint: str, d: Path, identity: str, mode: str = "client") -> zenoh.Session:
    return zenoh.open(zenoh_config([] if mode == "client" else ["tcp/127.0.0.1:0"], [endpoint], mode=mode,
                                   tls=(str(d), identity)))


ROUNDS = 10  # puts on the key, each followed by a marker, that must all have been handled before the verdict
# Puts sent in the first milliseconds after a publisher matches can be lost (with or without access control:
# 5 bursts of 40 lost their key's puts while the marker's came, on a plain router; none when spaced 20 ms).
ROUND_S = 0.02


def delivered(sender: zenoh.Session, receiver: zenoh.Session, key: str, marker: str) -> bool:
    """Whether `sender`'s puts on `key` reach `receiver`. Once the sender knows of the receiver's subscriptions
    (its publishers match), it puts on `key`, then on `marker`, a key it may publish, ROUNDS times: the router
    handles a link's messages in order, so once every marker has arrived, puts on `key` let through would have too."""
    got: list[str] = []
    markers = threading.Semaphore(0)

    def on_sample(sample: zenoh.Sample) -> None:
        got.append(str(sample.key_expr))
        if str(sample.key_expr) == marker:
            markers.release()

    subs = [receiver.declare_subscriber(k, on_sample) for k in (key, marker)]
    pubs = [sender.declare_publisher(k) for k in (key, marker)]
    try:
        deadline = time.monotonic() + WAIT_S
        while not all(p.matching_status.matching for p in pubs):
            assert time.monotonic() < deadline, f"the sender never learnt of the subscriptions to {key}, {marker}"
            time.sleep(0.02)  # polling what the router has told the sender
        for _ in range(ROUNDS):
            sender.put(key, b"probe")
            sender.put(marker, b"marker")
            time.sleep(ROUND_S)  # spacing the rounds past that start, not waiting for anything
        for _ in range(ROUNDS):
            assert markers.acquire(timeout=WAIT_S), f"not every put on {marker} reached the receiver"
        return key in got
    finally:
        for handle in (*subs, *pubs):
            handle.undeclare()


def test_only_control_may_command_the_wheels_and_only_the_base_send_goals(secured):
    endpoint, d = secured
    control, bridge = session(endpoint, d, "robot.control"), session(endpoint, d, "robot.bridge")
    base, other = session(endpoint, d, "base"), session(endpoint, d, "r2.control")
    listener = session(endpoint, d, "base")
    try:
        assert not delivered(base, control, "robot/wheels/cmd", marker="robot/goal_pose")  # refused where it enters
        assert not delivered(base, control, "robot/odom", marker="robot/goal_pose")  # nor may it fake the measurement
        assert not delivered(base, control, "vcan/robot/vcan0/x", marker="robot/goal_pose")  # nor reach the CAN wire
        assert not delivered(other, bridge, "robot/wheels/cmd", marker="r2/cmd_vel")  # another robot's control
        assert not delivered(bridge, listener, "robot/wheels/cmd", marker="robot/wheels/state")  # another process
        assert not delivered(control, listener, "robot/goal_pose", marker="robot/cmd_vel")  # a robot sets no goals
        # what each owns goes through, and everyone authenticated may listen
        assert delivered(control, listener, "robot/wheels/cmd", marker="robot/cmd_vel")
        assert delivered(bridge, listener, "robot/wheels/ticks", marker="robot/wheels/state")
        assert delivered(base, control, "robot/reference_path", marker="robot/goal_pose")
        assert delivered(other, listener, "r2/wheels/cmd", marker="r2/cmd_vel")
    finally:
        for s in (control, bridge, base, other, listener):
            s.close()


def test_a_session_with_no_certificate_or_another_ca_cannot_join(secured, tmp_path):
    endpoint, _d = secured
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config([], [endpoint], mode="client"))
    certs.write_certs(tmp_path, ["base"], [])  # a CA of its own: the router does not know it
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config([], [endpoint], mode="client", tls=(str(tmp_path), "base")))
