"""A seedable fault-injecting UDP proxy, for putting a bad link between daemon and sim.

The daemon sends to ``proxy.port`` (its udpout target); the proxy forwards to the sim's
port and sends the sim's replies back to the daemon. Each datagram, in either direction,
may be dropped (``loss``), delayed (``delay_s`` + uniform ``jitter_s``), duplicated
(``duplicate``) or held back behind later ones (``reorder``); ``outage(seconds)`` drops
everything for a while, and ``drop_from_sim`` drops every message of those ids that the sim
sends (one MAVLink message per datagram, as the sim sends them). Faults can be changed while it runs. It runs in its own thread.
"""

from __future__ import annotations

import heapq
import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass


@dataclass
class Faults:
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    drop_from_sim: frozenset[int] = frozenset()  # MAVLink message ids


def message_id(datagram: bytes) -> int | None:
    """The id of the MAVLink message a datagram starts with (v2 or v1 framing)."""
    if len(datagram) >= 10 and datagram[0] == 0xFD:
        return int.from_bytes(datagram[7:10], "little")
    if len(datagram) >= 6 and datagram[0] == 0xFE:
        return datagram[5]
    return None


class FaultProxy:
    def __init__(self, upstream_port: int, faults: Faults | None = None, seed: int = 0) -> None:
        self.faults = faults or Faults()
        # every datagram the daemon sent, with when it arrived here (monotonic s)
        self.from_daemon: list[tuple[float, bytes]] = []
        self.rng = random.Random(seed)
        self.upstream = ("127.0.0.1", upstream_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self._outage_until = 0.0
        self._queue: list[tuple[float, int, int, bytes]] = []  # (due, seq, direction, data)
        self._seq = 0
        self._stop = False
        self.dropped = self.forwarded = self.duplicated = self.flooded = 0
        self._flood: tuple[list[bytes], float, float] | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def flood(self, datagrams: list[bytes], rate_hz: float, seconds: float) -> None:
        """Send these datagrams, round robin, to the daemon at ``rate_hz`` for ``seconds``,
        from the sim's side of the proxy (so they pass the daemon's peer-address filter)."""
        self._flood = (datagrams, rate_hz, time.monotonic() + seconds)

    def wait_flood_over(self, timeout_s: float) -> None:
        """Until the flood asked for has been sent to its end (the proxy's thread ends it)."""
        deadline = time.monotonic() + timeout_s
        while self._flood is not None:
            assert time.monotonic() < deadline, "the flood did not end"
            time.sleep(0.02)

    def outage(self, seconds: float) -> None:
        self._outage_until = time.monotonic() + seconds

    def _schedule(self, direction: int, data: bytes) -> None:
        f = self.faults
        now = time.monotonic()
        if (
            now < self._outage_until
            or self.rng.random() < f.loss
            or (direction == 1 and f.drop_from_sim and message_id(data) in f.drop_from_sim)
        ):
            self.dropped += 1
            return
        copies = 2 if self.rng.random() < f.duplicate else 1
        self.duplicated += copies - 1
        for _ in range(copies):
            due = now + f.delay_s + self.rng.uniform(0.0, f.jitter_s)
            if self.rng.random() < f.reorder:
                due += 2 * f.jitter_s + 0.002  # held back: later datagrams overtake it
            self._seq += 1
            heapq.heappush(self._queue, (due, self._seq, direction, data))

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.front, selectors.EVENT_READ, 0)
        sel.register(self.back, selectors.EVENT_READ, 1)
        next_flood = 0.0
        while not self._stop:
            timeout = 0.05
            if self._flood is not None:
                datagrams, rate, until = self._flood
                now = time.monotonic()
                if now > until:
                    self._flood = None
                elif self.client is not None:
                    for _ in range(50):  # a burst at most, then real traffic gets its turn
                        if next_flood > now:
                            break
                        self.front.sendto(datagrams[self.flooded % len(datagrams)], self.client)
                        self.flooded += 1
                        next_flood = max(next_flood + 1.0 / rate, now - 0.01)
                    timeout = min(timeout, max(0.0, next_flood - now))
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            for key, _ in sel.select(timeout):
                sock: socket.socket = key.fileobj  # type: ignore[assignment]
                data, addr = sock.recvfrom(65536)
                if key.data == 0:
                    self.client = addr
                    self.from_daemon.append((time.monotonic(), data))
                self._schedule(key.data, data)
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, direction, data = heapq.heappop(self._queue)
                if direction == 0:
                    self.back.sendto(data, self.upstream)
                elif self.client is not None:
                    self.front.sendto(data, self.client)
                self.forwarded += 1
        sel.close()

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.front.close()
        self.back.close()
