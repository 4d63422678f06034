"""The motors' commands watched in flight (quadctl.daemon.motors): chatter and saturation
are reported once when they set in and once when they end, judged over full windows."""

from __future__ import annotations

import math

from quadctl.daemon.motors import AT_LIMIT_LIMIT, STEP_RMS_LIMIT_US, WINDOW_S, MotorWatch

PERIOD_S = 0.004


def _fly(watch: MotorWatch, t0: float, seconds: float, pwm: object) -> list[tuple[float, str]]:
    """Feed ``pwm(k)`` for ``seconds`` of ticks; the messages with their times."""
    said = []
    for k in range(round(seconds / PERIOD_S)):
        t = t0 + k * PERIOD_S
        if (m := watch.tick(t, pwm(k))) is not None:  # type: ignore[operator]
            said.append((t, m))
    return said


def test_smooth_commands_are_not_reported() -> None:
    watch = MotorWatch(1000.0, 2000.0)
    # a slow sine of 50 us: steps of ~0.8 us
    said = _fly(watch, 0.0, 5.0, lambda k: (1500 + 50 * math.sin(k * PERIOD_S * 2),) * 4)
    assert said == [] and not watch.reporting
    assert watch.step_rms_us < 1.0 and watch.at_limit_fraction == 0.0


def test_chatter_is_reported_after_a_full_window_then_its_end() -> None:
    watch = MotorWatch(1000.0, 2000.0)
    # ±75 us every tick: a step of 150 us, above the limit
    said = _fly(watch, 0.0, 3.0, lambda k: (1500 + (75 if k % 2 else -75),) * 4)
    ((t, message),) = said
    assert WINDOW_S <= t < WINDOW_S + 2 * PERIOD_S  # not before a whole window, then at once
    assert message.startswith("motor commands chattering or saturated: PWM step RMS 150 us")
    assert watch.status() == {"chattering": True, "step_rms_us": 150.0, "at_limit_fraction": 0.0}
    said = _fly(watch, 3.0, 2.0, lambda k: (1500.0,) * 4)
    ((t, message),) = said
    assert 3.0 < t <= 3.0 + WINDOW_S  # once the window no longer holds enough of the chatter
    assert message.startswith("motor commands settled:")
    assert not watch.reporting


def test_a_motor_at_its_limit_on_a_third_of_the_ticks_is_reported() -> None:
    watch = MotorWatch(1000.0, 2000.0)
    # motor 1 pinned at the top on 2 ticks in 5 (40 %), smooth otherwise
    said = _fly(watch, 0.0, 2.0, lambda k: (2000.0 if k % 5 < 2 else 1990.0, 1500, 1500, 1500))
    assert len(said) == 1 and watch.at_limit_fraction > AT_LIMIT_LIMIT
    assert watch.step_rms_us < STEP_RMS_LIMIT_US  # the saturation alone says it


def test_a_restart_forgets_the_window() -> None:
    watch = MotorWatch(1000.0, 2000.0)
    _fly(watch, 0.0, 2.0, lambda k: (1500 + (75 if k % 2 else -75),) * 4)
    assert watch.reporting
    watch.restart()  # landed, or a new flight
    assert watch.status() == {"chattering": False, "step_rms_us": None, "at_limit_fraction": None}
    assert _fly(watch, 10.0, 0.5, lambda k: (1500 + (75 if k % 2 else -75),) * 4) == []
