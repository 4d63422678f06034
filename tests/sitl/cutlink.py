"""A link between the daemon and the firmware that can be cut, as a serial cable is pulled:
``cut()`` drops every byte both ways and keeps the connections open; ``restore()`` forwards
again. It also reads what the daemon sends (MAVLink 2, parsed as it passes), so a test can
tell what a daemon commanded and when: ``sent`` holds (monotonic s, message type, command
for COMMAND_LONG) of every message from the daemon. ``heartbeats`` holds (monotonic s, armed,
custom mode) of the autopilot's HEARTBEATs towards the daemon, dated as they pass in this
thread (a test's own reader of another link dates them when it next drains its socket).

TCP (ArduCopter SITL): listens on ``port`` for the daemon, connects to the firmware's
``upstream_port``. UDP (PX4's onboard link, which sends to 14540 from 14580): binds
``port`` where the firmware sends, forwards to the daemon listening on ``daemon_port``,
and the daemon's datagrams back to whoever the firmware sent from. A thread.
"""

from __future__ import annotations

import contextlib
import select
import selectors
import socket
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


class CutLink:
    def __init__(
        self, kind: str, port: int, upstream_port: int | None = None, daemon_port: int | None = None
    ) -> None:
        self.kind = kind
        self.port = port
        self.upstream_port = upstream_port
        self.daemon_port = daemon_port
        self.is_cut = False
        self.dropped_bytes = 0
        self.sent: list[tuple[float, str, int | None]] = []
        self.heartbeats: list[tuple[float, bool, int]] = []
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._fw_parser = mavlink2.MAVLink(None)
        self._fw_parser.robust_parsing = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cutlink", daemon=True)
        self._lock = threading.Lock()
        if kind == "tcp":
            self._listener = socket.create_server(("127.0.0.1", port))
        elif kind == "udp":
            self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._front.bind(("0.0.0.0", port))
            self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._back.bind(("127.0.0.1", 0))
        else:
            raise ValueError(f"kind must be tcp or udp, got {kind!r}")
        self._thread.start()

    @property
    def daemon_url(self) -> str:
        if self.kind == "tcp":
            return f"tcp:127.0.0.1:{self.port}"
        return f"udpin:0.0.0.0:{self.daemon_port}"

    def cut(self) -> None:
        self.is_cut = True

    def restore(self) -> None:
        self.is_cut = False

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(3.0)

    def sent_between(
        self, t0: float, t1: float = float("inf")
    ) -> list[tuple[float, str, int | None]]:
        with self._lock:
            return [s for s in self.sent if t0 <= s[0] < t1]

    def heartbeats_between(
        self, t0: float, t1: float = float("inf")
    ) -> list[tuple[float, bool, int]]:
        with self._lock:
            return [h for h in self.heartbeats if t0 <= h[0] < t1]

    def _from_firmware(self, data: bytes) -> None:
        """Parsed before a cut drops it: what the autopilot said, whether or not it arrived."""
        try:
            msgs: list[Any] = self._fw_parser.parse_buffer(data) or []
        except Exception:  # as in _from_daemon
            msgs = []
        now = time.monotonic()
        with self._lock:
            for msg in msgs:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.heartbeats.append((now, armed, int(msg.custom_mode)))

    def _from_daemon(self, data: bytes) -> None:
        try:
            msgs: list[Any] = self._parser.parse_buffer(data) or []
        except Exception:  # a partial or odd frame: what is lost is only the record
            msgs = []
        now = time.monotonic()
        with self._lock:
            for msg in msgs:
                kind = msg.get_type()
                command = int(msg.command) if kind == "COMMAND_LONG" else None
                self.sent.append((now, kind, command))

    def _pass(self, data: bytes) -> bool:
        if self.is_cut:
            self.dropped_bytes += len(data)
            return False
        return True

    def _run(self) -> None:
        if self.kind == "tcp":
            self._run_tcp()
        else:
            self._run_udp()

    def _run_tcp(self) -> None:
        self._listener.settimeout(0.2)
        while not self._stop.is_set():
            try:
                daemon, _ = self._listener.accept()
            except TimeoutError:
                continue
            assert self.upstream_port is not None
            firmware = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=5.0)
            firmware.settimeout(None)  # blocking: a stopped daemon holds its writer, nothing else
            # One thread a direction: a daemon that is stopped fills its receive buffer and
            # blocks the firmware's direction, and must not delay (or misdate) its own.
            pumps = [
                threading.Thread(target=self._pump, args=(daemon, firmware, True), daemon=True),
                threading.Thread(target=self._pump, args=(firmware, daemon, False), daemon=True),
            ]
            for pump in pumps:
                pump.start()
            while all(p.is_alive() for p in pumps) and not self._stop.is_set():
                pumps[0].join(0.2)
            for sock in (daemon, firmware):  # ends the other pump too
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
                sock.close()
            for pump in pumps:
                pump.join(2.0)
        self._listener.close()

    def _pump(self, src: socket.socket, dst: socket.socket, from_daemon: bool) -> None:
        while not self._stop.is_set():
            try:
                if not select.select([src], [], [], 0.2)[0]:
                    continue
                data = src.recv(65536)
            except (OSError, ValueError):  # closed by the other pump
                return
            if not data:
                return  # the daemon went (killed): the accept loop waits for the next one
            if from_daemon:
                self._from_daemon(data)
            else:
                self._from_firmware(data)
            if self._pass(data):
                try:
                    dst.sendall(data)
                except OSError:
                    return

    def _run_udp(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._front, selectors.EVENT_READ, 0)
        sel.register(self._back, selectors.EVENT_READ, 1)
        firmware_addr: tuple[str, int] | None = None
        while not self._stop.is_set():
            for key, _ in sel.select(0.2):
                sock: socket.socket = key.fileobj  # type: ignore[assignment]
                data, addr = sock.recvfrom(65536)
                if key.data == 0:  # from the firmware
                    firmware_addr = addr
                    self._from_firmware(data)
                    if self._pass(data):
                        self._back.sendto(data, ("127.0.0.1", int(self.daemon_port or 0)))
                else:
                    self._from_daemon(data)
                    if self._pass(data) and firmware_addr is not None:
                        self._front.sendto(data, firmware_addr)
        sel.close()
        self._front.close()
        self._back.close()
