"""CAN bus access: open any python-can interface from the config; the default is the Zenoh loopback bus."""

from __future__ import annotations

import can

from trundle.config import CanConfig, ZenohConfig


def open_bus(cfg: CanConfig, zenoh_cfg: ZenohConfig) -> can.BusABC:
    """Open the configured bus. The Zenoh virtual bus gets the stack's rendezvous endpoint unless configured."""
    kwargs = dict(cfg.options)
    if cfg.interface == "zenoh":
        kwargs.setdefault("endpoint", zenoh_cfg.endpoint)
    elif cfg.interface not in ("virtual",):
        kwargs.setdefault("bitrate", cfg.bitrate)
    try:
        return can.Bus(interface=cfg.interface, channel=cfg.channel, **kwargs)
    except OSError as exc:  # socketcan without kernel support raises plain OSError, not CanError
        raise can.CanInitializationError(
            f"cannot open CAN interface '{cfg.interface}' channel '{cfg.channel}': {exc}. "
            "Check that the interface exists (ip link show) or use the default virtual bus (can.interface = \"zenoh\")."
        ) from exc
