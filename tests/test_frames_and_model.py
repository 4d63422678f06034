"""Rotations, Euler kinematics and the exact Euler-form model against independent forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadctl.core.frames import (
    euler_from_quat,
    euler_rate_bias,
    euler_rate_matrix,
    euler_rate_matrix_inv,
    quat_from_euler,
    rotation,
    rotation_from_quat,
    thrust_axis,
)
from quadctl.core.model import RigidBodyModel
from quadctl.settings import Config

RNG = np.random.default_rng(1)
ATTITUDES = [tuple(RNG.uniform([-1.0, -1.2, -3.1], [1.0, 1.2, 3.1])) for _ in range(20)]


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation a⁻¹ b (crazyflie-lib's comparison of rotations)."""
    c = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def test_pure_90_degree_yaw_turns_x_into_y() -> None:
    r = np.array(rotation((0.0, 0.0, math.pi / 2)))
    assert r @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-15)
    assert r @ np.array([0.0, 1.0, 0.0]) == pytest.approx([-1.0, 0.0, 0.0], abs=1e-15)


def test_positive_pitch_tilts_thrust_forward_and_positive_roll_tilts_it_right() -> None:
    assert thrust_axis((0.0, 0.3, 0.0))[0] > 0  # +x
    assert thrust_axis((0.3, 0.0, 0.0))[1] < 0  # −y (right, in FLU)


@pytest.mark.parametrize("euler", ATTITUDES)
def test_rotation_is_rz_ry_rx_and_third_column_is_eq4(euler: tuple[float, float, float]) -> None:
    phi, theta, psi = euler
    rx = np.array(
        [[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]]
    )
    ry = np.array(
        [[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]]
    )
    rz = np.array(
        [[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]]
    )
    r = np.array(rotation(euler))
    assert _angle_between(rz @ ry @ rx, r) < 1e-7
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(theta),
        math.sin(theta),
        math.cos(psi),
        math.sin(psi),
    )
    eq4 = [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct]
    assert r[:, 2] == pytest.approx(eq4, abs=1e-15)
    assert thrust_axis(euler) == pytest.approx(eq4, abs=1e-15)


@pytest.mark.parametrize("euler", ATTITUDES)
def test_quaternion_round_trip(euler: tuple[float, float, float]) -> None:
    q = quat_from_euler(euler)
    assert _angle_between(np.array(rotation_from_quat(q)), np.array(rotation(euler))) < 1e-7
    assert euler_from_quat(q) == pytest.approx(euler, abs=1e-12)


@pytest.mark.parametrize("euler", ATTITUDES)
def test_m_inverse_and_body_rates(euler: tuple[float, float, float]) -> None:
    m = np.array(euler_rate_matrix(euler))
    w = np.array(euler_rate_matrix_inv(euler))
    assert m @ w == pytest.approx(np.eye(3), abs=1e-12)
    # Ω = M Θ̇ against the angular velocity of R(Θ(t)) by finite difference: [ω]× = Rᵀ Ṙ.
    rates = np.array([0.3, -0.7, 1.1])
    h = 1e-6
    r0 = np.array(rotation(tuple(np.array(euler) - h * rates)))
    r1 = np.array(rotation(tuple(np.array(euler) + h * rates)))
    omega_hat = np.array(rotation(euler)).T @ (r1 - r0) / (2 * h)
    omega = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
    assert m @ rates == pytest.approx(omega, abs=1e-7)


@pytest.mark.parametrize("euler", ATTITUDES[:8])
def test_n_is_m_dot_times_euler_rate(euler: tuple[float, float, float]) -> None:
    rates = np.array([0.4, -0.9, 0.6])
    h = 1e-6
    m_dot = (
        np.array(euler_rate_matrix(tuple(np.array(euler) + h * rates)))
        - np.array(euler_rate_matrix(tuple(np.array(euler) - h * rates)))
    ) / (2 * h)
    assert euler_rate_bias(euler, tuple(rates)) == pytest.approx(m_dot @ rates, abs=1e-8)


@pytest.mark.parametrize("euler", ATTITUDES[:10])
def test_euler_form_matches_body_frame_euler_equations(
    config: Config, euler: tuple[float, float, float]
) -> None:
    """Θ̈ = Φ + Ψ τ (controller's form) equals M⁻¹(Ω̇ − N) with Ω̇ from I Ω̇ = τ − Ω×IΩ − τ_g."""
    model = RigidBodyModel(config.vehicle)
    rates = (0.5, -0.8, 1.3)
    torque = (0.05, -0.02, 0.01)
    h_r = model.rotor_momentum((3.0, 3.5, 3.2, 2.9))
    theta_dd = np.add(model.drift(euler, rates, h_r), model.torque_to_euler_accel(euler, torque))
    omega = euler_rate_matrix(euler)
    body = tuple(np.array(omega) @ np.array(rates))
    omega_dot = np.array(model.body_angular_accel(body, torque, h_r))
    expected = np.array(euler_rate_matrix_inv(euler)) @ (
        omega_dot - np.array(euler_rate_bias(euler, rates))
    )
    assert theta_dd == pytest.approx(expected, abs=1e-10)
    # Ψ⁻¹ maps back: I M (Ψ τ) = τ.
    assert model.euler_accel_to_torque(
        euler, model.torque_to_euler_accel(euler, torque)
    ) == pytest.approx(torque, abs=1e-15)


def test_near_hover_reduces_to_eq4_coefficients(config: Config) -> None:
    """At Θ = 0: φ̈ = r1 θ̇ψ̇ − (1/Ix) θ̇ h_r + q1 U2 (eq. 4, first row) plus the N term eq. 4 drops.

    Eq. 4 takes M ≈ I₃ and so leaves out −N₁ = Cθ θ̇ψ̇; the exact form keeps it.
    """
    model = RigidBodyModel(config.vehicle)
    ix, iy, iz = config.vehicle.inertia_kg_m2
    rates = (0.0, 0.2, 0.3)
    h_r = 0.004
    drift = model.drift((0.0, 0.0, 0.0), rates, h_r)
    r1 = (iy - iz) / ix
    eq4_drift = r1 * 0.2 * 0.3 - 0.2 * h_r / ix
    assert drift[0] == pytest.approx(eq4_drift + 0.2 * 0.3, rel=1e-12)
    h = config.vehicle.arm_length_m
    # τφ = h·U2 with U2 = f4 − f2: q1 = h/Ix.
    assert model.torque_to_euler_accel((0.0, 0.0, 0.0), (h * 1.0, 0.0, 0.0))[0] == pytest.approx(
        h / ix
    )


def test_gyroscopic_term_sign_follows_angular_momentum(config: Config) -> None:
    """Rotor momentum h_r e3, pitch rate q: Ω × (h_r e3) = (q h_r, 0, 0), roll torque −q h_r."""
    model = RigidBodyModel(config.vehicle)
    accel = model.body_angular_accel((0.0, 1.0, 0.0), (0.0, 0.0, 0.0), 0.01)
    assert accel[0] == pytest.approx(-0.01 / config.vehicle.inertia_kg_m2[0])
