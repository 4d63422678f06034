"""MAVLink telemetry ↔ the core's z-up state. The only module that knows NED and FRD.

Conventions:

* MAVLink world frame NED (x north, y east, z down); body frame FRD (x forward, y right,
  z down). ATTITUDE gives ZYX Euler angles of R_ned←frd and FRD body rates.
* Core world frame ENU-like z-up (x east, y north, z up), body FLU (see core/frames.py).

Position and velocity: x_up = y_ned, y_up = x_ned, z_up = −z_ned.
Attitude: R_up←flu = T R_ned←frd F with T = [[0,1,0],[1,0,0],[0,0,−1]] (NED → ENU) and
F = diag(1, −1, −1) (FLU → FRD). For ZYX angles this is roll unchanged,
pitch_up = −pitch_ned, yaw_up = π/2 − yaw_ned (wrapped to (−π, π]).
Body rates: (p, q, r)_flu = (p, −q, −r)_frd. Euler rates Θ̇ = M(Θ)⁻¹ Ω in the z-up frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadctl.core.attitude_target import AttitudeTarget
from quadctl.core.frames import (
    Quat,
    euler_from_quat,
    euler_rate_matrix,
    euler_rate_matrix_inv,
    quat_from_euler,
)
from quadctl.core.types import VehicleState
from quadctl.core.vec import Vec3, is_finite, mat_vec, wrap_pi


def ned_to_up(v_ned: Vec3) -> Vec3:
    """A NED world vector in the core's z-up frame (x east, y north, z up)."""
    return (v_ned[1], v_ned[0], -v_ned[2])


def up_to_ned(v_up: Vec3) -> Vec3:
    """The inverse of ``ned_to_up`` (the map is its own inverse up to the z sign)."""
    return (v_up[1], v_up[0], -v_up[2])


def euler_ned_to_up(euler_ned_rad: Vec3) -> Vec3:
    """ZYX Euler angles of R_ned←frd → ZYX Euler angles of R_up←flu (roll, −pitch, π/2 − yaw)."""
    roll, pitch, yaw = euler_ned_rad
    return (roll, -pitch, wrap_pi(math.pi / 2 - yaw))


def euler_up_to_ned(euler_up_rad: Vec3) -> Vec3:
    """The inverse of ``euler_ned_to_up``."""
    roll, pitch, yaw = euler_up_rad
    return (roll, -pitch, wrap_pi(math.pi / 2 - yaw))


def rates_frd_to_flu(rates_frd: Vec3) -> Vec3:
    """Body rates (p, q, r) FRD → FLU: (p, −q, −r). Its own inverse."""
    return (rates_frd[0], -rates_frd[1], -rates_frd[2])


rates_flu_to_frd = rates_frd_to_flu


@dataclass(frozen=True)
class Attitude:
    """One ATTITUDE message in the z-up frame."""

    time_boot_ms: int
    euler_rad: Vec3
    rate_body_rad_s: Vec3  # FLU body rates
    euler_rate_rad_s: Vec3  # Θ̇ = M⁻¹ Ω


@dataclass(frozen=True)
class Position:
    """One LOCAL_POSITION_NED message in the z-up frame."""

    time_boot_ms: int
    pos_m: Vec3
    vel_m_s: Vec3


# Values beyond these are not a flying quadrotor's telemetry: they are rejected as corrupt.
# The MAVLink common set's magic numbers.
RC_OVERRIDE_UNCHANGED = 65535  # RC_CHANNELS_OVERRIDE: UINT16_MAX leaves a channel alone
RC_OVERRIDE_RELEASE_HIGH = 65534  # channels 9..18: UINT16_MAX - 1 releases it to the receiver
FORCE_ARM_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: arm or disarm regardless

MAX_ABS_POS_M = 10_000.0
MAX_ABS_VEL_M_S = 100.0
MAX_ABS_RATE_RAD_S = 50.0  # ~2900 °/s, beyond any MEMS gyro's range


class TelemetryError(ValueError):
    """A message's values cannot be a vehicle's state (non-finite or out of range)."""


def decode_attitude(msg: object) -> Attitude:
    """ATTITUDE → Attitude (z-up). Raises TelemetryError for NaN/Inf or impossible values."""
    euler_ned = (float(msg.roll), float(msg.pitch), float(msg.yaw))  # type: ignore[attr-defined]
    rates_frd = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))  # type: ignore[attr-defined]
    if not (is_finite(euler_ned) and is_finite(rates_frd)):
        raise TelemetryError(f"ATTITUDE has non-finite values: {euler_ned + rates_frd}")
    if (
        abs(euler_ned[0]) > math.pi + 1e-3
        or abs(euler_ned[1]) > math.pi / 2 + 1e-3
        or abs(euler_ned[2]) > math.tau
    ):
        raise TelemetryError(f"ATTITUDE angles out of range: {euler_ned}")
    if max(abs(r) for r in rates_frd) > MAX_ABS_RATE_RAD_S:
        raise TelemetryError(f"ATTITUDE rates out of range: {rates_frd}")
    euler = euler_ned_to_up(euler_ned)
    rates = rates_frd_to_flu(rates_frd)
    return Attitude(
        time_boot_ms=int(msg.time_boot_ms),  # type: ignore[attr-defined]
        euler_rad=euler,
        rate_body_rad_s=rates,
        euler_rate_rad_s=mat_vec(euler_rate_matrix_inv(euler), rates),
    )


def decode_position(msg: object) -> Position:
    """LOCAL_POSITION_NED → Position (z-up). Raises TelemetryError for NaN/Inf or wild values."""
    pos_ned = (float(msg.x), float(msg.y), float(msg.z))  # type: ignore[attr-defined]
    vel_ned = (float(msg.vx), float(msg.vy), float(msg.vz))  # type: ignore[attr-defined]
    if not (is_finite(pos_ned) and is_finite(vel_ned)):
        raise TelemetryError(f"LOCAL_POSITION_NED has non-finite values: {pos_ned + vel_ned}")
    if (
        max(abs(p) for p in pos_ned) > MAX_ABS_POS_M
        or max(abs(v) for v in vel_ned) > MAX_ABS_VEL_M_S
    ):
        raise TelemetryError(f"LOCAL_POSITION_NED out of range: {pos_ned + vel_ned}")
    return Position(
        time_boot_ms=int(msg.time_boot_ms),  # type: ignore[attr-defined]
        pos_m=ned_to_up(pos_ned),
        vel_m_s=ned_to_up(vel_ned),
    )


def vehicle_state(att: Attitude, pos: Position) -> VehicleState:
    return VehicleState(pos.pos_m, pos.vel_m_s, att.euler_rad, att.euler_rate_rad_s)


def attitude_fields(euler_up_rad: Vec3, rate_body_flu_rad_s: Vec3) -> dict[str, float]:
    """ATTITUDE fields (roll, pitch, yaw, rollspeed, pitchspeed, yawspeed) for a z-up attitude."""
    r, p, y = euler_up_to_ned(euler_up_rad)
    wp, wq, wr = rates_flu_to_frd(rate_body_flu_rad_s)
    return {"roll": r, "pitch": p, "yaw": y, "rollspeed": wp, "pitchspeed": wq, "yawspeed": wr}


def position_fields(pos_up_m: Vec3, vel_up_m_s: Vec3) -> dict[str, float]:
    """LOCAL_POSITION_NED fields (x, y, z, vx, vy, vz) for a z-up position and velocity."""
    x, y, z = up_to_ned(pos_up_m)
    vx, vy, vz = up_to_ned(vel_up_m_s)
    return {"x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz}


def body_rates_from_euler_rates(euler_rad: Vec3, euler_rate_rad_s: Vec3) -> Vec3:
    """Ω = M(Θ) Θ̇ (z-up frame), for building ATTITUDE from a VehicleState."""
    return mat_vec(euler_rate_matrix(euler_rad), euler_rate_rad_s)


def attitude_target_fields(target: AttitudeTarget) -> tuple[list[float], Vec3]:
    """SET_ATTITUDE_TARGET's q (w, x, y, z of body FRD → NED) and body rates (FRD, rad/s)."""
    q = quat_from_euler(euler_up_to_ned(target.euler_rad))
    return list(q), rates_flu_to_frd(target.body_rate_rad_s)


def attitude_target_from_fields(q: Quat, rates_frd: Vec3, throttle: float) -> AttitudeTarget:
    """The inverse of ``attitude_target_fields`` (what an autopilot makes of the message)."""
    euler = euler_ned_to_up(euler_from_quat(q))
    return AttitudeTarget(euler, rates_frd_to_flu(rates_frd), throttle)
