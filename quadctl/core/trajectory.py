"""Reference trajectories with analytic first and second derivatives (world z up).

Each has ``sample(t_s) -> Reference`` and a ``duration_s`` (``math.inf`` for periodic
shapes). Times are seconds since the trajectory started.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from quadctl.core.types import Reference
from quadctl.core.vec import ZERO3, Vec3


class Trajectory(Protocol):
    @property
    def duration_s(self) -> float: ...

    def sample(self, t_s: float) -> Reference: ...


@dataclass(frozen=True)
class Hover:
    """Hold a point and a heading."""

    point_m: Vec3
    yaw_rad: float = 0.0
    duration_s: float = math.inf

    def sample(self, t_s: float) -> Reference:
        return Reference(self.point_m, ZERO3, ZERO3, self.yaw_rad, 0.0, 0.0)


@dataclass(frozen=True)
class Circle:
    """x = cx + r sin(ωt + φ0), y = cy + r cos(ωt + φ0), z = cz; ω = 2π/period.

    ``paper_circle()`` is eq. 84: r = 0.5 m, period 40 s, centre (0, 0, 1), φ0 = 0.
    """

    center_m: Vec3
    radius_m: float
    period_s: float
    phase_rad: float = 0.0
    yaw_rad: float = 0.0
    duration_s: float = math.inf

    def sample(self, t_s: float) -> Reference:
        w = math.tau / self.period_s
        a = w * t_s + self.phase_rad
        r = self.radius_m
        s, c = math.sin(a), math.cos(a)
        cx, cy, cz = self.center_m
        return Reference(
            (cx + r * s, cy + r * c, cz),
            (r * w * c, -r * w * s, 0.0),
            (-r * w * w * s, -r * w * w * c, 0.0),
            self.yaw_rad,
            0.0,
            0.0,
        )


def paper_circle() -> Circle:
    """Eq. 84: [0.5 sin(2πt/40), 0.5 cos(2πt/40), 1], ψ_r = 0."""
    return Circle(center_m=(0.0, 0.0, 1.0), radius_m=0.5, period_s=40.0)


@dataclass(frozen=True)
class Lemniscate:
    """Figure eight of Gerono: x = cx + a sin(ωt), y = cy + (a/2) sin(2ωt), z = cz."""

    center_m: Vec3
    half_width_m: float
    period_s: float
    yaw_rad: float = 0.0
    duration_s: float = math.inf

    def sample(self, t_s: float) -> Reference:
        w = math.tau / self.period_s
        a = self.half_width_m
        s1, c1 = math.sin(w * t_s), math.cos(w * t_s)
        s2, c2 = math.sin(2 * w * t_s), math.cos(2 * w * t_s)
        cx, cy, cz = self.center_m
        return Reference(
            (cx + a * s1, cy + 0.5 * a * s2, cz),
            (a * w * c1, a * w * c2, 0.0),
            (-a * w * w * s1, -2.0 * a * w * w * s2, 0.0),
            self.yaw_rad,
            0.0,
            0.0,
        )


def _min_jerk(tau: float) -> tuple[float, float, float]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] and its first two derivatives in τ."""
    tau = min(max(tau, 0.0), 1.0)
    t2 = tau * tau
    t3 = t2 * tau
    return (
        t3 * (10.0 - 15.0 * tau + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * tau + t2),
        60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2),
    )


@dataclass(frozen=True)
class Segment:
    """Straight line from ``start_m`` to ``end_m`` in ``duration_s`` on a minimum-jerk profile.

    Starts and ends at rest (zero velocity and acceleration); yaw moves from ``yaw_start_rad``
    to ``yaw_end_rad`` on the same profile. Take-off and landing are vertical segments.
    """

    start_m: Vec3
    end_m: Vec3
    duration_s: float
    yaw_start_rad: float = 0.0
    yaw_end_rad: float = 0.0

    def sample(self, t_s: float) -> Reference:
        big_t = self.duration_s
        s, ds, dds = _min_jerk(t_s / big_t)
        ds /= big_t
        dds /= big_t * big_t
        d = [self.end_m[i] - self.start_m[i] for i in range(3)]
        dyaw = self.yaw_end_rad - self.yaw_start_rad
        return Reference(
            (self.start_m[0] + s * d[0], self.start_m[1] + s * d[1], self.start_m[2] + s * d[2]),
            (ds * d[0], ds * d[1], ds * d[2]),
            (dds * d[0], dds * d[1], dds * d[2]),
            self.yaw_start_rad + s * dyaw,
            ds * dyaw,
            dds * dyaw,
        )


def takeoff(ground_m: Vec3, altitude_m: float, duration_s: float, yaw_rad: float = 0.0) -> Segment:
    top = (ground_m[0], ground_m[1], ground_m[2] + altitude_m)
    return Segment(ground_m, top, duration_s, yaw_rad, yaw_rad)


def landing(above_m: Vec3, ground_z_m: float, duration_s: float, yaw_rad: float = 0.0) -> Segment:
    return Segment(above_m, (above_m[0], above_m[1], ground_z_m), duration_s, yaw_rad, yaw_rad)


class TrajectorySequence:
    """Trajectories flown one after another; the last one's final sample holds afterwards."""

    def __init__(self, parts: Sequence[Trajectory]) -> None:
        if not parts:
            raise ValueError("a trajectory sequence needs at least one part")
        for part in parts[:-1]:
            if not math.isfinite(part.duration_s):
                raise ValueError("only the last part of a sequence may be endless")
        self.parts = tuple(parts)
        self.starts_s: list[float] = []
        t = 0.0
        for part in self.parts:
            self.starts_s.append(t)
            t += part.duration_s
        self._duration_s = t

    @property
    def duration_s(self) -> float:
        return self._duration_s

    def sample(self, t_s: float) -> Reference:
        for start, part in zip(reversed(self.starts_s), reversed(self.parts), strict=True):
            if t_s >= start:
                return part.sample(min(t_s - start, part.duration_s))
        return self.parts[0].sample(0.0)
