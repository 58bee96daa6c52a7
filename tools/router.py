"""`trundle router`: the Zenoh router that joins hosts, e.g. the robot's on-board computer and its base station.

It is the real Zenoh router, a router-mode session of eclipse-zenoh, in a process of its own: it routes between
the sessions that connect to it and carries no data of its own. It listens on `router.listen` (loopback by default;
an address other machines reach needs `router.allow_remote = true`), connects to the routers of `router.connect`,
and never scouts by multicast. Start it on either host, or on a machine between them. It logs the sessions it has a
transport with (routers, peers, clients) whenever they change.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import threading

import zenoh

from trundle.component import run_main, stop_on_signals
from trundle.config import Config, ConfigError, validate
from trundle.transport import zenoh_config

log = logging.getLogger("router")

LOOK_S = 1.0  # [s] between looks at the routers and peers linked to this one


def router_config(listen: list[str], connect: list[str]) -> zenoh.Config:
    """A router-mode session's config: the stack's own (no multicast scouting, its link queues), listening and
    connecting where configured."""
    return zenoh_config(list(listen), list(connect), mode="router")


def linked(session: zenoh.Session) -> list[str]:
    """The sessions this one has a transport with, as "kind zid" (router, peer or client), sorted."""
    return sorted(f"{str(t.whatami).rsplit('.', 1)[-1].lower()} {t.zid}" for t in session.info.transports())


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="listen here instead of router.listen (repeatable), e.g. tcp/127.0.0.1:7448")


def run(cfg: Config, args: argparse.Namespace) -> int:
    if args.listen:  # held to the same rules as router.listen in the config
        cfg = dataclasses.replace(cfg, router=dataclasses.replace(cfg.router, listen=args.listen))
        try:
            validate(cfg)
        except ConfigError as exc:
            log.error("--listen: %s", exc)
            return 2
    listen = cfg.router.listen
    stop = threading.Event()
    stop_on_signals(stop, "router")
    try:
        session = zenoh.open(router_config(listen, cfg.router.connect))
    except zenoh.ZError as exc:
        log.error("cannot listen on %s: %s; is another router there? Set router.listen (or --listen)",
                  ", ".join(listen), exc)
        return 1
    try:
        log.info("router %s listening on %s%s", session.info.zid(), ", ".join(listen),
                 f", connecting to {', '.join(cfg.router.connect)}" if cfg.router.connect else "")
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
    return run_main("router", run, argv, __doc__ or "", extra_args=add_args)
