"""The motors' commands watched in flight: chatter and saturation, reported before they tip
the vehicle over.

Noisy telemetry passed through stiff laws makes the commands jump from tick to tick
(the realistic-vehicle sweep, ``quadctl sweep --envelope``: 174–485 µs of PWM step RMS at
80–144 single-tick spikes a second with 2–5 mm of EKF noise); with motor lag on top the
mixer then sits at its limits on most ticks and the attitude is lost within seconds. Motors
driven like that heat, wear and shake the EKF that feeds the loop. Over each
``WINDOW_S`` of flight the monitor measures the RMS of the tick-to-tick step (all motors)
and the fraction of ticks with a motor at its minimum or maximum; either above its
threshold for a whole window is a condition the daemon reports (an event, and ``status``),
once when it starts and once when it ends. It is not a failsafe: the tilt rule acts when
the vehicle is lost; this says early that the gains or the vehicle need attention.

Pure: it is fed each flying tick's time and pulse widths.
"""

from __future__ import annotations

import math
from collections import deque

WINDOW_S = 1.0
# A quiet EKF on a real vehicle flies at ≤ 20 µs (issue 22's goal; the shipped gains: 2–30 µs
# without noise); 100 µs is five times that, and below every chattering flight measured.
STEP_RMS_LIMIT_US = 100.0
# A motor at a limit on this share of the ticks: the mixer no longer has authority to spare.
AT_LIMIT_LIMIT = 0.3


class MotorWatch:
    def __init__(self, pwm_min_us: float, pwm_max_us: float) -> None:
        self.pwm_min_us = pwm_min_us
        self.pwm_max_us = pwm_max_us
        self._ticks: deque[tuple[float, float, bool]] = deque()  # (s, mean step², at a limit)
        self._step_sq_sum = 0.0
        self._at_limit = 0
        self._last: tuple[float, ...] | None = None
        self._since_s: float | None = None
        self.reporting = False  # the condition holds now (reported, not yet over)
        self.step_rms_us = math.nan
        self.at_limit_fraction = math.nan

    def restart(self) -> None:
        """Not flying (or a new flight): the next window starts afresh."""
        self._ticks.clear()
        self._step_sq_sum, self._at_limit = 0.0, 0
        self._last = self._since_s = None
        self.step_rms_us = self.at_limit_fraction = math.nan
        self.reporting = False

    def tick(self, now_s: float, pwm_us: tuple[float, ...]) -> str | None:
        """A flying tick's commands; returns a message when the condition starts or ends."""
        if self._last is not None:
            step_sq = sum((a - b) ** 2 for a, b in zip(pwm_us, self._last, strict=True))
            at_limit = any(p <= self.pwm_min_us or p >= self.pwm_max_us for p in pwm_us)
            self._ticks.append((now_s, step_sq / len(pwm_us), at_limit))
            self._step_sq_sum += step_sq / len(pwm_us)
            self._at_limit += at_limit
        self._last = pwm_us
        while self._ticks and self._ticks[0][0] <= now_s - WINDOW_S:
            _, sq, lim = self._ticks.popleft()
            self._step_sq_sum -= sq
            self._at_limit -= lim
        if self._since_s is None:
            self._since_s = now_s
        if now_s - self._since_s < WINDOW_S or not self._ticks:
            return None  # a window must be full before it is judged
        n = len(self._ticks)
        self.step_rms_us = math.sqrt(max(self._step_sq_sum, 0.0) / n)
        self.at_limit_fraction = self._at_limit / n
        bad = self.step_rms_us > STEP_RMS_LIMIT_US or self.at_limit_fraction > AT_LIMIT_LIMIT
        if bad == self.reporting:
            return None
        self.reporting = bad
        numbers = (
            f"PWM step RMS {self.step_rms_us:.0f} us, a motor at its limit on "
            f"{self.at_limit_fraction:.0%} of the ticks over the last {WINDOW_S:g} s"
        )
        if bad:
            return (
                f"motor commands chattering or saturated: {numbers} (limits "
                f"{STEP_RMS_LIMIT_US:g} us, {AT_LIMIT_LIMIT:.0%}): noisy telemetry, motor lag "
                "or gains too stiff for this vehicle"
            )
        return f"motor commands settled: {numbers}"

    def status(self) -> dict[str, float | bool | None]:
        def finite(x: float) -> float | None:
            return round(x, 3) if math.isfinite(x) else None

        return {
            "chattering": self.reporting,
            "step_rms_us": finite(self.step_rms_us),
            "at_limit_fraction": finite(self.at_limit_fraction),
        }
