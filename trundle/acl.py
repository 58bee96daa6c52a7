"""Zenoh access control for a router between robots and base stations: who may publish what, from the topic table.

Sessions are told apart by their certificate's CN (mutual TLS, `trundle certs`): a robot's is its namespace, a base
station's is listed in router.bases. Denied unless allowed. Every authenticated session may subscribe, query, reply
and hold liveliness tokens on the stack's keys; but a put enters the router only from the side that owns the topic
(`trundle.topics`, its publisher): a robot publishes its own sensing, odometry, wheel commands, diagnostics and
ground truth, a base only goals, reference paths and plans (and its own diagnostics). So no base and no other robot
can command a robot's wheels, and nothing from the far side is ever acted on but a goal or a plan. The virtual CAN
bus (vcan/**) is a robot's own wire and never crosses. The granularity is the host: a robot's processes share its
certificate, as they share its disk, and their links to each other stay on its loopback, never through the router.
"""

from __future__ import annotations

from typing import Any

from trundle import topics

ROBOT_SIDE = frozenset({"firmware_emu", "bridge", "localization", "control"})
BASE_SIDE = frozenset({"planning", "user / launcher"})
BOTH = frozenset({"every component"})

# What any authenticated session may do on the stack's keys: declare subscribers and queryables, query and reply,
# hold and watch liveliness tokens, and receive the puts the router lets in.
SHARED_MESSAGES = ["declare_subscriber", "declare_queryable", "query", "reply", "liveliness_token",
                   "declare_liveliness_subscriber", "liveliness_query"]


def side_of(topic: topics.Topic) -> frozenset[str]:
    """"robot", "base" or both: who publishes `topic`. ValueError for a publisher this table does not place, so a
    new topic cannot slip through unplaced."""
    if topic.publisher in ROBOT_SIDE:
        return frozenset({"robot"})
    if topic.publisher in BASE_SIDE:
        return frozenset({"base"})
    if topic.publisher in BOTH:
        return frozenset({"robot", "base"})
    raise ValueError(f"topic {topic.key}: publisher '{topic.publisher}' is on neither side; place it in trundle.acl")


def robot_keys(namespace: str) -> list[str]:
    """The keys robot `namespace` may put: its own topics and its ground truth."""
    own = [topics.robot_key(namespace, t) for t in topics.ROBOT_TOPICS if "robot" in side_of(t)]
    return own + [topics.sim_key(t, namespace) for t in topics.SIM_TOPICS]


def base_keys(namespaces: list[str]) -> list[str]:
    """The keys a base station may put, for each robot it serves."""
    return [topics.robot_key(ns, t) for ns in namespaces for t in topics.ROBOT_TOPICS if "base" in side_of(t)]


def access_control(robots: list[str], bases: list[str]) -> dict[str, Any]:
    """Zenoh's `access_control` config section for a router serving `robots` (namespaces, each its certificate's CN)
    and base stations `bases` (their CNs)."""
    rules: list[dict[str, Any]] = [
        {"id": "shared", "messages": SHARED_MESSAGES, "flows": ["ingress", "egress"], "permission": "allow",
         "key_exprs": ["**"]},
        # a put that got in may go out to every subscriber: the decision is taken once, where it enters
        {"id": "deliver", "messages": ["put"], "flows": ["egress"], "permission": "allow", "key_exprs": ["**"]},
        {"id": "base puts", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": base_keys(robots)},
    ]
    subjects: list[dict[str, Any]] = [{"id": "base", "cert_common_names": list(bases)}]
    policies: list[dict[str, Any]] = [{"rules": ["shared", "deliver", "base puts"], "subjects": ["base"]}]
    for ns in robots:
        rules.append({"id": f"robot {ns} puts", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                      "key_exprs": robot_keys(ns)})
        subjects.append({"id": f"robot {ns}", "cert_common_names": [ns]})
        policies.append({"rules": ["shared", "deliver", f"robot {ns} puts"], "subjects": [f"robot {ns}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
