"""Quadrotor dynamics (paper eqs. 2–4, in the exact Euler form of control-law.md).

Shared by the controller (Φ, Ψ and their inverse) and the plant (body-frame Euler
equations), so both speak of one vehicle. Frames as in ``frames.py`` (world z up).

    p̈ = G + R(Θ) e3 U1 / m + d_p                          G = (0, 0, −g)
    I Ω̇ = τ − Ω × IΩ − Ω × (0, 0, h_r)                    h_r = J_r Σ σ_i ω_i
    Θ̈ = Φ(Θ, Θ̇) + Ψ(Θ) τ + d_Θ
    Ψ = M⁻¹ I⁻¹,   Φ = −M⁻¹ [N + I⁻¹ (Ω × IΩ + Ω × (0, 0, h_r))]

h_r is the rotors' angular momentum along body z (σ_i = +1 for a rotor turning
counter-clockwise seen from above); its cross product with Ω is the gyroscopic torque τ_g
of the paper, written with a sign fixed by the angular-momentum balance instead of the
text's garbled ω̄ = ω4 + ω3 − ω2 − ω1.
"""

from __future__ import annotations

import math

from quadctl.core.frames import euler_rate_bias, euler_rate_matrix, euler_rate_matrix_inv
from quadctl.core.params import VehicleParams
from quadctl.core.vec import Vec3, cross, mat_vec


class RigidBodyModel:
    def __init__(self, vehicle: VehicleParams) -> None:
        self.mass_kg = vehicle.mass_kg
        self.gravity_m_s2 = vehicle.gravity_m_s2
        self.gravity_vec: Vec3 = (0.0, 0.0, -vehicle.gravity_m_s2)
        self.inertia_kg_m2 = vehicle.inertia_kg_m2
        self.inv_inertia = (
            1.0 / vehicle.inertia_kg_m2[0],
            1.0 / vehicle.inertia_kg_m2[1],
            1.0 / vehicle.inertia_kg_m2[2],
        )
        self.rotor_inertia_kg_m2 = vehicle.rotor_inertia_kg_m2
        self.thrust_factor_n_s2 = vehicle.thrust_factor_n_s2
        s0, s1, s2, s3 = (float(m.spin) for m in vehicle.motors)
        self.spins = (s0, s1, s2, s3)

    def rotor_momentum(self, motor_thrust_n: tuple[float, float, float, float]) -> float:
        """h_r = J_r Σ σ_i ω_i, with ω_i = √(f_i / b) from f = b ω² (eq. 3), kg m²/s."""
        inv_b = 1.0 / self.thrust_factor_n_s2
        s0, s1, s2, s3 = self.spins
        f0, f1, f2, f3 = motor_thrust_n
        sqrt = math.sqrt
        total = (
            s0 * sqrt(max(f0, 0.0) * inv_b)
            + s1 * sqrt(max(f1, 0.0) * inv_b)
            + s2 * sqrt(max(f2, 0.0) * inv_b)
            + s3 * sqrt(max(f3, 0.0) * inv_b)
        )
        return self.rotor_inertia_kg_m2 * total

    def body_torque_bias(self, rate_body_rad_s: Vec3, rotor_momentum: float) -> Vec3:
        """Ω × IΩ + Ω × (0, 0, h_r): the torque the body spends on its own rotation, N m."""
        ix, iy, iz = self.inertia_kg_m2
        p, q, r = rate_body_rad_s
        h = (ix * p, iy * q, iz * r + rotor_momentum)
        return cross(rate_body_rad_s, h)

    def body_angular_accel(
        self, rate_body_rad_s: Vec3, torque_n_m: Vec3, rotor_momentum: float
    ) -> Vec3:
        """Ω̇ from the body-frame Euler equations, rad/s²."""
        bias = self.body_torque_bias(rate_body_rad_s, rotor_momentum)
        jx, jy, jz = self.inv_inertia
        return (
            jx * (torque_n_m[0] - bias[0]),
            jy * (torque_n_m[1] - bias[1]),
            jz * (torque_n_m[2] - bias[2]),
        )

    def drift(self, euler_rad: Vec3, euler_rate_rad_s: Vec3, rotor_momentum: float) -> Vec3:
        """Φ(Θ, Θ̇): the Euler-angle acceleration with zero torque, rad/s²."""
        rate_body = mat_vec(euler_rate_matrix(euler_rad), euler_rate_rad_s)
        bias = self.body_torque_bias(rate_body, rotor_momentum)
        n = euler_rate_bias(euler_rad, euler_rate_rad_s)
        jx, jy, jz = self.inv_inertia
        inner = (n[0] + jx * bias[0], n[1] + jy * bias[1], n[2] + jz * bias[2])
        phi = mat_vec(euler_rate_matrix_inv(euler_rad), inner)
        return (-phi[0], -phi[1], -phi[2])

    def torque_to_euler_accel(self, euler_rad: Vec3, torque_n_m: Vec3) -> Vec3:
        """Ψ(Θ) τ = M⁻¹ I⁻¹ τ, rad/s²."""
        jx, jy, jz = self.inv_inertia
        scaled = (jx * torque_n_m[0], jy * torque_n_m[1], jz * torque_n_m[2])
        return mat_vec(euler_rate_matrix_inv(euler_rad), scaled)

    def euler_accel_to_torque(self, euler_rad: Vec3, euler_accel_rad_s2: Vec3) -> Vec3:
        """Ψ(Θ)⁻¹ U_Θ = I M U_Θ, N m: the torque that produces a wanted Ψτ."""
        ix, iy, iz = self.inertia_kg_m2
        m = mat_vec(euler_rate_matrix(euler_rad), euler_accel_rad_s2)
        return (ix * m[0], iy * m[1], iz * m[2])

    def translational_accel(self, thrust_axis_world: Vec3, thrust_n: float) -> Vec3:
        """G + R e3 U1 / m: the world-frame acceleration without disturbance, m/s²."""
        k = thrust_n / self.mass_kg
        return (
            k * thrust_axis_world[0],
            k * thrust_axis_world[1],
            k * thrust_axis_world[2] - self.gravity_m_s2,
        )
