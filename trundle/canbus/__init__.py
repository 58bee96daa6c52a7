"""CAN bus access: open any python-can interface from the config; the default is the Zenoh loopback bus."""

from __future__ import annotations

from typing import Any

import can

from trundle.config import PYTHON_CAN, CanConfig, ZenohConfig


def bus_kwargs(cfg: CanConfig, zenoh_cfg: ZenohConfig, session: Any = None, *, namespace: str) -> dict[str, Any]:
    """The keyword arguments for can.Bus. Whatever is not given here python-can fills from its own configuration
    (environment variables and config files, as its docs describe), which is all of it for "python-can". The Zenoh
    virtual bus is the robot `namespace`'s own wire, and shares `session` (the process's own) when given and the bus
    is on the process's endpoint."""
    kwargs = dict(cfg.options)
    if cfg.context:
        kwargs["config_context"] = cfg.context
    if cfg.interface == PYTHON_CAN:
        return kwargs
    kwargs["interface"] = cfg.interface
    if cfg.channel:
        kwargs["channel"] = cfg.channel
    if cfg.interface == "zenoh":
        kwargs.setdefault("endpoint", zenoh_cfg.endpoint)
        kwargs.setdefault("namespace", namespace)
        if session is not None and kwargs["endpoint"] == zenoh_cfg.endpoint:  # a bus of its own is a wire apart
            kwargs["session"] = session
    elif cfg.interface != "virtual" and cfg.bitrate:
        kwargs.setdefault("bitrate", cfg.bitrate)
    return kwargs


def describe(bus: can.BusABC, cfg: CanConfig) -> str:
    """interface/channel as configured, or for "python-can" as its configuration chose."""
    if cfg.interface == PYTHON_CAN or not cfg.channel:
        return f"{type(bus).__name__} ({getattr(bus, 'channel_info', '?')})"
    return f"{cfg.interface}/{cfg.channel}"


def open_bus(cfg: CanConfig, zenoh_cfg: ZenohConfig, session: Any = None, *, namespace: str) -> can.BusABC:
    """Open the configured bus. The Zenoh virtual bus gets the stack's rendezvous endpoint unless configured, is
    the robot `namespace`'s own wire, and shares `session` if given."""
    kwargs = bus_kwargs(cfg, zenoh_cfg, session, namespace=namespace)
    try:
        return can.Bus(**kwargs)
    except OSError as exc:  # socketcan without kernel support raises plain OSError, not CanError
        raise can.CanInitializationError(
            f"cannot open CAN interface '{cfg.interface}' channel '{cfg.channel}': {exc}. "
            "Check that the interface exists (ip link show) or use the default virtual bus (can.interface = \"zenoh\")."
        ) from exc
    except can.CanInterfaceNotImplementedError as exc:
        hint = (f' With can.interface = "{PYTHON_CAN}", python-can\'s own configuration must name one (CAN_INTERFACE, '
                "CAN_CONFIG or a config file such as ~/.canrc)." if cfg.interface == PYTHON_CAN else
                " Install its python-can plugin, or use one python-can lists (`python -m can.logger --help`).")
        raise can.CanInitializationError(f"no CAN interface '{kwargs.get('interface')}': {exc}.{hint}") from exc


def send_frames(bus: can.BusABC, messages: list[can.Message], timeout: float | None = None) -> None:
    """Send the frames of one instant together: in one message on the Zenoh virtual bus, one by one on any other."""
    batch = getattr(bus, "send_batch", None)
    if batch is not None:
        batch(messages, timeout)
        return
    for m in messages:
        bus.send(m, timeout)
