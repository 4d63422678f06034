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
        ticks_full, t_full = status["loop"]["ticks"], time.monotonic()
        assert ticks_full > ticks_before
        time.sleep(2.0)
        # Still flying, and the loop kept its rate meanwhile: its own check (LoopHealth)
        # lands the vehicle when a second holds fewer than 70 % of the ticks, and a tick
        # that waited on the full disk would lose far more. Over the 2 s with the disk full
        # at least half the ticks of 250 Hz (the rate itself is measured by
        # scripts/bench_faults.py: on a busy machine a test is no benchmark).
        status = r.call("status")
        assert status["state"] == "hold" and status["failsafe"] is None, status["failsafe"]
        ticks = status["loop"]["ticks"] - ticks_full
        assert ticks >= 0.5 * 250 * (time.monotonic() - t_full), ticks
        r.ok("land")
        r.wait_state({"ready", "disarmed"}, 30)
    log = read_log(log_path)  # what was written before the disk filled still reads
    assert not log.complete
    assert len(log.messages["/motors"]) > 100


def test_without_log_required_it_arms_and_says_it_flies_without_a_log(tmp_path: Path) -> None:
    from tests.rig import write_config

    cfg = write_config(tmp_path, log_required=False)
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    with rig(tmp_path, config=cfg, daemon_args=("--log-dir", str(not_a_dir / "logs"))) as r:
        r.arm()
        r.ok("disarm")
        r.wait_state({"ready", "disarmed"}, 10)
    assert "flying without a log: log directory" in (tmp_path / "daemon.log").read_text()


def test_sigkill_at_random_moments_always_leaves_a_readable_log(tmp_path: Path) -> None:
    """Three flights, each killed at a random (seeded) moment of take-off or hold, the daemon
    alone or with its writer: every MCAP opens and holds ticks to about a second before."""
    import random

    rng = random.Random(6)
    for i in range(3):
        run = tmp_path / f"run{i}"
        run.mkdir()
        with rig(run) as r:
            reply = r.arm()
            r.ok("takeoff", alt_m=1.0)
            time.sleep(rng.uniform(0.5, 5.0))
            t_kill = time.time_ns()
            if i % 2:
                r.kill_daemon_and_writer()
            else:
                r.kill_daemon()  # and waits for the writer to finish the file
        log = read_log(reply["log"])
        assert log.complete == (i % 2 == 0)
        times = [t for t, _ in log.messages["/motors"]]
        assert len(times) > 50 and (t_kill - times[-1]) / 1e9 < 1.0, (i, (t_kill - times[-1]) / 1e9)


def test_logs_opened_within_one_second_never_share_a_file(tmp_path: Path) -> None:
    """A refused arm and its retry can open two logs in the same second, while the first
    one's writer is still finishing: each gets its own file, and both read back whole."""
    import asyncio

    from quadctl.config import load_config
    from quadctl.daemon import FlightDaemon
    from tests.conftest import DEFAULT_CONFIG

    async def three_logs() -> list[Path]:
        d = FlightDaemon(
            load_config(DEFAULT_CONFIG),
            socket_path=str(tmp_path / "unused.sock"),
            socket_group=None,
            log_dir=str(tmp_path / "logs"),
        )
        paths = []
        for _ in range(3):  # in well under a second: at least two share their stamp
            assert d.log.start(d.events) is None
            assert d.log.path is not None
            paths.append(d.log.path)
            d.event("test", message=str(d.log.path))
            d.close_log()  # returns at once; the writer finishes in the background
        for task in d._tasks:
            await task
        return paths

    paths = asyncio.run(three_logs())
    assert len(set(paths)) == 3
    stamps = [p.name.split("-")[1] + p.name.split("-")[2] for p in paths]
    assert len(set(stamps)) < 3, stamps  # the case that collided before
    for path in paths:
        log = read_log(path)
        assert log.complete, path
        assert [e["message"] for e in log.topic("/events") if e["kind"] == "test"][-1] == str(path)
