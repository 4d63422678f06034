"""Three-vector helpers on plain float tuples.

The controller runs every tick on 3-vectors; numpy's per-call overhead (about a
microsecond per operation on arrays this small) would dominate its cost, so the hot
path uses tuples of floats and these helpers. Arrays are for tests, plots and logs.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

ZERO3: Vec3 = (0.0, 0.0, 0.0)
E3: Vec3 = (0.0, 0.0, 1.0)


def vec3(values: object) -> Vec3:
    """Three floats from any length-3 sequence (list, tuple, numpy array)."""
    x, y, z = (float(v) for v in values)  # type: ignore[attr-defined]
    return (x, y, z)


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def mul(a: Vec3, b: Vec3) -> Vec3:
    """Element-wise product: a diagonal gain matrix applied to a vector."""
    return (a[0] * b[0], a[1] * b[1], a[2] * b[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def mat_vec(m: Mat3, v: Vec3) -> Vec3:
    r0, r1, r2 = m
    return (
        r0[0] * v[0] + r0[1] * v[1] + r0[2] * v[2],
        r1[0] * v[0] + r1[1] * v[1] + r1[2] * v[2],
        r2[0] * v[0] + r2[1] * v[1] + r2[2] * v[2],
    )


def is_finite(a: Vec3) -> bool:
    return math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (−π, π]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped
