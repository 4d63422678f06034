"""Free loopback ports for a simulated peer's listening sockets.

A port found free by binding port 0 comes from the kernel's ephemeral range, the same range
that every socket bound automatically draws from (a daemon's ``udpout`` socket, a ground
station's, a fault proxy's). Between choosing the number and the simulator binding it, one of
those can take it, and the simulator then exits with EADDRINUSE (seen once in CI, in ~100
flights). Ports chosen below that range cannot be taken by an automatic bind; a number handed
out once in this process is not handed out again.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

_LOWEST_PORT = 20000  # above the registered services a test machine might run
_handed_out: set[int] = set()


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default


def free_loopback_port() -> int:
    """A port that neither UDP nor TCP uses on 127.0.0.1 now, below the ephemeral range."""
    high = max(_ephemeral_low() - 1, _LOWEST_PORT + 1000)
    rng = random.SystemRandom()
    for _ in range(200):
        port = rng.randrange(_LOWEST_PORT, high)
        if port in _handed_out:
            continue
        try:
            for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                with socket.socket(socket.AF_INET, kind) as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        _handed_out.add(port)
        return port
    raise OSError(f"no free loopback port in {_LOWEST_PORT}..{high}")
