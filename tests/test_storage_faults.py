"""Storage faults: a log directory on a tiny filesystem that fills mid-flight."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from quadctl.recorder import read_log
from tests.rig import rig


@pytest.fixture()
def tiny_fs(tmp_path: Path) -> Iterator[Path]:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs as root)")
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)], check=True)
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_disk_mid_flight_degrades_logging_not_the_loop(tmp_path: Path, tiny_fs: Path) -> None:
    with rig(tmp_path, daemon_args=("--log-dir", str(tiny_fs))) as r:
        log_path = r.fly_to_hold()
        ticks_before = r.call("status")["loop"]["ticks"]
        deadline = time.monotonic() + 30
        daemon_log = tmp_path / "daemon.log"
        while "log write failed" not in daemon_log.read_text() and time.monotonic() < deadline:
            time.sleep(0.2)
        status = r.call("status")
        assert "log write failed" in daemon_log.read_text()  # the first failure is an event
        assert "ENOSPC" in daemon_log.read_text()
        assert status["state"] == "hold" and status["failsafe"] is None  # flying on, unharmed
        time.sleep(1.0)
        after = r.call("status")["loop"]
        assert after["ticks"] - ticks_before > 250  # the loop kept its rate meanwhile
        r.ok("land")
        r.wait_state({"ready", "disarmed"}, 30)
    log = read_log(log_path)  # what was written before the disk filled still reads
    assert not log.complete
    assert len(log.messages["/motors"]) > 100
