"""The nonlinear disturbance observer of eq. 6 (Yang et al.), one per subsystem.

For a subsystem ẍ = a(x, u) + d with a known model acceleration a:

    ż = −L z − L (L ẋ + a)        d̂ = z + L ẋ         ⇒   d/dt d̂ = −L (d̂ − d)

(Proposition 1; 6b with ``+ U_Θ``, see control-law.md). The linear ODE in z is
discretized exactly for a forcing w = L ẋ + a held at its interval average: ẋ and a are
taken as the trapezoid of their values at the start and the end of the interval. A
forward-Euler or start-of-interval hold would bias d̂ by about (L dt / 2)·ẍ.
"""

from __future__ import annotations

import math

from quadctl.core.vec import ZERO3, Vec3


class DisturbanceObserver:
    def __init__(self, gain_1_s: Vec3) -> None:
        self.gain_1_s = gain_1_s
        self._z: Vec3 = ZERO3
        self._rate_start: Vec3 = ZERO3
        self._accel_start: Vec3 = ZERO3
        self._decay_dt = -1.0
        self._decay: Vec3 = (1.0, 1.0, 1.0)

    def reset(self, rate: Vec3, accel_known: Vec3) -> None:
        """Start with d̂ = 0 at the given rate ẋ and the model acceleration now applied."""
        lx, ly, lz = self.gain_1_s
        self._z = (-lx * rate[0], -ly * rate[1], -lz * rate[2])
        self._rate_start = rate
        self._accel_start = accel_known

    def update(self, rate: Vec3, accel_known: Vec3, dt_s: float) -> Vec3:
        """Integrate over the interval that ends now; return d̂ at its end.

        ``accel_known`` is the model acceleration at the current state under the input
        that was applied during the interval (not the one about to be computed).
        """
        if dt_s != self._decay_dt:
            self._decay = tuple(math.exp(-g * dt_s) for g in self.gain_1_s)  # type: ignore[assignment]
            self._decay_dt = dt_s
        out = []
        for i in range(3):
            gain = self.gain_1_s[i]
            w = gain * 0.5 * (self._rate_start[i] + rate[i]) + 0.5 * (
                self._accel_start[i] + accel_known[i]
            )
            # ż = −L(z + w), w held: z(t+dt) = −w + e^(−L dt) (z + w).
            out.append(-w + self._decay[i] * (self._z[i] + w))
        self._z = (out[0], out[1], out[2])
        self._rate_start = rate
        lx, ly, lz = self.gain_1_s
        return (out[0] + lx * rate[0], out[1] + ly * rate[1], out[2] + lz * rate[2])

    def begin_interval(self, accel_known: Vec3) -> None:
        """Record the model acceleration under the input just decided (next interval's start)."""
        self._accel_start = accel_known
