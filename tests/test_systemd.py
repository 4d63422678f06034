"""The systemd unit passes `systemd-analyze verify`, and the daemon speaks sd_notify."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from quadctl.control_socket import request_sync
from tests.conftest import DEFAULT_CONFIG, REPO

UNIT = REPO / "systemd" / "quadctl.service"


def _verify(unit_text: str, tmp: Path) -> subprocess.CompletedProcess[str]:
    """Verify the unit inside a root tree that holds it, its ExecStart and systemd's own units."""
    analyze = shutil.which("systemd-analyze")
    assert analyze is not None, "systemd-analyze missing: scripts/test installs the systemd package"
    root = tmp / "root"
    (root / "etc/systemd/system").mkdir(parents=True)
    (root / "usr/lib/systemd").mkdir(parents=True)
    shutil.copytree("/usr/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    exe = root / "opt/quadctl/venv/bin/quadctl"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    (root / "etc/systemd/system/quadctl.service").write_text(unit_text)
    return subprocess.run(
        [analyze, "verify", f"--root={root}", "quadctl.service"],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_unit_verifies_without_warnings(tmp_path: Path) -> None:
    res = _verify(UNIT.read_text(), tmp_path)
    assert res.returncode == 0 and res.stderr.strip() == "", res.stderr


def test_a_broken_unit_is_caught(tmp_path: Path) -> None:
    res = _verify(UNIT.read_text().replace("Type=notify", "Type=notifyy"), tmp_path)
    assert "Failed to parse service type" in res.stderr


def test_unit_declares_notify_watchdog_hardening_and_realtime() -> None:
    text = UNIT.read_text()
    for line in [
        "Type=notify", "WatchdogSec=", "User=quadctl", "RuntimeDirectory=quadctl",
        "LogsDirectory=quadctl", "NoNewPrivileges=yes", "ProtectSystem=strict", "PrivateTmp=yes",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6", "CPUSchedulingPolicy=fifo",
        "KillSignal=SIGTERM",
    ]:  # fmt: skip
        assert line in text, line


def test_the_unit_the_installed_cli_and_the_shipped_configs_agree_on_paths() -> None:
    """The unit runs the config the operator's bare commands read, and the socket those
    commands fall back to is the one the unit's RuntimeDirectory holds and every shipped
    vehicle config names."""
    from quadctl.cli.common import DEFAULT_SOCKET, SYSTEM_CONFIG, VEHICLE_CONFIG
    from quadctl.config import load_config

    text = UNIT.read_text()
    assert f"--config {SYSTEM_CONFIG}\n" in text
    assert (
        Path(DEFAULT_SOCKET).parent == Path("/run/quadctl") and "RuntimeDirectory=quadctl" in text
    )
    for name in ("s500.yaml", VEHICLE_CONFIG.name):
        assert load_config(REPO / "config" / name).daemon.socket_path == DEFAULT_SOCKET, name


def test_the_unit_opens_the_uarts_of_the_boards_the_docs_name() -> None:
    """DeviceAllow by driver group: a Pi's PL011 and mini UART, an Odroid's, a Jetson's, USB
    adapters and a Pixhawk on USB (a group missing here is a UART the daemon cannot open)."""
    allowed = {
        line.split("=", 1)[1].split()[0]
        for line in UNIT.read_text().splitlines()
        if line.startswith("DeviceAllow=")
    }
    for group in ("ttyS", "ttyAMA", "ttySAC", "ttyTHS", "ttyUSB", "ttyACM"):
        assert f"char-{group}" in allowed, group


def test_daemon_sends_ready_status_and_watchdog(tmp_path: Path) -> None:
    notify = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind(str(notify))
        s.settimeout(0.2)
        env = {**os.environ, "NOTIFY_SOCKET": str(notify), "WATCHDOG_USEC": "500000"}
        proc = subprocess.Popen(
            [sys.executable, "-m", "quadctl.cli", "run", "--config", str(DEFAULT_CONFIG), "--allow-placeholder",
             "--link", "udpout:127.0.0.1:9", "--socket", str(tmp_path / "c.sock"),
             "--socket-group", "none", "--log-dir", str(tmp_path / "logs")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        messages: list[str] = []
        deadline = time.monotonic() + 8
        try:
            while time.monotonic() < deadline and sum("WATCHDOG=1" in m for m in messages) < 3:
                with contextlib.suppress(TimeoutError):
                    messages.append(s.recv(4096).decode())
        finally:
            proc.terminate()
            assert proc.wait(20) == 0
    assert any(m.startswith("READY=1") and "STATUS=" in m for m in messages), messages
    assert sum("WATCHDOG=1" in m for m in messages) >= 3


def test_missing_serial_device_is_a_clear_error(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "run", "--config", str(DEFAULT_CONFIG), "--allow-placeholder",
         "--link", "serial:/dev/ttyNOPE0:921600", "--socket", str(tmp_path / "c.sock"),
         "--socket-group", "none", "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert res.returncode == 2
    assert (
        "cannot open the MAVLink link serial:/dev/ttyNOPE0:921600: No such file or directory"
        in res.stderr
    )
    assert not (tmp_path / "c.sock").exists()  # nothing left behind


def test_the_daemon_flies_the_realistic_config_without_config(tmp_path: Path) -> None:
    """`quadctl run` with no --config loads config/s500-realistic.yaml, a real vehicle's
    (its gains scheduled on the noise: status has `gains`), not the paper's s500.yaml."""
    sock = tmp_path / "c.sock"
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadctl.cli", "run", "--allow-placeholder", "--link", "udpout:127.0.0.1:9",
         "--socket", str(sock), "--socket-group", "none", "--log-dir", str(tmp_path / "logs")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        status = None
        deadline = time.monotonic() + 20
        while status is None and time.monotonic() < deadline:
            try:
                status = request_sync(sock, {"cmd": "status"})
            except OSError:
                time.sleep(0.1)
        assert status is not None, "no control socket within 20 s"
        assert status["gains"] == {"noisy_share": 1.0, "position_noise_mm": 0.5}
    finally:
        proc.terminate()
        assert proc.wait(20) == 0
