"""NED/FRD ↔ z-up conversions: round trips, the sheet's formulas, a known nose-east attitude."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from quadctl.core.frames import rotation
from quadctl.mavlink.codec import (
    TelemetryError,
    attitude_fields,
    decode_attitude,
    decode_position,
    euler_ned_to_up,
    euler_up_to_ned,
    ned_to_up,
    position_fields,
    rates_frd_to_flu,
    up_to_ned,
)

RNG = np.random.default_rng(5)
T_NED_TO_UP = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
F_FLU_TO_FRD = np.diag([1, -1, -1])


def test_position_round_trip_and_axes() -> None:
    assert ned_to_up((1.0, 2.0, -3.0)) == (2.0, 1.0, 3.0)  # north 1, east 2, 3 m up
    for _ in range(20):
        v = tuple(RNG.normal(size=3))
        assert up_to_ned(ned_to_up(v)) == v  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", range(20))
def test_attitude_conversion_is_the_frame_change_of_the_rotation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    euler_ned = (rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3))
    euler_up = euler_ned_to_up(euler_ned)
    r_up = T_NED_TO_UP @ np.array(rotation(euler_ned)) @ F_FLU_TO_FRD
    assert np.array(rotation(euler_up)) == pytest.approx(r_up, abs=1e-12)
    back = euler_up_to_ned(euler_up)
    assert back[0] == pytest.approx(euler_ned[0], abs=1e-12)
    assert back[1] == pytest.approx(euler_ned[1], abs=1e-12)
    assert math.remainder(back[2] - euler_ned[2], math.tau) == pytest.approx(0.0, abs=1e-12)


def test_nose_east_is_zero_yaw_in_the_z_up_frame() -> None:
    assert euler_ned_to_up((0.0, 0.0, math.pi / 2)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    # nose north (NED yaw 0) is +y in the z-up frame: yaw +90°
    assert euler_ned_to_up((0.0, 0.0, 0.0))[2] == pytest.approx(math.pi / 2)
    # nose up 10° in NED (positive pitch raises the nose) is −10° about the left-pointing y axis
    assert euler_ned_to_up((0.0, math.radians(10), math.pi / 2))[1] == pytest.approx(
        -math.radians(10)
    )


def test_yaw_wraps_into_minus_pi_pi() -> None:
    yaw = euler_ned_to_up((0.0, 0.0, -math.pi + 0.1))[2]  # π/2 − (−π + 0.1) = 1.5π − 0.1
    assert -math.pi < yaw <= math.pi
    assert yaw == pytest.approx(-math.pi / 2 - 0.1)


def test_body_rates_and_euler_rates_from_attitude_message() -> None:
    msg = SimpleNamespace(
        time_boot_ms=5, roll=0.1, pitch=-0.2, yaw=1.0, rollspeed=0.3, pitchspeed=0.4, yawspeed=-0.5
    )
    att = decode_attitude(msg)
    assert att.rate_body_rad_s == rates_frd_to_flu((0.3, 0.4, -0.5)) == (0.3, -0.4, 0.5)
    fields = attitude_fields(att.euler_rad, att.rate_body_rad_s)
    for k in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"):
        assert fields[k] == pytest.approx(getattr(msg, k), abs=1e-12)
    # Euler rates: integrating them over a small step reproduces the body-rate rotation.
    h = 1e-6
    r0 = np.array(rotation(att.euler_rad))
    r1 = np.array(rotation(tuple(np.array(att.euler_rad) + h * np.array(att.euler_rate_rad_s))))
    w_hat = r0.T @ (r1 - r0) / h
    assert [w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]] == pytest.approx(att.rate_body_rad_s, abs=1e-5)


def test_position_message_round_trip() -> None:
    msg = SimpleNamespace(time_boot_ms=9, x=1.0, y=-2.0, z=-0.5, vx=0.1, vy=0.2, vz=-0.3)
    pos = decode_position(msg)
    assert pos.pos_m == (-2.0, 1.0, 0.5) and pos.vel_m_s == (0.2, 0.1, 0.3)
    fields = position_fields(pos.pos_m, pos.vel_m_s)
    assert fields == {"x": 1.0, "y": -2.0, "z": -0.5, "vx": 0.1, "vy": 0.2, "vz": -0.3}


@pytest.mark.parametrize(
    "field, value",
    [
        ("roll", math.nan),
        ("yaw", math.inf),
        ("pitch", 2.0),
        ("rollspeed", 1e3),
        ("yawspeed", -math.inf),
    ],
)
def test_corrupt_attitude_is_rejected(field: str, value: float) -> None:
    values = dict(
        time_boot_ms=1, roll=0.0, pitch=0.0, yaw=0.0, rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0
    )
    values[field] = value
    with pytest.raises(TelemetryError):
        decode_attitude(SimpleNamespace(**values))


@pytest.mark.parametrize(
    "field, value", [("x", math.nan), ("vz", math.inf), ("z", -1e6), ("vx", 500.0)]
)
def test_corrupt_position_is_rejected(field: str, value: float) -> None:
    values = dict(time_boot_ms=1, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0)
    values[field] = value
    with pytest.raises(TelemetryError):
        decode_position(SimpleNamespace(**values))
