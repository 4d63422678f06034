"""The plant: physics checks that do not go through the controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadctl.core.frames import rotation_from_quat
from quadctl.settings import Config
from quadctl.sim.disturbance import PaperGust, Turbulence, Wind
from quadctl.sim.plant import Plant


def test_free_fall_from_height_matches_closed_form_then_rests_on_ground(config: Config) -> None:
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 2.0))
    plant.advance(0.5)
    g = config.vehicle.gravity_m_s2
    truth = plant.truth()
    assert truth.pos_m[2] == pytest.approx(
        2.0 - 0.5 * g * 0.25, abs=1e-9
    )  # RK4 is exact for a quadratic
    plant.advance(1.0)
    truth = plant.truth()
    assert truth.on_ground
    assert truth.pos_m[2] == 0.0 and truth.vel_m_s == (0.0, 0.0, 0.0)
    assert plant.touchdown_speed_m_s == pytest.approx(math.sqrt(2 * g * 2.0), rel=0.01)


def test_resting_vehicle_stays_put_under_idle_thrust_and_gust(config: Config) -> None:
    plant = Plant(config.vehicle, config.sim, PaperGust())
    plant.reset(pos_m=(1.0, 2.0, 0.0))
    plant.command_thrust((1.0, 1.0, 1.0, 1.0))  # 4 N < 12.75 N weight
    plant.advance(2.0)
    truth = plant.truth()
    assert truth.pos_m == (1.0, 2.0, 0.0)
    assert truth.on_ground


def test_hover_thrust_holds_altitude(config: Config) -> None:
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 1.0), hover=True)
    plant.advance(5.0)
    assert plant.truth().pos_m == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)


def test_torque_free_spin_conserves_angular_momentum_and_energy(config: Config) -> None:
    """Ω × IΩ only: world-frame angular momentum R I Ω and kinetic energy stay constant."""
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 100.0), hover=True)
    x = list(plant._x)
    x[10:13] = [1.0, 2.0, 3.0]
    plant._x = tuple(x)
    inertia = np.array(config.vehicle.inertia_kg_m2)

    def invariants() -> tuple[np.ndarray, float]:
        t = plant.truth()
        omega = np.array(t.rate_body_rad_s)
        r = np.array(rotation_from_quat(t.quat))
        return r @ (inertia * omega), 0.5 * float(omega @ (inertia * omega))

    # Rotor momentum would add a gyroscopic exchange; opposite spins at equal thrust cancel it.
    l0, e0 = invariants()
    plant.advance(2.0)
    l1, e1 = invariants()
    assert l1 == pytest.approx(l0, rel=1e-8)  # RK4 at 1 kHz: error O(dt⁴) per unit time
    assert e1 == pytest.approx(e0, rel=1e-8)


def test_motor_lag_is_first_order(config: Config) -> None:
    from dataclasses import replace

    sim = replace(config.sim, motor_time_constant_s=0.05)
    plant = Plant(config.vehicle, sim)
    plant.reset(pos_m=(0.0, 0.0, 1.0))
    plant.command_thrust((4.0, 4.0, 4.0, 4.0))
    plant.advance(0.05)
    assert plant.truth().motor_thrust_n[0] == pytest.approx(4.0 * (1 - math.exp(-1)), rel=1e-9)


def test_command_pwm_goes_through_eq82_inverse(config: Config) -> None:
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 1.0))
    plant.command_pwm((1629.1683304543185,) * 4)
    plant.advance(0.001)
    assert plant.truth().motor_thrust_n == pytest.approx(
        (config.vehicle.weight_n / 4,) * 4, rel=1e-12
    )
    plant.command_pwm((2500.0, 900.0, 1000.0, 1036.3))
    plant.advance(0.001)
    assert plant.truth().motor_thrust_n == pytest.approx((plant.mixer.thrust_max_n, 0.0, 0.0, 0.0))


def test_wind_pushes_a_hovering_vehicle_downwind(config: Config) -> None:
    wind = Wind((3.0, 0.0, 0.0), config.sim.drag_n_per_m_s, config.vehicle.mass_kg)
    plant = Plant(config.vehicle, config.sim, wind)
    plant.reset(pos_m=(0.0, 0.0, 10.0), hover=True)
    plant.advance(1.0)
    assert plant.truth().vel_m_s[0] > 0.5


def test_turbulence_statistics_and_seed() -> None:
    a = Turbulence((1.0, 0.5, 0.2), seed=7)
    b = Turbulence((1.0, 0.5, 0.2), seed=7)
    samples = []
    for _ in range(200_000):
        a.advance(0.01)
        b.advance(0.01)
        samples.append(a.value_m_s)
    assert a.value_m_s == b.value_m_s  # seedable: the same seed gives the same gusts
    std = np.std(np.array(samples), axis=0)
    # 200 000 samples correlated over L/V / dt = 6 667 steps (xy): ~30 independent blocks → ±25 %.
    assert std == pytest.approx([1.0, 0.5, 0.2], rel=0.3)
