"""End to end over real UDP: upload, arm, take off, track the paper's circle under the gust
for 20 s, land, disarm — judged from the flight's MCAP alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from quadctl.config import load_config
from quadctl.daemon.flight import State
from quadctl.daemon.flightlog import STATE_INDEX
from quadctl.recorder import read_log
from quadctl.tools.summary import summarize
from tests.conftest import A_WHOLE_FLIGHT, DEFAULT_CONFIG

EXPECTED_TRANSITIONS = A_WHOLE_FLIGHT


def test_paper_circle_under_gust_end_to_end(circle_flights: dict[str, Path]) -> None:
    log_path = circle_flights["complete"]
    # The daemon has exited: its writer finished the file, so the seeking reader opens it.
    with open(log_path, "rb") as f:
        assert make_reader(f).get_summary() is not None
    log = read_log(log_path)
    assert log.complete
    s = summarize(log, skip_tracking_s=10.0)
    assert s.tracking_s >= 20.0
    # Measured 1.54–1.55 cm, idle and with a busy loop per core; 2.5 cm leaves real-time
    # scheduling 60 % and fails a controller or tick that tracks much worse.
    assert s.rms_err_m <= 0.025, s
    # Every tick is in the log, numbered without a gap (how many a second is a benchmark's
    # business: scripts/bench_loop.py).
    ticks = [t["tick"] for t in log.topic("/timing")]
    assert ticks == list(range(int(ticks[0]), int(ticks[0]) + len(ticks)))
    seen = [(e["from"], e["to"]) for e in s.transitions]
    for pair in EXPECTED_TRANSITIONS:
        assert pair in seen, (pair, seen)
    assert [seen.index(p) for p in EXPECTED_TRANSITIONS] == sorted(
        seen.index(p) for p in EXPECTED_TRANSITIONS
    )
    assert s.failsafes == []
    # The motors' safety rules, tick by tick: never above idle on the ground before the
    # take-off, and the minimum once disarmed. Each state must be in the log for the check to
    # mean anything (the log ends a few ticks after the disarm).
    motors = log.topic("/motors")
    timing = log.topic("/timing")
    n = min(len(motors), len(timing))
    states = np.array([t["state"] for t in timing[:n]])
    pwm = np.array([m["pwm_sent_us"] for m in motors[:n]])
    on_ground, disarmed = (
        pwm[states == STATE_INDEX[State.ARMED]],
        pwm[states == STATE_INDEX[State.DISARMED]],
    )
    assert len(on_ground) >= 1 and len(disarmed) >= 1, (len(on_ground), len(disarmed))
    idle_us = load_config(DEFAULT_CONFIG).daemon.flight.idle_pwm_us
    assert np.all(on_ground <= idle_us), on_ground.max()
    assert np.all(disarmed == 1000.0), disarmed
    assert log.metadata["quadctl"]["profile"] == "ardupilot-passthrough"
    assert "config.yaml" in log.attachments
