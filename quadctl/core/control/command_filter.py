"""Second-order command filter for the attitude references φ_r, θ_r (paper's ref. [15]).

    ẍ_f = ω² (u − x_f) − 2 ω ẋ_f          (critically damped, ω = bandwidth)

gives Θ_r, Θ̇_r and Θ̈_r without differentiating the position loop's output. It is
discretized exactly for u held over the tick, so it is stable at any ω·dt:

    (x_f − u, ẋ_f)(t + dt) = e^(−ω dt) [[1 + ω dt, dt], [−ω² dt, 1 − ω dt]] (x_f − u, ẋ_f)(t)
"""

from __future__ import annotations

import math


class CommandFilter:
    def __init__(self, bandwidth_rad_s: float, n: int) -> None:
        self.bandwidth_rad_s = bandwidth_rad_s
        self.value = [0.0] * n
        self.rate = [0.0] * n
        self._dt = -1.0
        self._m = (1.0, 0.0, 0.0, 1.0)

    def set_bandwidth(self, bandwidth_rad_s: float) -> None:
        """A new ω from the next update on; the state (value, rate) carries over."""
        if bandwidth_rad_s != self.bandwidth_rad_s:
            self.bandwidth_rad_s = bandwidth_rad_s
            self._dt = -1.0  # the transition matrix was the old ω's

    def reset(self, value: list[float]) -> None:
        self.value = list(value)
        self.rate = [0.0] * len(value)

    def update(
        self, command: list[float], dt_s: float
    ) -> tuple[list[float], list[float], list[float]]:
        """Advance by dt toward ``command``; return (value, rate, acceleration)."""
        w = self.bandwidth_rad_s
        if dt_s != self._dt:
            e = math.exp(-w * dt_s)
            self._m = (e * (1 + w * dt_s), e * dt_s, -e * w * w * dt_s, e * (1 - w * dt_s))
            self._dt = dt_s
        m00, m01, m10, m11 = self._m
        acc = []
        for i, u in enumerate(command):
            err = self.value[i] - u
            rate = self.rate[i]
            err, rate = m00 * err + m01 * rate, m10 * err + m11 * rate
            self.value[i] = u + err
            self.rate[i] = rate
            acc.append(-w * w * err - 2.0 * w * rate)
        return list(self.value), list(self.rate), acc
