"""Rotations and Euler-angle kinematics in the paper's frames.

Conventions (the only ones in ``core``; MAVLink's NED/FRD lives in ``mavlink/codec.py``):

* World frame: x, y horizontal, z **up**; gravity is ``(0, 0, −g)``.
* Body frame: x forward, y left, z up (FLU).
* Attitude Θ = (φ, θ, ψ) = (roll, pitch, yaw) in rad, ZYX order:
  ``R(Θ) = Rz(ψ) Ry(θ) Rx(φ)`` maps body vectors into the world frame.
* Body rates Ω = M(Θ) Θ̇ with ``M = [[1, 0, −Sθ], [0, Cφ, SφCθ], [0, −Sφ, CφCθ]]``.
* Quaternions are (w, x, y, z), unit, body → world, Hamilton product.
"""

from __future__ import annotations

import math

from quadctl.core.vec import Mat3, Vec3


def rotation(euler_rad: Vec3) -> Mat3:
    """R(Θ) = Rz(ψ) Ry(θ) Rx(φ), body → world (rows of the 3×3 matrix)."""
    phi, theta, psi = euler_rad
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
        (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        (-st, sf * ct, cf * ct),
    )


def thrust_axis(euler_rad: Vec3) -> Vec3:
    """R(Θ) e3: the body z axis in the world frame (third column of R; the vector of eq. 4)."""
    phi, theta, psi = euler_rad
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)


def euler_rate_matrix(euler_rad: Vec3) -> Mat3:
    """M(Θ), with body rates Ω = M(Θ) Θ̇."""
    phi, theta, _ = euler_rad
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return ((1.0, 0.0, -st), (0.0, cf, sf * ct), (0.0, -sf, cf * ct))


def euler_rate_matrix_inv(euler_rad: Vec3) -> Mat3:
    """M(Θ)⁻¹, with Θ̇ = M⁻¹ Ω. Singular at θ = ±90° (the tilt limit keeps us far away)."""
    phi, theta, _ = euler_rad
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    tt = st / ct
    return ((1.0, sf * tt, cf * tt), (0.0, cf, -sf), (0.0, sf / ct, cf / ct))


def euler_rate_bias(euler_rad: Vec3, euler_rate_rad_s: Vec3) -> Vec3:
    """N(Θ, Θ̇) = Ṁ Θ̇, so that Ω̇ = M Θ̈ + N (the sheet's corrected form of the paper's N)."""
    phi, theta, _ = euler_rad
    dphi, dtheta, dpsi = euler_rate_rad_s
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return (
        -ct * dtheta * dpsi,
        -sf * dphi * dtheta + cf * ct * dphi * dpsi - sf * st * dtheta * dpsi,
        -cf * dphi * dtheta - sf * ct * dphi * dpsi - cf * st * dtheta * dpsi,
    )


Quat = tuple[float, float, float, float]


def quat_from_euler(euler_rad: Vec3) -> Quat:
    """Unit quaternion (w, x, y, z) of R(Θ) = Rz(ψ) Ry(θ) Rx(φ)."""
    phi, theta, psi = euler_rad
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rotation_from_quat(q: Quat) -> Mat3:
    """Rotation matrix (body → world) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def euler_from_rotation(r: Mat3) -> Vec3:
    """ZYX Euler angles (φ, θ, ψ) of a rotation matrix, θ in [−π/2, π/2]."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2][0])))
    roll = math.atan2(r[2][1], r[2][2])
    yaw = math.atan2(r[1][0], r[0][0])
    return (roll, pitch, yaw)


def euler_from_quat(q: Quat) -> Vec3:
    """ZYX Euler angles (φ, θ, ψ) of a unit quaternion (w, x, y, z)."""
    return euler_from_rotation(rotation_from_quat(q))
