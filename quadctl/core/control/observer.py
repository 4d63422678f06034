"""The nonlinear disturbance observer of eq. 6 (Yang et al.), one per subsystem.

For a subsystem ẍ = a(x, u) + d with a known model acceleration a:

    ż = −L z − L (L ẋ + a)        d̂ = z + L ẋ         ⇒   d/dt d̂ = −L (d̂ − d)

(Proposition 1; 6b with ``+ U_Θ``, see control-law.md). The linear ODE in z is
discretized exactly over the interval between two measurements of ẋ, for a forcing
w = L ẋ + a held at its interval average: ẋ is taken as the trapezoid of its two
measurements and a as its mean over the interval, which the caller computes from the
inputs actually applied (see ``controller.py``). A forward-Euler or start-of-interval
hold would bias d̂ by about (L dt / 2)·ẍ.

On a real link the interval is the time between two samples, not a loop period. A tick
with no new sample must not integrate (``update`` with dt = 0 holds d̂); integrating
over the wrong length, or with the wrong input, steps d̂ by about L·ẍ·δt, which the
attitude law passes straight to the motors. After a gap too long for a held forcing to
mean anything (an outage), ``resume`` restarts at the new measurement and keeps d̂.
"""

from __future__ import annotations

import math

from quadctl.core.vec import ZERO3, Vec3


class DisturbanceObserver:
    def __init__(self, gain_1_s: Vec3) -> None:
        self.gain_1_s = gain_1_s
        self._z: Vec3 = ZERO3
        self._rate_start: Vec3 = ZERO3
        self._decay_dt = -1.0
        self._decay: Vec3 = (1.0, 1.0, 1.0)
        self._estimate: Vec3 = ZERO3
        self._slope: Vec3 = ZERO3  # d̂'s change over the last interval, per second

    def reset(self, rate: Vec3) -> None:
        """Start with d̂ = 0 at the measured rate ẋ."""
        self._estimate = ZERO3
        self.resume(rate)

    def _rebase(self, rate: Vec3) -> None:
        """z for the current d̂ at ẋ = ``rate`` and the current L (d̂ = z + L ẋ)."""
        d = self._estimate
        lx, ly, lz = self.gain_1_s
        self._z = (d[0] - lx * rate[0], d[1] - ly * rate[1], d[2] - lz * rate[2])

    def resume(self, rate: Vec3) -> Vec3:
        """Restart the integration at ẋ = ``rate`` keeping the current d̂; return d̂."""
        self._rebase(rate)
        self._rate_start = rate
        self._slope = ZERO3
        return self._estimate

    def set_gain(self, gain_1_s: Vec3) -> None:
        """A new L with d̂ unchanged: z re-based on the last measured rate."""
        if gain_1_s == self.gain_1_s:
            return
        self.gain_1_s = gain_1_s
        self._rebase(self._rate_start)
        self._decay_dt = -1.0  # the decay factors were L's

    @property
    def estimate(self) -> Vec3:
        """d̂ at the last measurement."""
        return self._estimate

    def extrapolate(self, age_s: float) -> Vec3:
        """d̂ carried ``age_s`` past the last measurement along its last interval's slope."""
        d, k = self._estimate, self._slope
        return (d[0] + age_s * k[0], d[1] + age_s * k[1], d[2] + age_s * k[2])

    def update(self, rate: Vec3, accel_mean: Vec3, dt_s: float) -> Vec3:
        """Integrate over the ``dt_s`` since the last measurement; return d̂ now.

        ``accel_mean`` is the known model acceleration averaged over that interval.
        ``dt_s`` ≤ 0 (no new measurement) leaves everything as it is and returns d̂.
        """
        if dt_s <= 0.0:
            return self._estimate
        if dt_s != self._decay_dt:
            self._decay = tuple(math.exp(-g * dt_s) for g in self.gain_1_s)  # type: ignore[assignment]
            self._decay_dt = dt_s
        # Per axis (unrolled: this runs twice a tick): w = L·(ẋ trapezoid) + mean a, and
        # ż = −L(z + w) with w held: z(t+dt) = −w + e^(−L dt) (z + w).
        lx, ly, lz = self.gain_1_s
        ex, ey, ez = self._decay
        r0, r1 = self._rate_start, rate
        zx, zy, zz = self._z
        wx = lx * 0.5 * (r0[0] + r1[0]) + accel_mean[0]
        wy = ly * 0.5 * (r0[1] + r1[1]) + accel_mean[1]
        wz = lz * 0.5 * (r0[2] + r1[2]) + accel_mean[2]
        zx, zy, zz = -wx + ex * (zx + wx), -wy + ey * (zy + wy), -wz + ez * (zz + wz)
        self._z = (zx, zy, zz)
        self._rate_start = rate
        new = (zx + lx * rate[0], zy + ly * rate[1], zz + lz * rate[2])
        old = self._estimate
        inv = 1.0 / dt_s
        self._slope = ((new[0] - old[0]) * inv, (new[1] - old[1]) * inv, (new[2] - old[2]) * inv)
        self._estimate = new
        return new
