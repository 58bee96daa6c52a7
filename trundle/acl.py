"""Zenoh access control for a router between robots and base stations: who may publish what, from the topic table.

Sessions are told apart by their certificate's CN; denied unless allowed, and a put enters the router only from the
process that owns the topic (from a base, only goals, reference paths and plans).
Details: docs/runtime.md#acl
"""

from __future__ import annotations

from typing import Any

from trundle import topics

ROBOT_PROCESSES = ("emu", "bridge", "localization", "control", "launcher")  # each its own certificate
BASE_SIDE = frozenset({"planning", "user / launcher"})
BOTH = frozenset({"every component"})

# What any authenticated session may do on the stack's keys: declare subscribers and queryables, query and reply,
# hold and watch liveliness tokens, and receive the puts the router lets in.
SHARED_MESSAGES = ["declare_subscriber", "declare_queryable", "query", "reply", "liveliness_token",
                   "declare_liveliness_subscriber", "liveliness_query"]


def side_of(topic: topics.Topic) -> frozenset[str]:
    """"robot", "base" or both: who publishes `topic`. ValueError for a publisher this table does not place, so a
    new topic cannot slip through unplaced."""
    if topic.publisher in ROBOT_PROCESSES:
        return frozenset({"robot"})
    if topic.publisher in BASE_SIDE:
        return frozenset({"base"})
    if topic.publisher in BOTH:
        return frozenset({"robot", "base"})
    raise ValueError(f"topic {topic.key}: publisher '{topic.publisher}' is on neither side; place it in trundle.acl")


def robot_identity(namespace: str, process: str) -> str:
    """The CN of the certificate of a robot's process: robot.control, r1.bridge."""
    return f"{namespace}.{process}"


def robot_keys(namespace: str, process: str) -> list[str]:
    """The keys process `process` of robot `namespace` may put: the topics it publishes and its diagnostics."""
    mine = [t for t in (*topics.ROBOT_TOPICS, *topics.SIM_TOPICS) if t.publisher == process or t.publisher in BOTH]
    return [topics.sim_key(t, namespace) if t in topics.SIM_TOPICS else topics.robot_key(namespace, t) for t in mine]


def base_keys(namespaces: list[str]) -> list[str]:
    """The keys a base station may put, for each robot it serves."""
    return [topics.robot_key(ns, t) for ns in namespaces for t in topics.ROBOT_TOPICS if "base" in side_of(t)]


def access_control(robots: list[str], bases: list[str]) -> dict[str, Any]:
    """Zenoh's `access_control` config section for a router serving `robots` (namespaces; each process of robot NS
    presents the certificate NS.<process>) and base stations `bases` (their CNs)."""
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
        for process in ROBOT_PROCESSES:
            who = robot_identity(ns, process)
            rules.append({"id": f"{who} puts", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": robot_keys(ns, process)})
            subjects.append({"id": who, "cert_common_names": [who]})
            policies.append({"rules": ["shared", "deliver", f"{who} puts"], "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
