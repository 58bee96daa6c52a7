"""`trundle router`: the Zenoh router that joins hosts, e.g. the robot's on-board computer and its base station.

The real Zenoh router (a router-mode eclipse-zenoh session) in a process of its own, carrying no data of its own;
with `router.certs` it takes only sessions its CA signed and enforces the access control of `trundle.acl`.
Details: docs/tools.md#router
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading

import zenoh

from trundle import acl
from trundle.component import run_main, stop_on_signals
from trundle.config import Config, ConfigError, RouterConfig
from trundle.transport import zenoh_config

DESCRIPTION = """\
The Zenoh router that joins hosts, e.g. the robot's on-board computer and its base station.

It is the real Zenoh router, a router-mode session of eclipse-zenoh, in a process of its own: it routes between
the sessions that connect to it and carries no data of its own. It listens on router.listen (loopback by default;
an address other machines reach needs router.allow_remote = true), connects to the routers of router.connect,
and never scouts by multicast. Start it on either host, or on a machine between them. It logs the sessions it has a
transport with (routers, peers, clients) whenever they change.

With router.certs (a folder `trundle certs` wrote) its tls/ endpoints take only sessions whose certificate its CA
signed, and access control is on (`trundle.acl`): each process of a robot (CN <namespace>.<process>, the namespaces
in router.robots) may publish only the topics it owns, a base (CN in router.bases) only goals, reference paths
and plans, and the rest is denied.
Details: docs/tools.md#router
"""

log = logging.getLogger("router")

LOOK_S = 1.0  # [s] between looks at the routers and peers linked to this one


def router_config(listen: list[str], connect: list[str], secure: RouterConfig | None = None) -> zenoh.Config:
    """A router-mode session's config: the stack's own (no multicast scouting, its link queues), listening and
    connecting where configured; with `secure` (a RouterConfig whose certs are set) mutual TLS and access control."""
    if secure is None or not secure.certs:
        return zenoh_config(list(listen), list(connect), mode="router")
    conf = zenoh_config(list(listen), list(connect), mode="router", tls=(secure.certs, secure.identity))
    conf.insert_json5("access_control", json.dumps(acl.access_control(secure.robots, secure.bases)))
    return conf


def linked(session: zenoh.Session) -> list[str]:
    """The sessions this one has a transport with, as "kind zid" (router, peer or client), sorted."""
    return sorted(f"{str(t.whatami).rsplit('.', 1)[-1].lower()} {t.zid}" for t in session.info.transports())


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="listen here instead of router.listen (repeatable), e.g. tcp/127.0.0.1:7448")


def run(cfg: Config, args: argparse.Namespace) -> int:
    listen = cfg.router.listen
    stop = threading.Event()
    stop_on_signals(stop, "router")
    try:
        session = zenoh.open(router_config(listen, cfg.router.connect, cfg.router))
    except ConfigError as exc:  # certificates named but not there
        log.error("%s", exc)
        return 2
    except zenoh.ZError as exc:
        log.error("cannot listen on %s: %s; is another router there? Set router.listen (or --listen)",
                  ", ".join(listen), exc)
        return 1
    try:
        log.info("router %s listening on %s%s", session.info.zid(), ", ".join(listen),
                 f", connecting to {', '.join(cfg.router.connect)}" if cfg.router.connect else "")
        if cfg.router.certs:
            log.info("mutual TLS as %s (CA of %s); access control on: robots %s, bases %s, the rest denied",
                     cfg.router.identity, cfg.router.certs, ", ".join(cfg.router.robots), ", ".join(cfg.router.bases))
        seen: list[str] = []
        while not stop.wait(LOOK_S):
            now = linked(session)
            if now != seen:
                log.info("serving %d session(s): %s", len(now), ", ".join(now) or "none")
                seen = now
    finally:
        session.close()
    log.info("router stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    # --listen is router.listen: applied with the --set overrides, so that it is validated with the rest of the config
    # (an endpoint off loopback, TLS with router.certs)
    pre = argparse.ArgumentParser(add_help=False)
    add_args(pre)
    known, rest = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    if known.listen:
        rest += ["--set", f"router.listen={json.dumps(known.listen)}"]
    return run_main("router", run, rest, DESCRIPTION, extra_args=add_args)
