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


def test_a_daemon_stopped_in_bursts_hands_over_instead_of_flipping(tmp_path: Path) -> None:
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
    assert first["reason"].startswith("control loop starved"), failsafes
    assert first["action"] == "handover", failsafes  # the autopilot's failover lands it
    with truth.open("rb") as f:
        records = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages()]
    tilts = [_tilt_deg(rec["quat_wxyz"]) for rec in records]
    # The gust alone tilts the vehicle ~37° (37.5° measured here, starved); the starved demo
    # reached 76°. 45° is a starved loop flying measurably worse than a healthy one.
    assert max(tilts) < 45.0, max(tilts)
    assert records[-1]["on_ground"] and not records[-1]["armed"]


QUOTA_US, PERIOD_US = 2_000, 25_000  # 8 % of one CPU (quotas start at 1 ms); it needs ~14 %


def _cgroup_mounts() -> list[tuple[str, Path]]:
    """(type, mount point) of each cgroup hierarchy with the cpu controller: cgroup v1's
    ``cpu`` (``cpu.cfs_quota_us``) or a cgroup2 whose root offers ``cpu`` (``cpu.max``)."""
    found = []
    for line in Path("/proc/self/mounts").read_text().splitlines():
        _, where, fstype, options, *_ = line.split()
        if fstype == "cgroup" and "cpu" in options.split(","):
            found.append(("v1", Path(where)))
        elif fstype == "cgroup2":
            controllers = Path(where) / "cgroup.controllers"
            with contextlib.suppress(OSError):
                if "cpu" in controllers.read_text().split():
                    found.append(("v2", Path(where)))
    return found


@contextlib.contextmanager
def cpu_quota(name: str) -> Iterator[Path]:
    """A cgroup (its directory) that holds what is moved into it to QUOTA_US of every
    PERIOD_US; its parent is the root group. Skips (saying why) where no cgroup hierarchy with the cpu controller
    is writable: no root, or a container without one."""
    mounts = _cgroup_mounts()
    if not mounts:
        pytest.skip("no cgroup v1 cpu controller and no cgroup2 offering cpu is mounted here")
    kind, root = mounts[0]
    group = root / name
    try:
        group.mkdir()
    except OSError as exc:
        pytest.skip(f"cannot create a cgroup ({kind}) under {root}: {exc}")
    try:
        if kind == "v1":
            (group / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (group / "cpu.cfs_quota_us").write_text(str(QUOTA_US))
        else:
            # The controller must be enabled for the root's children (systemd usually has it).
            subtree = root / "cgroup.subtree_control"
            if "cpu" not in subtree.read_text().split():
                subtree.write_text("+cpu")
            (group / "cpu.max").write_text(f"{QUOTA_US} {PERIOD_US}")
    except OSError:
        group.rmdir()
        raise
    try:
        yield group
    finally:
        for pid in (group / "cgroup.procs").read_text().split():  # back to the root group
            with contextlib.suppress(OSError):
                (root / "cgroup.procs").write_text(pid)
        group.rmdir()


def test_a_daemon_held_to_a_cpu_quota_hands_over(tmp_path: Path) -> None:
    """A machine too slow for the loop, for real: the daemon (at normal priority: the kernel
    keeps real-time tasks out of a CFS quota) moved into a cgroup (v1 or v2) that lets it
    8 % of a CPU in hold. It hands the vehicle to the autopilot's failover, saying why."""
    with cpu_quota(f"quadctl-test-{os.getpid()}") as group, rig(tmp_path, realtime=False) as r:
        log_path = r.fly_to_hold()
        (group / "cgroup.procs").write_text(str(r.daemon.pid))
        r.wait_state({"ready", "disarmed"}, 40.0)
        (group.parent / "cgroup.procs").write_text(str(r.daemon.pid))  # its full CPU to stop
    failsafes = [e for e in read_log(log_path).topic("/events") if e["kind"] == "failsafe"]
    assert failsafes and failsafes[0]["reason"].startswith("control loop starved"), failsafes
    assert failsafes[0]["action"] == "handover"
