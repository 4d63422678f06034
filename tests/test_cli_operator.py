"""The operator CLI as a subprocess against a running daemon and simulated peer:
every command, and every error path with its exit code and message."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import REPO
from tests.rig import rig

CIRCLE = REPO / "config" / "trajectories" / "paper_circle.yaml"


def q(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "quadctl.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_daemon_not_running_exits_3(tmp_path: Path) -> None:
    res = q("status", "--socket", str(tmp_path / "none.sock"))
    assert res.returncode == 3
    assert (
        res.stderr.strip()
        == f"quadctl status: daemon not running: no socket at {tmp_path / 'none.sock'}"
    )
    stale = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(stale))
    s.close()  # a socket file nobody listens on
    res = q("arm", "--socket", str(stale))
    assert res.returncode == 3 and "nothing listens on" in res.stderr


def test_permission_denied_by_the_daemon_exits_4(tmp_path: Path) -> None:
    """A real socket whose server refuses us, as the daemon does for a user outside its group."""
    path = tmp_path / "deny.sock"
    srv = socket.socket(socket.AF_UNIX)
    srv.bind(str(path))
    srv.listen()

    def serve() -> None:
        conn, _ = srv.accept()
        conn.sendall(
            json.dumps(
                {"ok": False, "error": "permission denied: uid 1000 is not allowed on this socket"}
            ).encode()
            + b"\n"
        )
        conn.settimeout(2)
        conn.recv(4096)  # like the daemon: take the request before hanging up
        conn.close()

    threading.Thread(target=serve, daemon=True).start()
    res = q("status", "--socket", str(path))
    srv.close()
    assert res.returncode == 4
    assert "refused by the daemon: permission denied: uid 1000" in res.stderr


def test_invalid_files_exit_6_and_nothing_is_sent(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "trajectory:\n  type: circle\n  center_m: [0, 0, 1]\n  radius_m: 0.5\n  period_s: 1\n  duration_s: 10\n"
    )
    res = q("upload", str(bad), "--socket", str(tmp_path / "unused.sock"))
    assert res.returncode == 6  # refused locally: the socket is never touched
    assert (
        res.stderr.strip()
        == f"quadctl upload: invalid trajectory: {bad}: too fast at t = 0.00 s: 3.14 m/s > limit 2 m/s"
    )
    typo = tmp_path / "typo.yaml"
    typo.write_text("trajectory:\n  type: circle\n  centre_m: [0, 0, 1]\n")
    res = q("upload", str(typo), "--socket", str(tmp_path / "unused.sock"))
    assert (
        res.returncode == 6 and f"{typo}: trajectory.center_m: missing required key" in res.stderr
    )
    res = q("check-config", str(tmp_path / "missing.yaml"))
    assert res.returncode == 2 and "missing.yaml: cannot read" in res.stderr


def test_every_command_against_a_running_daemon(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        sock = ["--socket", str(r.socket)]
        r.wait_state({"ready"}, 20)
        # refused by the daemon, with its reason: exit 5
        res = q("start", *sock)
        assert res.returncode == 5
        assert (
            res.stderr.strip()
            == "quadctl start: refused by the daemon: start needs state hold (after take-off), not ready"
        )
        res = q("takeoff", *sock)
        assert res.returncode == 5 and "take-off needs state armed, not ready" in res.stderr
        res = q("upload", str(CIRCLE), *sock)
        assert (
            res.returncode == 0 and res.stdout.strip() == "upload: ok (" + str(CIRCLE) + ", 40.0 s)"
        )
        deadline = time.monotonic() + 10
        while (res := q("arm", *sock)).returncode != 0:
            assert res.returncode == 5 and "PreArm" in res.stderr and time.monotonic() < deadline, (
                res.stderr
            )
            time.sleep(0.5)
        assert res.stdout.strip() == "arm: ok (armed)"
        assert q("takeoff", "--alt", "1.0", *sock).returncode == 0
        r.wait_state({"hold"}, 15)
        st = json.loads(q("status", "--json", *sock).stdout)
        assert st["state"] == "hold" and st["trajectory"]["source"] == "paper_circle.yaml"
        assert abs(st["position_m"][2] - 1.0) < 0.05
        text = q("status", *sock).stdout
        assert text.startswith("state      hold (take-off complete)")
        assert "ATTITUDE" in text and "trajectory paper_circle.yaml (40.0 s)" in text
        res = q("disarm", *sock)
        assert (
            res.returncode == 5
            and "vehicle is flying (hold): use land, or kill in an emergency" in res.stderr
        )
        res = q("arm", *sock)  # arm while flying
        assert res.returncode == 5 and "cannot arm in state hold" in res.stderr, res.stderr
        res = q("takeoff", *sock)
        assert res.returncode == 5 and "take-off needs state armed, not hold" in res.stderr
        assert q("start", *sock).returncode == 0
        r.wait_state({"tracking"}, 5)
        assert q("hold", *sock).stdout.strip() == "hold: ok (hold)"
        assert q("land", *sock).returncode == 0
        r.wait_state({"disarmed", "ready"}, 30)
        assert q("disarm", *sock).returncode == 0  # already disarmed: nothing to do
        assert q("kill", *sock).stdout.strip().startswith("kill: ok")
        # --watch refreshes in place until interrupted
        watch = subprocess.Popen([sys.executable, "-m", "quadctl.cli", "status", "--watch", "--interval", "0.2", *sock],
                                 stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert watch.stdout is not None
        out, deadline = "", time.monotonic() + 30
        while out.count("state      ") < 3:  # three refreshes drawn, each a whole screen
            assert watch.poll() is None and time.monotonic() < deadline, out
            out += watch.stdout.readline()
        watch.terminate()
        out += watch.communicate(5)[0]
        assert out.count("\x1b[H\x1b[2J") >= 3


@pytest.mark.parametrize(
    "cmd", ["arm", "disarm", "takeoff", "start", "hold", "land", "kill", "status"]
)
def test_every_operator_command_has_help(cmd: str) -> None:
    res = q(cmd, "--help")
    assert res.returncode == 0 and "--socket" in res.stdout


# ---- which daemon a bare command reaches ---------------------------------------------------


def _one_request_server(path: Path) -> tuple[socket.socket, list[dict[str, object]]]:
    """A real Unix socket that answers one request as the daemon does, keeping what came."""
    srv = socket.socket(socket.AF_UNIX)
    srv.bind(str(path))
    srv.listen()
    got: list[dict[str, object]] = []

    def serve() -> None:
        conn, _ = srv.accept()
        with conn, conn.makefile("rb") as f:
            got.append(json.loads(f.readline()))
            conn.sendall(json.dumps({"ok": True, "state": "disarmed"}).encode() + b"\n")

    threading.Thread(target=serve, daemon=True).start()
    return srv, got


def _env_without_overrides(**extra: str) -> dict[str, str]:
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("QUADCTL_SOCKET", "QUADCTL_CONFIG")}
    return env | extra


def test_a_bare_kill_reaches_the_daemon_of_the_vehicle_config(tmp_path: Path) -> None:
    """No --socket, no --config: the socket is the vehicle config's ($QUADCTL_CONFIG here,
    as /etc/quadctl/quadctl.yaml on an installed companion)."""
    sock = tmp_path / "control.sock"
    cfg = tmp_path / "quadctl.yaml"
    cfg.write_text(
        f"base: {REPO / 'config' / 's500-realistic.yaml'}\ndaemon:\n  socket_path: {sock}\n"
    )
    srv, got = _one_request_server(sock)
    res = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "kill"],
        capture_output=True, text=True, timeout=30,
        env=_env_without_overrides(QUADCTL_CONFIG=str(cfg)), cwd=tmp_path,
    )  # fmt: skip
    srv.close()
    assert res.returncode == 0, res.stderr
    assert got == [{"cmd": "kill"}]
    assert res.stdout.strip() == "kill: ok (disarmed)"


def test_a_kill_without_a_readable_config_still_tries_the_shipped_socket(tmp_path: Path) -> None:
    """An operator who cannot read the config (not in its group, or it is broken) is told so,
    and the emergency stop goes to the socket every shipped config names."""
    from quadctl.cli.common import DEFAULT_SOCKET

    missing = tmp_path / "nowhere.yaml"
    res = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "kill"],
        capture_output=True, text=True, timeout=30,
        env=_env_without_overrides(QUADCTL_CONFIG=str(missing)), cwd=tmp_path,
    )  # fmt: skip
    lines = res.stderr.strip().splitlines()
    assert (
        lines[0]
        == f"quadctl kill: {missing}: cannot read: No such file or directory; trying {DEFAULT_SOCKET}"
    )
    if not Path(DEFAULT_SOCKET).exists():  # a machine with a quadctl daemon of its own answers
        assert res.returncode == 3
        assert lines[1] == f"quadctl kill: daemon not running: no socket at {DEFAULT_SOCKET}"
    # A config named on the command line is the operator's word: no guess past it.
    named = q("kill", "--config", str(missing))
    assert named.returncode == 2 and "cannot read" in named.stderr and "trying" not in named.stderr


def test_the_installed_config_is_the_default_where_it_exists(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from quadctl.cli import common

    monkeypatch.delenv("QUADCTL_CONFIG", raising=False)
    installed = tmp_path / "etc-quadctl.yaml"
    monkeypatch.setattr(common, "SYSTEM_CONFIG", installed)
    assert common.vehicle_config_path(None) == common.VEHICLE_CONFIG  # a checkout
    installed.write_text("base: whatever.yaml\n")
    assert common.vehicle_config_path(None) == installed
    monkeypatch.setenv("QUADCTL_CONFIG", str(tmp_path / "env.yaml"))
    assert common.vehicle_config_path(None) == tmp_path / "env.yaml"
    assert common.vehicle_config_path("given.yaml") == Path("given.yaml")
