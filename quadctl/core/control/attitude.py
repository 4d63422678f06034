"""Attitude backstepping + sliding mode (eqs. 64–75).

    e3 = Θ_r − Θ (yaw wrapped to (−π, π]),  Θ_2r = Θ̇_r + K3 e3,  s = e4 = Θ_2r − Θ̇
    U_Θ = e3 + K3 ė3 − Φ + Θ̈_r − d̂_Θ + K4 s + A sat(s),   sat(s)_i = s_i / (|s_i| + ς)
    τ = I M(Θ) U_Θ

gives ė3 = −K3 e3 + s, ṡ = −e3 − K4 s − A sat(s) − (d_Θ − d̂_Θ).
"""

from __future__ import annotations

from dataclasses import dataclass

from quadctl.core.params import Gains
from quadctl.core.vec import Vec3, wrap_pi


@dataclass(frozen=True)
class AttitudeCommand:
    euler_accel_rad_s2: Vec3  # U_Θ, to be mapped to torque by I M(Θ)
    att_err_rad: Vec3
    sliding_rad_s: Vec3


class AttitudeSlidingMode:
    def __init__(self, gains: Gains, use_switching: bool = True) -> None:
        self.k3 = gains.k3
        self.k4 = gains.k4
        self.a_smc = gains.a_smc if use_switching else (0.0, 0.0, 0.0)
        self.boundary_layer = gains.boundary_layer

    def step(
        self,
        euler_rad: Vec3,
        euler_rate_rad_s: Vec3,
        ref_rad: Vec3,
        ref_rate_rad_s: Vec3,
        ref_acc_rad_s2: Vec3,
        drift_rad_s2: Vec3,
        dist_rad_s2: Vec3,
    ) -> AttitudeCommand:
        e3 = [
            ref_rad[0] - euler_rad[0],
            ref_rad[1] - euler_rad[1],
            wrap_pi(ref_rad[2] - euler_rad[2]),
        ]
        de3 = [ref_rate_rad_s[i] - euler_rate_rad_s[i] for i in range(3)]
        s = [de3[i] + self.k3[i] * e3[i] for i in range(3)]
        u = [
            e3[i]
            + self.k3[i] * de3[i]
            - drift_rad_s2[i]
            + ref_acc_rad_s2[i]
            - dist_rad_s2[i]
            + self.k4[i] * s[i]
            + self.a_smc[i] * s[i] / (abs(s[i]) + self.boundary_layer[i])
            for i in range(3)
        ]
        return AttitudeCommand(
            euler_accel_rad_s2=(u[0], u[1], u[2]),
            att_err_rad=(e3[0], e3[1], e3[2]),
            sliding_rad_s=(s[0], s[1], s[2]),
        )
