"""Frozen value types that flow through one control tick. Frames as in ``frames.py``."""

from __future__ import annotations

from dataclasses import dataclass

from quadctl.core.allocation import Motors, Saturation
from quadctl.core.vec import Vec3, is_finite


@dataclass(frozen=True)
class VehicleState:
    """What the controller is told about the vehicle (world z up, ZYX Euler angles)."""

    pos_m: Vec3
    vel_m_s: Vec3
    euler_rad: Vec3  # (roll φ, pitch θ, yaw ψ)
    euler_rate_rad_s: Vec3  # Θ̇, not body rates

    def is_finite(self) -> bool:
        return (
            is_finite(self.pos_m)
            and is_finite(self.vel_m_s)
            and is_finite(self.euler_rad)
            and is_finite(self.euler_rate_rad_s)
        )


@dataclass(frozen=True)
class SampleTimes:
    """When a tick runs and when the position and attitude it uses were measured (s).

    All three on one clock (the daemon's); from these the observers know how long each
    interval between samples was and which inputs were applied during it.
    """

    tick_s: float
    pos_s: float
    att_s: float


@dataclass(frozen=True)
class Reference:
    """A trajectory sample: position with two derivatives, yaw with two derivatives."""

    pos_m: Vec3
    vel_m_s: Vec3
    acc_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float
    yaw_acc_rad_s2: float


@dataclass(frozen=True)
class ControlOutput:
    """One tick's command and every intermediate worth logging."""

    thrust_cmd_n: float  # U1 asked of the mixer
    torque_cmd_n_m: Vec3  # (U2, U3, U4) asked of the mixer
    thrust_n: float  # U1 the motors apply (after saturation)
    torque_n_m: Vec3  # τ the motors apply
    motor_thrust_n: Motors
    pwm_us: Motors
    saturation: Saturation
    pos_err_m: Vec3  # e1 = p_r − p
    vel_err_m_s: Vec3  # e2 = ṗ_r + K1 e1 − ṗ
    att_err_rad: Vec3  # e3 = Θ_r − Θ, yaw wrapped
    sliding_rad_s: Vec3  # s = e4 = Θ̇_r + K3 e3 − Θ̇
    dist_pos_m_s2: Vec3  # d̂_p
    dist_att_rad_s2: Vec3  # d̂_Θ
    force_cmd_n: Vec3  # U_p after the tilt clamp, world frame
    att_ref_rad: Vec3  # Θ_r after the command filter
    att_rate_ref_rad_s: Vec3  # Θ̇_r
    att_acc_ref_rad_s2: Vec3  # Θ̈_r
    tilt_clamped: bool  # the tilt limit shortened the horizontal force
    vertical_floor: bool  # U_z was raised to its floor
