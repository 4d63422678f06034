"""The control socket: file mode, peer credentials, hostile clients (real Unix sockets)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import socket
import stat
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from quadctl.control_socket import MAX_LINE, ControlServer

NOBODY_UID = 65534


class ServerThread:
    """A ControlServer on its own event loop in a thread; the handler echoes the command."""

    def __init__(self, path: Path, group: str | None) -> None:
        self.loop = asyncio.new_event_loop()

        async def handler(req: dict[str, Any]) -> dict[str, Any]:
            return {"ok": True, "echo": req["cmd"]}

        self.server = ControlServer(path, group, handler)
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self.loop).result(5)

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.server.close(), self.loop).result(5)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


@pytest.fixture()
def sock_dir() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="quadctl-sock-"))
    d.chmod(0o755)  # traversable by other users, so only the socket's own checks decide
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _exchange(path: Path, lines: list[bytes]) -> list[dict[str, Any]]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5)
        s.connect(str(path))
        f = s.makefile("rwb")
        out = []
        for line in lines:
            f.write(line)
            f.flush()
            reply = f.readline()
            if not reply:
                break
            out.append(json.loads(reply))
        return out


def _as_user(uid: int, gid: int, path: Path) -> dict[str, Any]:
    """Connect as another user from a forked child (root can setuid); returns its reply."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        try:
            os.setgroups([])
            os.setgid(gid)
            os.setuid(uid)
            result: dict[str, Any]
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(5)
                try:
                    s.connect(str(path))
                except OSError as exc:
                    result = {"connect_error": exc.errno}
                else:
                    with contextlib.suppress(OSError):  # a refused peer may be hung up on first
                        s.sendall(b'{"cmd": "status"}\n')
                    result = json.loads(s.makefile("rb").readline())
            os.write(w, json.dumps(result).encode())
        finally:
            os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 65536):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    return json.loads(data)  # type: ignore[no-any-return]


needs_root = pytest.mark.skipif(
    os.geteuid() != 0, reason="switching users needs root (CI runs as root)"
)


def test_socket_file_is_0660(sock_dir: Path) -> None:
    srv = ServerThread(sock_dir / "c.sock", None)
    try:
        mode = (sock_dir / "c.sock").stat().st_mode
        assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o660
        assert _exchange(sock_dir / "c.sock", [b'{"cmd": "status"}\n']) == [
            {"ok": True, "echo": "status"}
        ]
    finally:
        srv.stop()


@needs_root
def test_user_outside_the_group_is_refused_by_peer_credentials(sock_dir: Path) -> None:
    path = sock_dir / "c.sock"
    srv = ServerThread(path, None)
    try:
        # With the file mode alone, nobody cannot even connect ...
        assert _as_user(NOBODY_UID, NOBODY_UID, path) == {"connect_error": 13}
        # ... and with the file opened up, the peer-credential check still refuses.
        path.chmod(0o666)
        reply = _as_user(NOBODY_UID, NOBODY_UID, path)
        assert reply == {
            "ok": False,
            "error": f"permission denied: uid {NOBODY_UID} is not allowed on this socket",
        }
        assert srv.server.refused == 1
    finally:
        srv.stop()


@needs_root
def test_member_of_the_configured_group_is_allowed(sock_dir: Path) -> None:
    import grp

    group = grp.getgrgid(NOBODY_UID).gr_name  # nobody's own group (nogroup)
    path = sock_dir / "c.sock"
    srv = ServerThread(path, group)
    try:
        assert path.stat().st_gid == NOBODY_UID
        assert _as_user(NOBODY_UID, NOBODY_UID, path) == {"ok": True, "echo": "status"}
    finally:
        srv.stop()


def test_unknown_group_is_a_setup_error(sock_dir: Path) -> None:
    from quadctl.control_socket import SocketSetupError

    srv = ControlServer(sock_dir / "c.sock", "no-such-group-quadctl", lambda r: None)  # type: ignore[arg-type,return-value]
    with pytest.raises(SocketSetupError, match="group 'no-such-group-quadctl' does not exist"):
        asyncio.run(srv.start())


def test_malformed_json_and_bad_requests_get_clear_refusals(sock_dir: Path) -> None:
    srv = ServerThread(sock_dir / "c.sock", None)
    try:
        replies = _exchange(
            sock_dir / "c.sock",
            [b"{not json\n", b'["cmd"]\n', b'{"cmd": 5}\n', b'{"cmd": "status"}\n'],
        )
        assert replies[0]["ok"] is False and replies[0]["error"].startswith("malformed JSON")
        assert (
            replies[1]
            == replies[2]
            == {"ok": False, "error": 'a request is an object with a "cmd" string'}
        )
        assert replies[3] == {"ok": True, "echo": "status"}  # the connection survived all of it
    finally:
        srv.stop()


def test_oversized_line_is_refused_and_the_server_lives_on(sock_dir: Path) -> None:
    srv = ServerThread(sock_dir / "c.sock", None)
    try:
        huge = b'{"cmd": "upload", "x": "' + b"a" * (MAX_LINE + 10) + b'"}\n'
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(5)
            s.connect(str(sock_dir / "c.sock"))
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                s.sendall(huge)  # the server may hang up before we finish sending
            reply = s.makefile("rb").readline()
        assert json.loads(reply) == {"ok": False, "error": f"request longer than {MAX_LINE} bytes"}
        assert _exchange(sock_dir / "c.sock", [b'{"cmd": "status"}\n']) == [
            {"ok": True, "echo": "status"}
        ]
    finally:
        srv.stop()


def test_many_stalled_clients_cannot_lock_out_the_operator(sock_dir: Path) -> None:
    from quadctl.control_socket import MAX_CLIENTS

    srv = ServerThread(sock_dir / "c.sock", None)
    stalled = []
    try:
        for _ in range(MAX_CLIENTS + 8):  # connect and say nothing
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(sock_dir / "c.sock"))
            stalled.append(s)
        import time

        # Every one accepted (the server hangs up on the 8 idlest past its limit), then:
        deadline = time.monotonic() + 10
        while srv.server.evicted < 8 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert srv.server.evicted == 8, srv.server.evicted
        # The operator still gets in (e.g. to kill): the longest-idle clients make room.
        assert _exchange(sock_dir / "c.sock", [b'{"cmd": "kill"}\n']) == [
            {"ok": True, "echo": "kill"}
        ]
        assert srv.server.evicted >= 9
        # A stalled client that was dropped sees its connection closed, not a hang.
        stalled[0].settimeout(2)
        assert stalled[0].recv(10) == b""
    finally:
        for s in stalled:
            s.close()
        srv.stop()


def test_a_command_whose_client_hangs_up_is_cancelled_not_finished_later(sock_dir: Path) -> None:
    """Issue 20 item 8: `quadctl arm` gave up after 10 s while the daemon's audit went on,
    and the vehicle armed 2.5 s later. A client that hangs up has been told the command
    failed: the daemon cancels it (the arm's own cleanup then disarms)."""
    path = sock_dir / "control.sock"
    loop = asyncio.new_event_loop()
    started, ended, outcome = threading.Event(), threading.Event(), []

    async def handler(req: dict[str, Any]) -> dict[str, Any]:
        started.set()
        try:
            await asyncio.sleep(30.0)  # an audit against an autopilot that answers nothing
        except asyncio.CancelledError:
            outcome.append("cancelled")
            ended.set()
            raise
        outcome.append("finished")
        ended.set()
        return {"ok": True}

    server = ControlServer(path, None, handler)
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        asyncio.run_coroutine_threadsafe(server.start(), loop).result(5)
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.connect(str(path))
            s.sendall(b'{"cmd": "arm"}\n')
            assert started.wait(5)
        # The client is gone: the handler ends (cancelled) long before its 30 s are up.
        assert ended.wait(5)
        assert outcome == ["cancelled"]
    finally:
        asyncio.run_coroutine_threadsafe(server.close(), loop).result(5)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)
