"""The simulator's listening ports cannot be taken by an automatically bound socket."""

from __future__ import annotations

import socket
from pathlib import Path

from quadctl.sim.ports import free_loopback_port


def test_ports_lie_below_the_ephemeral_range_and_are_not_handed_out_twice() -> None:
    low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    ports = [free_loopback_port() for _ in range(50)]
    assert len(set(ports)) == len(ports)
    assert all(20000 <= p < low for p in ports), ports
    # Many automatically bound sockets (as a daemon's udpout and a ground station's are)
    # never land on one of them.
    auto = []
    for _ in range(200):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        auto.append(s)
    try:
        assert not {s.getsockname()[1] for s in auto} & set(ports)
    finally:
        for s in auto:
            s.close()
    for p in ports[:5]:  # and each one binds, for UDP and TCP alike
        for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
            with socket.socket(socket.AF_INET, kind) as s:
                s.bind(("127.0.0.1", p))
