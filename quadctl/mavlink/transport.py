"""Byte transports for MAVLink on asyncio: UDP (in/out), TCP client, serial. No parsing here.

Connection strings (MAVProxy/pymavlink spellings accepted):

* ``udpin:HOST:PORT`` (also ``udp:``): listen; replies go to the last sender.
* ``udpout:HOST:PORT`` (also ``udpout:``): send to HOST:PORT from an ephemeral port.
* ``tcp:HOST:PORT``: connect as a client; reconnects with back-off when the peer goes away.
* ``serial:/dev/ttyX:BAUD``, ``/dev/ttyX:BAUD`` or pymavlink's ``/dev/ttyX,BAUD``.

Writes never block the event loop: UDP sends are single non-blocking syscalls, TCP uses
the transport's buffer (dropped past a bound so a stalled peer cannot grow memory), and
the serial port is opened non-blocking with ``add_reader``. UDP and serial stop waking the
event loop once a fixed-rate loop polls them (``tick_driven``).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import select
import socket
import struct
import termios
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

OnBytes = Callable[[bytes], None]

# A TCP peer that stops reading must not make us buffer without bound (bytes).
TCP_WRITE_BUFFER_LIMIT = 64 * 1024
# One poll takes at most this many datagrams, so a flood cannot stall a tick.
POLL_MAX_DATAGRAMS = 64
SERIAL_POLL_READS = 16  # reads of 4 KiB


@dataclass(frozen=True)
class Endpoint:
    kind: str  # "udpin", "udpout", "tcp", "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


class EndpointError(ValueError):
    """A connection string that cannot be used."""


def parse_endpoint(url: str) -> Endpoint:
    text = url.strip()
    if text.startswith("/dev/") or text.startswith("serial:"):
        rest = text.removeprefix("serial:")
        device, sep, baud_text = rest.replace(",", ":").rpartition(":")
        if not sep:
            device, baud_text = rest, "57600"
        try:
            baud = int(baud_text)
        except ValueError as exc:
            raise EndpointError(f"{url!r}: baud rate {baud_text!r} is not a number") from exc
        if baud not in _BAUDS:
            raise EndpointError(f"{url!r}: unsupported baud rate {baud}")
        return Endpoint("serial", device=device, baud=baud)
    scheme, sep, rest = text.partition(":")
    kinds = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp"}
    if not sep or scheme not in kinds:
        raise EndpointError(
            f"{url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEV:BAUD"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise EndpointError(f"{url!r}: missing HOST:PORT")
    try:
        port = int(port_text)
    except ValueError as exc:
        raise EndpointError(f"{url!r}: port {port_text!r} is not a number") from exc
    if not 0 <= port <= 65535:
        raise EndpointError(f"{url!r}: port {port} out of range")
    return Endpoint(kinds[scheme], host=host, port=port)


# Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS) on x86, arm and aarch64; Python does not name it.
SO_TIMESTAMPNS = 35


def _kernel_arrival_s(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The datagram's kernel receive time (CLOCK_REALTIME timespec) on the monotonic clock."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            # struct timespec: two longs (8 bytes each on 64-bit, 4 on 32-bit armhf)
            fmt = "qq" if len(data) >= 16 else "ii"
            sec, nsec = struct.unpack(fmt, data[: struct.calcsize(fmt)])
            # Both clocks read now: the offset between them holds for the few ms since.
            return float(sec + nsec * 1e-9 - (time.time() - time.monotonic()))
    return None


class Transport:
    """Base: ``open`` delivers received bytes to ``on_bytes``; ``write`` never blocks."""

    endpoint: Endpoint
    bytes_dropped = 0
    datagrams = False  # True where each read is one whole message boundary (UDP)
    # When the bytes now being delivered arrived (monotonic s), if the transport knows it
    # better than "now" (a kernel receive timestamp); None otherwise.
    arrival_s: float | None = None
    _loop: asyncio.AbstractEventLoop | None = None  # the event loop it was opened on
    _reading = False  # that loop reads it (add_reader): see tick_driven

    async def open(self, on_bytes: OnBytes) -> None:
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def poll(self) -> None:
        """Take in whatever has already arrived, without waiting (called before a tick)."""

    def tick_driven(self, enabled: bool) -> None:
        """``True``: only ``poll`` reads (a fixed-rate loop calls it every tick), the event
        loop no longer wakes for arriving bytes; ``False``: the event loop reads them.
        A transport without ``_reader`` (TCP's asyncio stream) keeps waking the loop."""
        reader = self._reader()
        if reader is None or self._loop is None or self._reading == (not enabled):
            return
        fd, callback = reader
        if enabled:
            self._loop.remove_reader(fd)
        else:
            self._loop.add_reader(fd, callback)
        self._reading = not enabled

    def wait_readable(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` until bytes can be read; whether they can. Only while
        ``tick_driven`` (the fixed-rate loop waiting for a late sample, StreamPhase); a
        transport the event loop reads (TCP's asyncio stream) cannot wait: False at once."""
        reader = self._reader()
        if reader is None or self._reading:
            return False
        readable, _, _ = select.select([reader[0]], [], [], max(timeout_s, 0.0))
        return bool(readable)

    def _reader(self) -> tuple[Any, Callable[[], object]] | None:
        """What the event loop watches and calls when it may read: (fd or socket, callback)."""
        return None

    @property
    def connected(self) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class UdpTransport(Transport):
    """A non-blocking UDP socket. Until ``tick_driven(True)`` the event loop reads it as
    datagrams arrive; after, only ``poll`` does, once a tick: at 250 Hz telemetry two or
    three datagrams come each period, and a wake-up each costs more than parsing them."""

    datagrams = True

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.peer: tuple[str, int] | None = (
            (endpoint.host, endpoint.port) if endpoint.kind == "udpout" else None
        )
        self._sock: socket.socket | None = None
        self._on_bytes: OnBytes | None = None
        self.errors = 0

    async def open(self, on_bytes: OnBytes) -> None:
        self._on_bytes = on_bytes
        if self.endpoint.kind == "udpin":
            local = (self.endpoint.host, self.endpoint.port)
        else:
            local = ("127.0.0.1", 0) if self.endpoint.host.startswith("127.") else ("0.0.0.0", 0)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        with contextlib.suppress(OSError):  # no receive timestamps: arrivals are read times
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        try:
            sock.bind(local)
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self._loop = asyncio.get_running_loop()
        self.tick_driven(False)

    def _reader(self) -> tuple[Any, Callable[[], object]] | None:
        return None if self._sock is None else (self._sock, self.poll)

    @property
    def local_port(self) -> int:
        assert self._sock is not None
        return int(self._sock.getsockname()[1])

    def poll(self) -> None:
        sock = self._sock
        if sock is None:
            return
        for _ in range(POLL_MAX_DATAGRAMS):
            try:
                data, ancillary, _, addr = sock.recvmsg(65536, 64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable and the like: the peer is not there (yet)
                self.errors += 1
                return
            # Read at the tick, a datagram may have waited up to a period: the kernel's
            # receive time says when it really came.
            self.arrival_s = _kernel_arrival_s(ancillary)
            try:
                self._received(data, addr)
            finally:
                self.arrival_s = None

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.endpoint.kind == "udpin":
            self.peer = addr  # answer whoever spoke last, like ArduPilot's and MAVProxy's udpin
        elif addr != self.peer:
            return  # udpout: only our peer's datagrams count
        if self._on_bytes is not None:
            self._on_bytes(data)

    @property
    def connected(self) -> bool:
        return self._sock is not None and self.peer is not None

    def write(self, data: bytes) -> None:
        """One non-blocking ``sendto``: a datagram the kernel cannot take now is dropped
        (counted), as a radio would drop it; a stale one is worth less than the next."""
        if self._sock is None or self.peer is None:
            self.bytes_dropped += len(data)
            return
        try:
            self._sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):
            self.bytes_dropped += len(data)
        except OSError:  # ECONNREFUSED from an earlier ICMP error, no route, …
            self.errors += 1
            self.bytes_dropped += len(data)

    def close(self) -> None:
        if self._sock is not None:
            if self._reading and self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self._sock)
            self._reading = False
            self._sock.close()
            self._sock = None


class TcpClientTransport(Transport):
    RECONNECT_S = (0.1, 0.2, 0.5, 1.0, 2.0)

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._on_bytes: OnBytes | None = None
        self._connected_once = asyncio.Event()

    async def open(self, on_bytes: OnBytes) -> None:
        self._on_bytes = on_bytes
        self._task = asyncio.create_task(self._run(), name=f"tcp {self.endpoint}")
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._connected_once.wait(), 2.0)

    async def _run(self) -> None:
        attempt = 0
        while True:
            try:
                reader, writer = await asyncio.open_connection(
                    self.endpoint.host, self.endpoint.port
                )
            except OSError:
                await asyncio.sleep(self.RECONNECT_S[min(attempt, len(self.RECONNECT_S) - 1)])
                attempt += 1
                continue
            attempt = 0
            self._writer = writer
            self._connected_once.set()
            try:
                while data := await reader.read(4096):
                    assert self._on_bytes is not None
                    self._on_bytes(data)
            except OSError:
                pass
            finally:
                self._writer = None
                writer.close()

    @property
    def connected(self) -> bool:
        return self._writer is not None

    def write(self, data: bytes) -> None:
        w = self._writer
        if w is None or w.transport.get_write_buffer_size() > TCP_WRITE_BUFFER_LIMIT:
            self.bytes_dropped += len(data)
            return
        w.write(data)

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self._writer is not None:
            self._writer.close()


_BAUDS = {
    9600: termios.B9600,
    19200: termios.B19200,
    38400: termios.B38400,
    57600: termios.B57600,
    115200: termios.B115200,
    230400: termios.B230400,
    460800: getattr(termios, "B460800", termios.B230400),
    921600: getattr(termios, "B921600", termios.B230400),
    1500000: getattr(termios, "B1500000", termios.B230400),
}


class SerialTransport(Transport):
    """A tty in raw mode, non-blocking, read through the event loop's ``add_reader`` until
    the loop ticks (``tick_driven``), then drained by ``poll``."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self._fd: int | None = None
        self._on_bytes: OnBytes | None = None

    async def open(self, on_bytes: OnBytes) -> None:
        self._on_bytes = on_bytes
        fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            speed = _BAUDS[self.endpoint.baud]
            # cfmakeraw: no echo, no line editing, 8N1, no flow control.
            attrs[0] = 0  # iflag
            attrs[1] = 0  # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
            attrs[3] = 0  # lflag
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # a pty or pipe in tests: raw mode is best effort
        self._fd = fd
        self._loop = asyncio.get_running_loop()
        self.tick_driven(False)

    def _reader(self) -> tuple[Any, Callable[[], object]] | None:
        return None if self._fd is None else (self._fd, self._readable)

    def poll(self) -> None:
        # A tick's worth at 921600 baud is ~370 bytes at 250 Hz: a few reads drain it.
        for _ in range(SERIAL_POLL_READS):
            if not self._readable():
                return

    def _readable(self) -> bool:
        """One read; whether it got bytes."""
        assert self._fd is not None
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return False
        except OSError:
            return False
        if data and self._on_bytes is not None:
            self._on_bytes(data)
        return bool(data)

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def write(self, data: bytes) -> None:
        if self._fd is None:
            self.bytes_dropped += len(data)
            return
        try:
            written = os.write(self._fd, data)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                raise
            written = 0
        self.bytes_dropped += len(data) - written  # a full UART buffer drops, never waits

    def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None


def make_transport(endpoint: Endpoint) -> Transport:
    if endpoint.kind in ("udpin", "udpout"):
        return UdpTransport(endpoint)
    if endpoint.kind == "tcp":
        return TcpClientTransport(endpoint)
    return SerialTransport(endpoint)
