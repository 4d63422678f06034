"""Position backstepping (eqs. 42–55 as corrected) and attitude-reference extraction (61–63).

    e1 = p_r − p,  p_2r = ṗ_r + K1 e1,  e2 = p_2r − ṗ
    U_p = m [e1 + p̈_r + K1 ė1 + g e3 + K2 e2 − d̂_p]

gives ė1 = −K1 e1 + e2, ė2 = −e1 − K2 e2 − (d_p − d̂_p): each axis's error has the
characteristic polynomial s² + (K1 + K2) s + K1 K2 + 1. Eq. 52's printed `− g e3` and
`− K2 e2` contradict that derivation (hover needs U_z = +m g).

The force U_p is then turned into an attitude reference for the given yaw ψ_r:

    θ_r = atan2(Ux Cψ + Uy Sψ, Uz),  φ_r = atan2(Cθ_r (Ux Sψ − Uy Cψ), Uz),  U1 = Uz/(Cφ_r Cθ_r)

after the tilt clamp (horizontal force shortened so the thrust axis tilts at most
tilt_max) and the vertical floor (U_z ≥ min_vertical_thrust). With the clamped vector
U1 = Uz/(Cφ_r Cθ_r) = ‖U_p‖, so a large horizontal error cannot turn into a climb.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadctl.core.params import Gains
from quadctl.core.types import Reference, VehicleState
from quadctl.core.vec import Vec3


@dataclass(frozen=True)
class PositionCommand:
    force_n: Vec3  # U_p after the clamps, world frame
    thrust_n: float  # U1
    roll_ref_rad: float
    pitch_ref_rad: float
    pos_err_m: Vec3
    vel_err_m_s: Vec3
    tilt_clamped: bool
    vertical_floor: bool


class PositionBackstepping:
    def __init__(self, gains: Gains, mass_kg: float, gravity_m_s2: float) -> None:
        self.k1 = gains.k1
        self.k2 = gains.k2
        self.tan_tilt_max = math.tan(gains.tilt_max_rad)
        self.min_vertical_n = gains.min_vertical_thrust_n
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2

    def step(self, state: VehicleState, ref: Reference, dist_m_s2: Vec3) -> PositionCommand:
        m = self.mass_kg
        e1 = [ref.pos_m[i] - state.pos_m[i] for i in range(3)]
        de1 = [ref.vel_m_s[i] - state.vel_m_s[i] for i in range(3)]
        e2 = [de1[i] + self.k1[i] * e1[i] for i in range(3)]  # p_2r − ṗ
        u = [
            m * (e1[i] + ref.acc_m_s2[i] + self.k1[i] * de1[i] + self.k2[i] * e2[i] - dist_m_s2[i])
            for i in range(3)
        ]
        u[2] += m * self.gravity_m_s2

        vertical_floor = u[2] < self.min_vertical_n
        if vertical_floor:
            u[2] = self.min_vertical_n
        horizontal = math.hypot(u[0], u[1])
        horizontal_max = u[2] * self.tan_tilt_max
        tilt_clamped = horizontal > horizontal_max
        if tilt_clamped:
            k = horizontal_max / horizontal
            u[0] *= k
            u[1] *= k

        cy, sy = math.cos(ref.yaw_rad), math.sin(ref.yaw_rad)
        pitch = math.atan2(u[0] * cy + u[1] * sy, u[2])
        roll = math.atan2(math.cos(pitch) * (u[0] * sy - u[1] * cy), u[2])
        thrust = u[2] / (math.cos(roll) * math.cos(pitch))
        return PositionCommand(
            force_n=(u[0], u[1], u[2]),
            thrust_n=thrust,
            roll_ref_rad=roll,
            pitch_ref_rad=pitch,
            pos_err_m=(e1[0], e1[1], e1[2]),
            vel_err_m_s=(e2[0], e2[1], e2[2]),
            tilt_clamped=tilt_clamped,
            vertical_floor=vertical_floor,
        )
