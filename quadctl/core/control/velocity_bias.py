"""Not in the paper: the velocity estimate's slow bias against the position's own rate.

The position law (position.py) damps with the measured velocity: e2 = ė1 + K1 e1. A
velocity estimate offset by a constant b from the rate of the position estimate (ArduCopter
SITL's EKF in a 3 m/s wind: 2.7 cm/s downwind, every flight) leaves a steady position error

    e1 = (K1 + K2) / (1 + K1 K2) · b

that no disturbance observer removes, since it is a sensor error and not a force. So the
velocity is corrected by b̂ = LPF(v) − LPF(ṗ) with a first-order low-pass of time constant τ,
where LPF(ṗ) = (p − p̄)/τ, the rate of the low-passed position. A velocity consistent with
the position gives b̂ → 0 at any frequency. τ of seconds leaves the law's dynamics (poles near
K1, K2) as the paper has them.
"""

from __future__ import annotations

import math

from quadctl.core.vec import ZERO3, Vec3


class VelocityBias:
    def __init__(self, tau_s: float, limit_m_s: float) -> None:
        self.tau_s = tau_s
        self.limit_m_s = limit_m_s  # |b̂| per axis never exceeds this
        self._t_s: float | None = None
        self._pos_lp: Vec3 = ZERO3
        self._vel_lp: Vec3 = ZERO3
        self._bias: Vec3 = ZERO3

    def reset(self) -> None:
        """Forget everything: b̂ = 0, and the next sample starts both filters."""
        self._t_s = None
        self._bias = ZERO3

    @property
    def bias(self) -> Vec3:
        return self._bias

    def update(self, t_s: float, pos_m: Vec3, vel_m_s: Vec3) -> Vec3:
        """b̂ after the sample measured at ``t_s`` (a repeated or older sample changes
        nothing)."""
        if self._t_s is None:
            # Both filters at rest on this sample: LPF(v) = 0 and LPF(ṗ) = (p − p̄)/τ = 0, so
            # b̂ is LPF(v − ṗ) from zero, whatever the vehicle is doing now.
            self._t_s, self._pos_lp, self._vel_lp = t_s, pos_m, ZERO3
            return self._bias
        dt = t_s - self._t_s
        if dt <= 0.0:
            return self._bias
        self._t_s = t_s
        a = 1.0 - math.exp(-dt / self.tau_s)
        p, v = self._pos_lp, self._vel_lp
        self._pos_lp = (p[0] + a * (pos_m[0] - p[0]), p[1] + a * (pos_m[1] - p[1]),
                        p[2] + a * (pos_m[2] - p[2]))  # fmt: skip
        self._vel_lp = (v[0] + a * (vel_m_s[0] - v[0]), v[1] + a * (vel_m_s[1] - v[1]),
                        v[2] + a * (vel_m_s[2] - v[2]))  # fmt: skip
        lim, tau = self.limit_m_s, self.tau_s
        self._bias = tuple(  # type: ignore[assignment]
            max(-lim, min(lim, self._vel_lp[i] - (pos_m[i] - self._pos_lp[i]) / tau))
            for i in range(3)
        )
        return self._bias
