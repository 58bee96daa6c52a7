"""Safe by default, read off the kernel: no socket of a running stack is bound to anything but loopback.

`trundle run` with its default config drives to a far goal; every process of it (the five stack processes, recorder,
viewer, launcher) is then looked up in /proc/<pid>/fd, and each of its sockets in /proc/net/{tcp,tcp6,udp,udp6}.
A TCP socket that listens, and any UDP socket, must be bound to 127.0.0.0/8 or ::1.
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path

import pytest

from bench.stack import StackRun, processes

pytestmark = pytest.mark.e2e
TCP_LISTEN = "0A"


def socket_inodes(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    return inodes


def address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """/proc/net's local address: IPv4 as one little-endian word, IPv6 as four."""
    host = hex_addr.split(":")[0]
    if len(host) == 8:
        return ipaddress.IPv4Address(bytes.fromhex(host)[::-1])
    words = [bytes.fromhex(host[i:i + 8])[::-1] for i in range(0, 32, 8)]
    return ipaddress.IPv6Address(b"".join(words))


def bound_sockets() -> dict[str, tuple[str, ipaddress.IPv4Address | ipaddress.IPv6Address, int]]:
    """inode -> (protocol, local address, port) of every listening TCP socket and every UDP socket."""
    out = {}
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if proto.startswith("tcp") and state != TCP_LISTEN:
                continue
            out[inode] = (proto, address(local), int(local.split(":")[1], 16))
    return out


def test_every_socket_a_running_stack_binds_is_on_loopback():
    with StackRun() as st:
        pids = list(processes(st.endpoint))
        assert len(pids) >= 8, f"expected the whole stack, found {len(pids)} processes"
        bound = bound_sockets()
        seen = []
        for pid in pids:
            for inode in socket_inodes(pid) & bound.keys():
                seen.append(bound[inode])
    assert any(proto == "tcp" and port == st.port for proto, _, port in seen), "the rendezvous listener not found"
    off_loopback = [s for s in seen if not s[1].is_loopback]
    assert not off_loopback, f"sockets bound off loopback: {off_loopback}"
