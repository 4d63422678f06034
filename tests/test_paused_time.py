"""The listening clock behind the telemetry timeout: pauses of the loop leave ages alone
only for samples that came before the pause (times in s, exact: no arithmetic noise
beyond float addition of short decimals, compared to 1e-12)."""

from __future__ import annotations

import pytest

from quadctl.daemon import PausedTime


def test_a_pause_is_left_out_of_the_age_of_a_sample_that_came_before_it() -> None:
    p = PausedTime()
    p.tick(start_s=10.000, paused_s=0.0)
    assert p.age_s("att", 9.999, 10.000) == pytest.approx(0.001, abs=1e-12)
    # the next tick starts 0.124 s late (0.120 s beyond a period): nothing was heard
    p.tick(start_s=10.128, paused_s=0.120)
    assert p.age_s("att", 9.999, 10.128) == pytest.approx(0.009, abs=1e-12)
    # listening on, silence counts again, second for second
    p.tick(start_s=10.228, paused_s=0.0)
    assert p.age_s("att", 9.999, 10.228) == pytest.approx(0.109, abs=1e-12)


def test_a_sample_that_came_after_a_pause_gets_no_credit_from_it() -> None:
    p = PausedTime()
    p.tick(start_s=10.000, paused_s=0.120)
    # read in this tick's poll (after its start): the pause was before it
    assert p.age_s("pos", 10.001, 10.000) == pytest.approx(-0.001, abs=1e-12)
    p.tick(start_s=10.004, paused_s=0.0)
    assert p.age_s("pos", 10.001, 10.104) == pytest.approx(0.103, abs=1e-12)


def test_each_stream_keeps_its_own_account() -> None:
    p = PausedTime()
    p.tick(start_s=1.0, paused_s=0.0)
    p.age_s("att", 0.999, 1.0)
    p.tick(start_s=1.2, paused_s=0.196)
    # attitude came before the pause; position arrives during this tick, after it
    assert p.age_s("att", 0.999, 1.2) == pytest.approx(0.005, abs=1e-12)
    assert p.age_s("pos", 1.2005, 1.2) == pytest.approx(-0.0005, abs=1e-12)
