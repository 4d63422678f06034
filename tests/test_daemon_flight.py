"""End to end over real UDP: upload, arm, take off, track the paper's circle under the gust
for 20 s, land, disarm — judged from the flight's MCAP alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from quadctl.recorder import read_log
from quadctl.summary import summarize
from tests.rig import rig

RATE_HZ = 250.0
EXPECTED_TRANSITIONS = [
    ("ready", "armed"),
    ("armed", "takeoff"),
    ("takeoff", "hold"),
    ("hold", "tracking"),
    ("tracking", "hold"),
    ("hold", "landing"),
    ("landing", "disarmed"),
]


def test_paper_circle_under_gust_end_to_end(tmp_path: Path) -> None:
    with rig(tmp_path, "--gust", "paper") as r:
        log_path = r.fly_to_hold()
        circle = {
            "trajectory": {"type": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 0.5,
                           "period_s": 40.0, "duration_s": 22.0}
        }  # fmt: skip
        assert r.upload(circle, "paper circle")["ok"]
        start = r.ok("start")
        r.wait_state({"hold"}, start["duration_s"] + 10)
        r.ok("land")
        r.wait_state({"disarmed", "ready"}, 30)
    # The daemon has exited: its writer finished the file, so the seeking reader opens it.
    with open(log_path, "rb") as f:
        assert make_reader(f).get_summary() is not None
    log = read_log(log_path)
    assert log.complete
    s = summarize(log, skip_tracking_s=10.0)
    assert s.tracking_s >= 20.0
    assert s.rms_err_m <= 0.05, s
    # Ticks logged = rate × duration within 1 %.
    assert abs(s.ticks - (RATE_HZ * s.duration_s + 1)) <= 0.01 * RATE_HZ * s.duration_s, s
    seen = [(e["from"], e["to"]) for e in s.transitions]
    for pair in EXPECTED_TRANSITIONS:
        assert pair in seen, (pair, seen)
    assert [seen.index(p) for p in EXPECTED_TRANSITIONS] == sorted(
        seen.index(p) for p in EXPECTED_TRANSITIONS
    )
    assert s.failsafes == []
    # Every tick before arming and after disarming sent the motor minimum.
    motors = log.topic("/motors")
    timing = log.topic("/timing")
    states = np.array([t["state"] for t in timing[: len(motors)]])
    pwm = np.array([m["pwm_sent_us"] for m in motors[: len(states)]])
    disarmed_idx = 9  # State.DISARMED's index in the log
    assert np.all(pwm[states == disarmed_idx] == 1000.0)
    assert log.metadata["quadctl"]["profile"] == "ardupilot-passthrough"
    assert "config.yaml" in log.attachments
