"""The listening clock behind the telemetry timeout (``PausedTime``): a gap between tick
starts beyond one period is a pause, left out of the ages of samples that came before it.
Times in s; the expected values are sums of short decimals, compared to 1e-9."""

from __future__ import annotations

import pytest

from quadctl.daemon import PausedTime

PERIOD_S = 0.004


def test_a_late_tick_leaves_the_pause_out_of_an_older_sample_only() -> None:
    p = PausedTime(PERIOD_S)
    assert p.tick(10.000) == 0.0  # the first tick has nothing to compare with
    assert p.age_s("att", 9.999, 10.000) == pytest.approx(0.001, abs=1e-9)
    # the next tick, due at 10.004, starts at 10.128: 0.124 s without a tick
    assert p.tick(10.128) == pytest.approx(0.124, abs=1e-9)
    assert p.age_s("att", 9.999, 10.128) == pytest.approx(0.005, abs=1e-9)
    # a sample that came between the last tick and its successor's due time: before the
    # pause, so credited; listening on, silence counts again, second for second
    assert p.age_s("pos", 10.003, 10.128) == pytest.approx(0.001, abs=1e-9)
    p.tick(10.132)
    assert p.age_s("att", 9.999, 10.232) == pytest.approx(0.109, abs=1e-9)


def test_a_tick_that_never_finished_in_time_counts_as_a_pause_too() -> None:
    # Stopped inside tick 1 (after its poll): it ends 0.25 s later and the loop, skipping
    # the missed ticks, starts tick 2 on the grid, on time. The gap is the pause.
    p = PausedTime(PERIOD_S)
    p.tick(5.000)
    assert p.age_s("att", 4.999, 5.000) == pytest.approx(0.001, abs=1e-9)
    assert p.tick(5.256) == pytest.approx(0.252, abs=1e-9)
    assert p.age_s("att", 4.999, 5.256) == pytest.approx(0.005, abs=1e-9)


def test_a_sample_that_came_after_the_pause_gets_no_credit_from_it() -> None:
    p = PausedTime(PERIOD_S)
    p.tick(10.000)
    p.tick(10.124)  # 0.120 s paused, from 10.004 at the latest
    # read by the event loop on waking, just before this tick, or in its own poll
    assert p.age_s("att", 10.1235, 10.124) == pytest.approx(0.0005, abs=1e-9)
    assert p.age_s("pos", 10.1245, 10.124) == pytest.approx(-0.0005, abs=1e-9)
    p.tick(10.128)
    assert p.age_s("att", 10.1235, 10.2235) == pytest.approx(0.1, abs=1e-9)
