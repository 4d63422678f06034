"""A daemon starved on purpose, for real: SIGSTOP bursts on the running process, and a
CPU quota smaller than the loop needs. It notices its own rate, says why, and lands; the
simulator's ground truth shows the vehicle never tipped over."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from quadctl.recorder import read_log
from tests.rig import rig

STOPPED_S, RUNNING_S = 0.012, 0.008  # stopped 60 % of the time: ~100 of its 250 Hz


def _tilt_deg(quat_wxyz: list[float]) -> float:
    _, x, y, _ = quat_wxyz
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # the body z axis against the vertical
    return math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))


def test_a_daemon_stopped_in_bursts_lands_instead_of_flipping(tmp_path: Path) -> None:
    truth = tmp_path / "truth.mcap"
    with rig(tmp_path, "--gust", "paper", "--truth-mcap", str(truth)) as r:
        log_path = r.fly_to_hold()
        stop = threading.Event()

        def bursts() -> None:
            while not stop.is_set():
                os.kill(r.daemon.pid, signal.SIGSTOP)
                time.sleep(STOPPED_S)
                os.kill(r.daemon.pid, signal.SIGCONT)
                time.sleep(RUNNING_S)

        starver = threading.Thread(target=bursts, daemon=True)
        starver.start()
        try:
            # Its status answers between the bursts; what it does is in its log.
            r.wait_state({"ready", "disarmed"}, 30.0)
        finally:
            stop.set()
            starver.join()
            with contextlib.suppress(ProcessLookupError):
                os.kill(r.daemon.pid, signal.SIGCONT)
    failsafes = [e for e in read_log(log_path).topic("/events") if e["kind"] == "failsafe"]
    assert failsafes, "no failsafe"
    first = failsafes[0]
    assert first["reason"].startswith("control loop starved") and first["action"] == "land", (
        failsafes
    )
    with truth.open("rb") as f:
        records = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages()]
    tilts = [_tilt_deg(rec["quat_wxyz"]) for rec in records]
    # The gust alone tilts the vehicle ~37°; the starved demo reached 76°.
    assert max(tilts) < 50.0, max(tilts)
    assert records[-1]["on_ground"] and not records[-1]["armed"]


CPU_CGROUP = Path("/sys/fs/cgroup/cpu")  # cgroup v1's cpu controller
QUOTA_US, PERIOD_US = 2_000, 25_000  # 8 % of one CPU (quotas start at 1 ms); it needs ~14 %


@contextlib.contextmanager
def cpu_quota(name: str) -> Iterator[Path]:
    group = CPU_CGROUP / name
    try:
        group.mkdir()
    except OSError as exc:
        pytest.skip(f"no writable cgroup v1 cpu controller here: {exc}")
    try:
        (group / "cpu.cfs_period_us").write_text(str(PERIOD_US))
        (group / "cpu.cfs_quota_us").write_text(str(QUOTA_US))
    except OSError:
        group.rmdir()
        raise
    try:
        yield group
    finally:
        for pid in (group / "cgroup.procs").read_text().split():  # back to the root group
            with contextlib.suppress(OSError):
                (CPU_CGROUP / "cgroup.procs").write_text(pid)
        group.rmdir()


def test_a_daemon_held_to_a_cpu_quota_lands(tmp_path: Path) -> None:
    """A machine too slow for the loop, for real: the daemon (at normal priority: the kernel
    keeps real-time tasks out of a CFS quota) moved into a cgroup that lets it 8 % of a CPU
    in hold. It lands, saying why."""
    with cpu_quota(f"quadctl-test-{os.getpid()}") as group, rig(tmp_path, realtime=False) as r:
        log_path = r.fly_to_hold()
        (group / "cgroup.procs").write_text(str(r.daemon.pid))
        r.wait_state({"ready", "disarmed"}, 40.0)
        (CPU_CGROUP / "cgroup.procs").write_text(str(r.daemon.pid))
    failsafes = [e for e in read_log(log_path).topic("/events") if e["kind"] == "failsafe"]
    assert failsafes and failsafes[0]["reason"].startswith("control loop starved"), failsafes
    assert failsafes[0]["action"] == "land"
