"""trundle.canbus: every python-can interface through can.interface/channel/bitrate/options, and python-can's own
configuration (environment variables, config file sections) honoured as its docs describe."""

from __future__ import annotations

import can
import pytest

from trundle.canbus import PYTHON_CAN, bus_kwargs, describe, open_bus
from trundle.config import CanConfig, ZenohConfig

ZENOH = ZenohConfig(endpoint="tcp/127.0.0.1:7999")


@pytest.fixture(autouse=True)
def no_python_can_config(monkeypatch, tmp_path):
    """No CAN_* variable and an empty home: each test states the python-can configuration it relies on."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/can.conf", "~/.can", "~/.canrc"])


def test_keys_map_to_can_bus_arguments():
    assert bus_kwargs(CanConfig(interface="socketcan", channel="can0"), ZENOH, namespace="robot") == {
        "interface": "socketcan", "channel": "can0", "bitrate": 1_000_000}
    # bitrate 0 and an empty channel are left to python-can's configuration; options pass through unchanged
    assert bus_kwargs(CanConfig(interface="pcan", channel="", bitrate=0, options={"fd": True}), ZENOH,
                      namespace="robot") == {
        "interface": "pcan", "fd": True}
    # the virtual bus is the robot's own wire: two robots behind one router never share it
    assert bus_kwargs(CanConfig(), ZENOH, namespace="r1") == {"interface": "zenoh", "channel": "vcan0",
                                                              "endpoint": ZENOH.endpoint, "namespace": "r1"}
    assert bus_kwargs(CanConfig(interface=PYTHON_CAN, context="robot"), ZENOH,
                      namespace="robot") == {"config_context": "robot"}


def test_a_python_can_interface_by_config_with_extra_options():
    cfg = CanConfig(interface="virtual", channel="trundle-test-a", options={"receive_own_messages": True})
    bus = open_bus(cfg, ZENOH, namespace="robot")
    try:
        bus.send(can.Message(arbitration_id=0x17, data=b"\x01\x02", is_extended_id=False))
        got = bus.recv(timeout=1.0)  # receive_own_messages reached the interface
        assert got is not None and got.arbitration_id == 0x17
        assert describe(bus, cfg) == "virtual/trundle-test-a"
    finally:
        bus.shutdown()


def test_python_can_environment_variables_choose_the_bus(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    bus = open_bus(CanConfig(interface=PYTHON_CAN), ZENOH, namespace="robot")
    try:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus) and bus.channel_info.endswith("from-env")
    finally:
        bus.shutdown()


def test_python_can_config_file_and_its_sections(tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-file\n\n"
                                     "[robot]\ninterface = virtual\nchannel = robot-section\n")
    for context, channel in (("", "from-file"), ("robot", "robot-section")):
        bus = open_bus(CanConfig(interface=PYTHON_CAN, context=context), ZENOH, namespace="robot")
        try:
            assert bus.channel_info.endswith(channel)
        finally:
            bus.shutdown()


@pytest.mark.parametrize(("interface", "needle"), [(PYTHON_CAN, "CAN_INTERFACE"), ("no-such-bus", "plugin")])
def test_an_unknown_or_unconfigured_interface_says_what_to_do(interface, needle):
    with pytest.raises(can.CanInitializationError, match=needle):
        open_bus(CanConfig(interface=interface), ZENOH, namespace="robot")
