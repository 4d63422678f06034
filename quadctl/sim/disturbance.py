"""Disturbance models for the plant: the paper's gust, constant wind, turbulence.

Each returns additive accelerations (d_p in m/s², world frame; d_Θ in rad/s² on the
Euler angles), as in the model ``p̈ = … + d_p``, ``Θ̈ = … + d_Θ``. The paper's gust is
given that way (its "N" and "N m" are applied as accelerations, see control-law.md);
wind acts through linear drag on the air-relative velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from quadctl.core.vec import ZERO3, Vec3


class Disturbance(Protocol):
    def advance(self, t_s: float, dt_s: float) -> None:
        """Move random processes forward by one plant step (called once per step)."""
        ...

    def accel(self, t_s: float, vel_m_s: Vec3) -> tuple[Vec3, Vec3]:
        """(d_p, d_Θ) at time t for a vehicle moving at ``vel_m_s`` (world)."""
        ...


class NoDisturbance:
    def advance(self, t_s: float, dt_s: float) -> None:
        pass

    def accel(self, t_s: float, vel_m_s: Vec3) -> tuple[Vec3, Vec3]:
        return ZERO3, ZERO3


class PaperGust:
    """Sec. VII's gust.

    d_p = [1.5 + 2.5 sin 4t, 1.5 + 2.5 sin 4t, 1.5], d_Θ = [2.5 sin 4t, sin 0.1t, sin 0.1t].
    """

    def advance(self, t_s: float, dt_s: float) -> None:
        pass

    def accel(self, t_s: float, vel_m_s: Vec3) -> tuple[Vec3, Vec3]:
        s4 = math.sin(4.0 * t_s)
        s01 = math.sin(0.1 * t_s)
        dxy = 1.5 + 2.5 * s4
        return (dxy, dxy, 1.5), (2.5 * s4, s01, s01)


@dataclass
class Turbulence:
    """Per-axis first-order Gauss–Markov gusts (the first-order form of the Dryden model).

    Each axis has a stationary standard deviation ``sigma_m_s`` and a correlation time
    ``length_scale_m / airspeed_m_s``; the discrete update is exact for that process, so
    the statistics do not depend on the plant step.
    """

    sigma_m_s: Vec3
    length_scale_m: Vec3 = (200.0, 200.0, 50.0)
    airspeed_m_s: float = 3.0
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._block: list[float] = []
        self._value = [
            s * float(n) for s, n in zip(self.sigma_m_s, self._rng.standard_normal(3), strict=True)
        ]
        self._dt = -1.0
        self._a = (1.0, 1.0, 1.0)
        self._b = (0.0, 0.0, 0.0)

    def _normal(self) -> float:
        if not self._block:
            self._block = self._rng.standard_normal(3 * 4096).tolist()
        return self._block.pop()

    def advance(self, dt_s: float) -> None:
        if dt_s != self._dt:
            a = [math.exp(-dt_s * self.airspeed_m_s / ell) for ell in self.length_scale_m]
            self._a = (a[0], a[1], a[2])
            self._b = tuple(
                s * math.sqrt(1 - ai * ai) for s, ai in zip(self.sigma_m_s, a, strict=True)
            )  # type: ignore[assignment]
            self._dt = dt_s
        for i in range(3):
            self._value[i] = self._a[i] * self._value[i] + self._b[i] * self._normal()

    @property
    def value_m_s(self) -> Vec3:
        return (self._value[0], self._value[1], self._value[2])


class Wind:
    """Mean wind plus optional turbulence, acting by linear drag: d_p = −(k/m)(v − w)."""

    def __init__(
        self,
        mean_m_s: Vec3,
        drag_n_per_m_s: float,
        mass_kg: float,
        turbulence: Turbulence | None = None,
    ) -> None:
        self.mean_m_s = mean_m_s
        self.turbulence = turbulence
        self.k_per_kg = drag_n_per_m_s / mass_kg

    def wind_m_s(self) -> Vec3:
        if self.turbulence is None:
            return self.mean_m_s
        t = self.turbulence.value_m_s
        m = self.mean_m_s
        return (m[0] + t[0], m[1] + t[1], m[2] + t[2])

    def advance(self, t_s: float, dt_s: float) -> None:
        if self.turbulence is not None:
            self.turbulence.advance(dt_s)

    def accel(self, t_s: float, vel_m_s: Vec3) -> tuple[Vec3, Vec3]:
        w = self.wind_m_s()
        k = self.k_per_kg
        return (
            (-k * (vel_m_s[0] - w[0]), -k * (vel_m_s[1] - w[1]), -k * (vel_m_s[2] - w[2])),
            ZERO3,
        )


class Combined:
    """The sum of several disturbances."""

    def __init__(self, parts: list[Disturbance]) -> None:
        self.parts = parts

    def advance(self, t_s: float, dt_s: float) -> None:
        for p in self.parts:
            p.advance(t_s, dt_s)

    def accel(self, t_s: float, vel_m_s: Vec3) -> tuple[Vec3, Vec3]:
        dp = [0.0, 0.0, 0.0]
        da = [0.0, 0.0, 0.0]
        for p in self.parts:
            a, b = p.accel(t_s, vel_m_s)
            for i in range(3):
                dp[i] += a[i]
                da[i] += b[i]
        return (dp[0], dp[1], dp[2]), (da[0], da[1], da[2])
