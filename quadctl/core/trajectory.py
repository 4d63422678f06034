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


@dataclass(frozen=True)
class Quintic:
    """A quintic from rest at ``start_m`` to ``end_m`` arriving with ``end_vel_m_s`` and
    ``end_acc_m_s2`` after ``duration_s``: it joins a trajectory that does not start at
    rest without a step in velocity or acceleration. Yaw follows ``Segment``'s profile.

    Per axis, x(τT) = x0 + Σ c_k τ^k (k = 3, 4, 5) with x(T) = x1, ẋ(T) = v1, ẍ(T) = a1.
    """

    start_m: Vec3
    end_m: Vec3
    end_vel_m_s: Vec3
    end_acc_m_s2: Vec3
    duration_s: float
    yaw_start_rad: float = 0.0
    yaw_end_rad: float = 0.0

    def _coefficients(self, i: int) -> tuple[float, float, float]:
        big_t = self.duration_s
        d = self.end_m[i] - self.start_m[i]
        v = self.end_vel_m_s[i] * big_t
        a = self.end_acc_m_s2[i] * big_t * big_t
        # Solve c3 + c4 + c5 = d, 3c3 + 4c4 + 5c5 = v, 6c3 + 12c4 + 20c5 = a (τ units).
        c3 = 10 * d - 4 * v + 0.5 * a
        c4 = -15 * d + 7 * v - a
        c5 = 6 * d - 3 * v + 0.5 * a
        return c3, c4, c5

    def sample(self, t_s: float) -> Reference:
        big_t = self.duration_s
        tau = min(max(t_s / big_t, 0.0), 1.0)
        pos, vel, acc = [], [], []
        for i in range(3):
            c3, c4, c5 = self._coefficients(i)
            pos.append(self.start_m[i] + tau**3 * (c3 + tau * (c4 + tau * c5)))
            vel.append(tau**2 * (3 * c3 + tau * (4 * c4 + 5 * tau * c5)) / big_t)
            acc.append(tau * (6 * c3 + tau * (12 * c4 + 20 * tau * c5)) / (big_t * big_t))
        s, ds, dds = _min_jerk(tau)
        dyaw = self.yaw_end_rad - self.yaw_start_rad
        return Reference(
            (pos[0], pos[1], pos[2]),
            (vel[0], vel[1], vel[2]),
            (acc[0], acc[1], acc[2]),
            self.yaw_start_rad + s * dyaw,
            ds * dyaw / big_t,
            dds * dyaw / (big_t * big_t),
        )


def brake(ref: Reference, decel_m_s2: float = 0.5) -> Trajectory:
    """From a moving reference to rest, smoothly: the mirror image of a ``Quintic`` join.

    Stops in T = max(1 s, 2|v|/decel) about |v|T/2 further on, with no step in velocity
    or acceleration at its start.
    """
    speed = math.sqrt(sum(v * v for v in ref.vel_m_s))
    big_t = max(1.0, 2.0 * speed / decel_m_s2)
    (px, py, pz), (vx, vy, vz) = ref.pos_m, ref.vel_m_s
    end = (px + vx * big_t / 2, py + vy * big_t / 2, pz + vz * big_t / 2)
    # Time-reversed quintic: it starts at ``end`` at rest and arrives at the reference's state
    # with the velocity reversed; sampling it backwards gives the brake.
    rev = Quintic(end, ref.pos_m, (-vx, -vy, -vz), ref.acc_m_s2, big_t, ref.yaw_rad, ref.yaw_rad)
    return _Reversed(rev)


@dataclass(frozen=True)
class _Reversed:
    inner: Quintic

    @property
    def duration_s(self) -> float:
        return self.inner.duration_s

    def sample(self, t_s: float) -> Reference:
        r = self.inner.sample(self.inner.duration_s - min(max(t_s, 0.0), self.inner.duration_s))
        return Reference(
            r.pos_m,
            (-r.vel_m_s[0], -r.vel_m_s[1], -r.vel_m_s[2]),
            r.acc_m_s2,
            r.yaw_rad,
            -r.yaw_rate_rad_s,
            r.yaw_acc_rad_s2,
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
