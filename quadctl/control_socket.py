"""The daemon's control socket: a Unix domain socket speaking JSON lines.

Protocol: one JSON object per line each way. A request is ``{"cmd": NAME, ...args}``;
every reply has ``"ok": true|false`` and, when false, ``"error"`` with the reason.

    status                      → {"ok": true, "state": …, "link": {…}, …}
    arm | disarm | start | hold | land | kill
    takeoff {"alt_m": 1.0}      (optional; default from the config)
    upload {"trajectory": YAML text or mapping, "source": name}

Access: the socket file is mode 0660, group = the configured group; and each connection's
peer credentials (SO_PEERCRED) are checked too, so a copied or re-permissioned socket
does not let anyone else in. Lines are bounded (``MAX_LINE``); a client that stalls is
dropped after ``IDLE_TIMEOUT_S`` of silence; many clients at once cost one small task
each, and at ``MAX_CLIENTS`` the longest-idle one is dropped for a newcomer, so silent
clients can never lock an operator's ``kill`` out.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
import pwd
import socket
import struct
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

MAX_LINE = 256 * 1024  # an uploaded trajectory fits; a runaway client does not
ABANDON_POLL_S = 0.05  # how often a running command looks whether its client is still there
IDLE_TIMEOUT_S = 60.0
MAX_CLIENTS = 32  # beyond this the longest-idle client is dropped for the new one

Handler = Callable[[dict[str, Any]], Awaitable[dict[str, Any]]]


class SocketSetupError(RuntimeError):
    pass


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process at the other end of a Unix socket."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return pid, uid, gid


def peer_allowed(uid: int, gid: int, group_gid: int | None) -> bool:
    """Root, the service's own user, or a member of the configured group."""
    if uid in (0, os.getuid()):
        return True
    if group_gid is None:
        return False
    if gid == group_gid:
        return True
    try:
        name = pwd.getpwuid(uid).pw_name
        return group_gid in os.getgrouplist(name, gid)
    except KeyError:
        return False


class ControlServer:
    def __init__(self, path: str | Path, group: str | None, handler: Handler) -> None:
        self.path = Path(path)
        self.group = group
        self.handler = handler
        self.group_gid: int | None = None
        self._server: asyncio.AbstractServer | None = None
        self.refused = 0
        self.evicted = 0
        self._idle_since: dict[asyncio.Task[Any], float] = {}  # connected clients, by last activity
        self._handlers: set[asyncio.Task[Any]] = set()

    async def start(self) -> None:
        if self.group is not None:
            try:
                self.group_gid = grp.getgrnam(self.group).gr_gid
            except KeyError as exc:
                raise SocketSetupError(
                    f"control socket group {self.group!r} does not exist"
                ) from exc
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SocketSetupError(f"{self.path.parent}: cannot create: {exc.strerror}") from exc
        with contextlib.suppress(FileNotFoundError):
            if self.path.is_socket():
                self.path.unlink()  # a stale socket from a previous run
        old_umask = os.umask(0o117)  # created as 0660: no window where others could connect
        try:
            self._server = await asyncio.start_unix_server(
                self._client, path=str(self.path), limit=MAX_LINE
            )
        except OSError as exc:
            raise SocketSetupError(f"{self.path}: cannot listen: {exc.strerror}") from exc
        finally:
            os.umask(old_umask)
        os.chmod(self.path, 0o660)
        if self.group_gid is not None:
            with contextlib.suppress(PermissionError):
                os.chown(self.path, -1, self.group_gid)

    async def close(self) -> None:
        handlers = list(self._handlers)
        for task in handlers:  # clients still connected: hang up on them
            task.cancel()
        await asyncio.gather(*handlers, return_exceptions=True)
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await self._server.wait_closed()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    async def _reply(self, writer: asyncio.StreamWriter, reply: dict[str, Any]) -> None:
        writer.write(json.dumps(reply).encode() + b"\n")
        await writer.drain()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
            task.add_done_callback(self._handlers.discard)
        try:
            _, uid, gid = peer_credentials(sock)
            if not peer_allowed(uid, gid, self.group_gid):
                self.refused += 1
                error = f"permission denied: uid {uid} is not allowed on this socket"
                await self._refuse_and_hang_up(reader, writer, error)
                return
            if len(self._idle_since) >= MAX_CLIENTS:
                self._evict_idlest()
            assert task is not None
            self._idle_since[task] = time.monotonic()
            try:
                await self._serve(reader, writer, task)
            finally:
                self._idle_since.pop(task, None)
        except (ConnectionError, OSError, asyncio.CancelledError):
            pass
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    def _evict_idlest(self) -> None:
        """At the client limit, hang up on the client idle longest: an operator's ``kill``
        must always get in, however many clients sit connected and silent."""
        idlest = min(self._idle_since, key=self._idle_since.__getitem__)
        self._idle_since.pop(idlest)
        self.evicted += 1
        idlest.cancel()

    async def _refuse_and_hang_up(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, error: str
    ) -> None:
        await self._reply(writer, {"ok": False, "error": error})
        # Read the request we will not serve before closing: closing a Unix socket with
        # unread data resets the peer, which could then lose the reply it was sent.
        with contextlib.suppress(TimeoutError, ValueError, OSError):
            await asyncio.wait_for(reader.readline(), 1.0)

    async def _serve(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, task: asyncio.Task[Any]
    ) -> None:
        while True:
            try:
                line = await asyncio.wait_for(reader.readline(), IDLE_TIMEOUT_S)
            except TimeoutError:
                return
            except ValueError:  # longer than MAX_LINE: the stream cannot be resynchronised
                await self._reply(
                    writer, {"ok": False, "error": f"request longer than {MAX_LINE} bytes"}
                )
                return
            if not line:
                return
            try:
                request = json.loads(line)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                await self._reply(writer, {"ok": False, "error": f"malformed JSON: {exc}"})
                continue
            self._idle_since.pop(task, None)  # busy: not a candidate for eviction
            if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
                await self._reply(
                    writer, {"ok": False, "error": 'a request is an object with a "cmd" string'}
                )
                continue
            reply = await self._handle_unless_abandoned(reader, request)
            if reply is None:
                return  # the client hung up: it gave up on this request
            await self._reply(writer, reply)
            self._idle_since[task] = time.monotonic()

    async def _handle_unless_abandoned(
        self, reader: asyncio.StreamReader, request: dict[str, Any]
    ) -> dict[str, Any] | None:
        """The handler's reply; None, with the handler cancelled, if the client hangs up
        first. A client that gave up was told the command failed, so it must not happen
        later (an arm that finishes after ``quadctl arm`` reported a timeout)."""
        work = asyncio.ensure_future(self.handler(request))
        while not work.done():
            await asyncio.wait({work}, timeout=ABANDON_POLL_S)
            if not work.done() and reader.at_eof():
                work.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await work
                return None
        return work.result()


async def request(
    path: str | Path, payload: dict[str, Any], timeout_s: float = 10.0
) -> dict[str, Any]:
    """One request/reply on the control socket (for the CLI and tests)."""
    reader, writer = await asyncio.wait_for(
        asyncio.open_unix_connection(str(path), limit=MAX_LINE), timeout_s
    )
    try:
        try:
            writer.write(json.dumps(payload).encode() + b"\n")
            await writer.drain()
        except (BrokenPipeError, ConnectionResetError):
            pass  # a refusing daemon replies and hangs up at once: its reply may still be there
        line = await asyncio.wait_for(reader.readline(), timeout_s)
        if not line:
            raise ConnectionError("the daemon closed the connection without a reply")
        reply: dict[str, Any] = json.loads(line)
        return reply
    finally:
        writer.close()
        with contextlib.suppress(Exception):
            await writer.wait_closed()


def request_sync(
    path: str | Path, payload: dict[str, Any], timeout_s: float = 10.0
) -> dict[str, Any]:
    return asyncio.run(request(path, payload, timeout_s))
