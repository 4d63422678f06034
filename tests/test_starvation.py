"""A daemon starved on purpose, for real: SIGSTOP bursts on the running process while it
holds under the paper's gust. It notices its own rate, says why, and lands; the
simulator's ground truth shows the vehicle never tipped over."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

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
