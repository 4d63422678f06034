"""The flight summary's view of tick on arrival: which ticks the telemetry drove."""

from __future__ import annotations

import numpy as np

from quadctl.tools.summary import following_telemetry


def test_the_ticks_between_a_telemetry_event_and_a_clock_event_follow_the_telemetry() -> None:
    """From each ``loop`` event with ``driven_by`` "telemetry" to the next with "clock":
    the ticks that start in between followed the arrivals; before the first, after the
    clock took over, and across events of other kinds (a stall's ``loop`` event has no
    ``driven_by``) nothing changes. An open interval runs to the end of the log."""
    t_s = np.arange(0.0, 10.0, 0.5)
    events = [
        {"kind": "transition", "t_s": 0.2, "from": "ready", "to": "armed"},
        {"kind": "loop", "t_s": 1.1, "driven_by": "telemetry"},
        {"kind": "loop", "t_s": 2.0, "reason": "no tick for 120 ms"},  # a stall: no driver
        {"kind": "loop", "t_s": 3.1, "driven_by": "clock"},
        {"kind": "loop", "t_s": 6.9, "driven_by": "telemetry"},
    ]
    following = following_telemetry(t_s, events)
    expected = ((t_s > 1.1) & (t_s < 3.1)) | (t_s > 6.9)
    assert np.array_equal(following, expected), t_s[following ^ expected]


def test_a_flight_on_the_loops_own_clock_has_no_following_tick() -> None:
    t_s = np.arange(0.0, 5.0, 0.004)
    events = [{"kind": "loop", "t_s": 1.5, "driven_by": "clock"}]
    assert not following_telemetry(t_s, events).any()
    assert not following_telemetry(t_s, []).any()
