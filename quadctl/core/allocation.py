"""The one mixer: wrench (U1, τ) ↔ four motor thrusts, saturation, and the eq. 82 PWM map.

Built once from ``VehicleParams`` and shared by the controller, the plant and replay, so
the geometry, spin directions and thrust ceiling have a single source of truth.

Per motor i at body position (x_i, y_i) with spin σ_i (+1 counter-clockwise seen from
above) and thrust f_i along body +z:

    U1 = Σ f_i
    τ  = Σ (y_i f_i, −x_i f_i, −σ_i c f_i)        c = 1/72.17 m (eq. 83)

(the rotor's reaction torque opposes its spin). For the paper's '+' layout this is eq. 3:
τφ = h(f4 − f2), τθ = h(f3 − f1), τψ = c(−f1 + f2 − f3 + f4).

Saturation priority (``Mixer.allocate``): roll/pitch torque first, then total thrust,
then yaw. Yaw is the cheapest to give up (a slow heading drift) and the most expensive
to keep (it needs the largest thrust differences); losing roll/pitch tips the vehicle
over. Thrust gives way to roll/pitch because a short altitude sag is recoverable and an
attitude loss is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from quadctl.core.params import PwmPolynomial, VehicleParams
from quadctl.core.vec import Vec3

Motors = tuple[float, float, float, float]


class PwmMap:
    """Eq. 82 and its exact inverse on the increasing branch 0 ≤ f ≤ f_vertex."""

    def __init__(self, poly: PwmPolynomial) -> None:
        self.a2 = poly.a2_us_per_n2
        self.a1 = poly.a1_us_per_n
        self.a0 = poly.a0_us
        if self.a1 <= 0.0:
            raise ValueError("eq. 82 polynomial must increase at zero thrust (a1 > 0)")
        # Where d(pwm)/df = 0; +inf for a non-concave polynomial.
        self.vertex_n = -self.a1 / (2.0 * self.a2) if self.a2 < 0.0 else math.inf

    def thrust_to_pwm_us(self, thrust_n: float) -> float:
        return (self.a2 * thrust_n + self.a1) * thrust_n + self.a0

    def pwm_to_thrust_n(self, pwm_us: float) -> float:
        """Inverse of eq. 82. Pulse widths below f = 0 give 0; above the vertex, the vertex."""
        rise_us = pwm_us - self.a0
        if rise_us <= 0.0:
            return 0.0
        disc = self.a1 * self.a1 + 4.0 * self.a2 * rise_us
        if disc <= 0.0:
            return self.vertex_n
        # 2r/(a1 + √D) is the increasing-branch root without the cancellation of (−a1 + √D)/2a2.
        return 2.0 * rise_us / (self.a1 + math.sqrt(disc))


@dataclass(frozen=True)
class Saturation:
    """Which limits acted in one allocation."""

    yaw_scale: float  # fraction of the commanded yaw torque kept (1 = all of it)
    thrust_adjusted: bool  # total thrust moved to make roll/pitch feasible
    roll_pitch_scale: float  # fraction of the commanded roll/pitch torque kept
    motors_at_limit: int  # motors at 0 or f_max after allocation

    @property
    def any(self) -> bool:
        return self.yaw_scale < 1.0 or self.thrust_adjusted or self.roll_pitch_scale < 1.0


@dataclass(frozen=True)
class Allocation:
    motor_thrust_n: Motors
    pwm_us: Motors
    thrust_n: float  # applied U1 (after saturation)
    torque_n_m: Vec3  # applied τ (after saturation)
    saturation: Saturation


class Mixer:
    def __init__(self, vehicle: VehicleParams) -> None:
        if len(vehicle.motors) != 4:
            raise ValueError(f"the mixer handles exactly 4 motors, got {len(vehicle.motors)}")
        c = vehicle.yaw_torque_per_thrust_m
        b = np.array(
            [
                [1.0, 1.0, 1.0, 1.0],
                [m.y_m for m in vehicle.motors],
                [-m.x_m for m in vehicle.motors],
                [-m.spin * c for m in vehicle.motors],
            ]
        )
        if abs(np.linalg.det(b)) < 1e-9:
            raise ValueError("motor layout cannot produce an arbitrary thrust and torque")
        b_inv = np.linalg.inv(b)
        # Rows of B and columns of B⁻¹ as float tuples for the per-tick path.
        self.matrix: tuple[Motors, ...] = tuple(tuple(map(float, row)) for row in b)  # type: ignore[misc]
        self._col: tuple[Motors, ...] = tuple(tuple(map(float, col)) for col in b_inv.T)  # type: ignore[misc]
        if min(self._col[0]) <= 0.0:
            raise ValueError("motor layout: some motor does not add to total thrust")
        self.pwm = PwmMap(vehicle.pwm)
        self.pwm_min_us = vehicle.pwm_min_us
        self.thrust_max_n = self.pwm.pwm_to_thrust_n(vehicle.pwm_max_us)
        self.channels = tuple(m.output_channel for m in vehicle.motors)

    def wrench(self, motor_thrust_n: Motors) -> tuple[float, Vec3]:
        """(U1, τ) that four motor thrusts produce: the forward map B f."""
        u1, tx, ty, tz = (
            sum(r * f for r, f in zip(row, motor_thrust_n, strict=True)) for row in self.matrix
        )
        return u1, (tx, ty, tz)

    def unconstrained(self, thrust_n: float, torque_n_m: Vec3) -> Motors:
        """B⁻¹ (U1, τ) with no limits (may be negative or above f_max)."""
        c0, c1, c2, c3 = self._col
        tx, ty, tz = torque_n_m
        return tuple(  # type: ignore[return-value]
            c0[i] * thrust_n + c1[i] * tx + c2[i] * ty + c3[i] * tz for i in range(4)
        )

    def allocate(self, thrust_n: float, torque_n_m: Vec3) -> Allocation:
        """Motor thrusts for a wrench within [0, f_max], with the priority in the module doc."""
        fmax = self.thrust_max_n
        c0, c1, c2, c3 = self._col
        tx, ty, tz = torque_n_m
        exact = self.unconstrained(thrust_n, torque_n_m)
        if min(exact) >= 0.0 and max(exact) <= fmax:
            return self._result(exact, Saturation(1.0, False, 1.0, 0), fmax)
        # Outside the feasible set. Roll/pitch is made feasible without the yaw part, so a
        # yaw torque that would by chance have helped roll/pitch fit is not counted on.
        rp = [c1[i] * tx + c2[i] * ty for i in range(4)]
        yaw = [c3[i] * tz for i in range(4)]

        # 1. Roll/pitch: the largest fraction k ≤ 1 of it that some total thrust can carry.
        #    Motor i is feasible for U1 ∈ [−k g_i, (fmax − k rp_i)/c0_i], g_i = rp_i/c0_i.
        g = [rp[i] / c0[i] for i in range(4)]
        k_rp = 1.0
        for i in range(4):
            for j in range(4):
                spread = g[j] - g[i]
                if spread > 0.0:
                    k_rp = min(k_rp, fmax / (c0[j] * spread))
        lo = max(-k_rp * g[i] for i in range(4))
        hi = min((fmax - k_rp * rp[i]) / c0[i] for i in range(4))
        # 2. Thrust: the nearest total thrust in that interval.
        u1 = min(max(thrust_n, lo), hi) if lo <= hi else 0.5 * (lo + hi)
        base = [c0[i] * u1 + k_rp * rp[i] for i in range(4)]
        # 3. Yaw: whatever fraction of it still fits.
        k_yaw = 1.0
        for i in range(4):
            if yaw[i] > 0.0:
                k_yaw = min(k_yaw, (fmax - base[i]) / yaw[i])
            elif yaw[i] < 0.0:
                k_yaw = min(k_yaw, -base[i] / yaw[i])
        k_yaw = max(k_yaw, 0.0)
        # The clip only removes round-off: the steps above already keep every motor in range.
        f: Motors = tuple(min(max(base[i] + k_yaw * yaw[i], 0.0), fmax) for i in range(4))  # type: ignore[assignment]
        sat = Saturation(
            yaw_scale=k_yaw,
            thrust_adjusted=abs(u1 - thrust_n) > 1e-9 * max(1.0, abs(thrust_n)),
            roll_pitch_scale=k_rp,
            motors_at_limit=0,
        )
        return self._result(f, sat, fmax)

    def collective(self, thrust_n: float) -> Allocation:
        """Total thrust alone, shared equally, within [0, 4 f_max]: what an autopilot's
        mixer gives the collective thrust of an attitude target, the torque its own."""
        fmax = self.thrust_max_n
        share = min(max(thrust_n / 4.0, 0.0), fmax)
        clipped = abs(4.0 * share - thrust_n) > 1e-9 * max(1.0, abs(thrust_n))
        return self._result((share,) * 4, Saturation(1.0, clipped, 1.0, 0), fmax)

    def _result(self, f: Motors, sat: Saturation, fmax: float) -> Allocation:
        applied_thrust, applied_torque = self.wrench(f)
        at_limit = sum(1 for fi in f if fi <= 1e-9 or fi >= fmax - 1e-9)
        if at_limit != sat.motors_at_limit:
            sat = replace(sat, motors_at_limit=at_limit)
        to_pwm = self.pwm.thrust_to_pwm_us
        pwm: Motors = (to_pwm(f[0]), to_pwm(f[1]), to_pwm(f[2]), to_pwm(f[3]))
        return Allocation(f, pwm, applied_thrust, applied_torque, sat)

    def thrusts_from_pwm(self, pwm_us: Motors) -> Motors:
        """Motor thrusts that four pulse widths produce (eq. 82 inverse), capped at f_max."""
        inv = self.pwm.pwm_to_thrust_n
        fmax = self.thrust_max_n
        return tuple(min(inv(p), fmax) for p in pwm_us)  # type: ignore[return-value]
