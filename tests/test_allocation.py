"""The mixer and the eq. 82/83 maps: hover values, round trips, the saturation priority."""

from __future__ import annotations

import numpy as np
import pytest

from quadctl.config import frame_preset
from quadctl.core.allocation import Mixer, PwmMap
from quadctl.core.params import MotorSpec
from quadctl.settings import Config


def test_hover_pulse_width_is_eq82_at_quarter_weight(config: Config, mixer: Mixer) -> None:
    weight = config.vehicle.weight_n
    alloc = mixer.allocate(weight, (0.0, 0.0, 0.0))
    f = weight / 4
    assert alloc.motor_thrust_n == pytest.approx((f,) * 4, rel=1e-14)
    expected = -13.0701 * f * f + 227.6249 * f + 1036.3
    assert alloc.pwm_us == pytest.approx((expected,) * 4, rel=1e-14)
    assert expected == pytest.approx(1629.17, abs=0.01)  # "about 1629 µs for m = 1.3 kg"
    assert not alloc.saturation.any


def test_thrust_ceiling_is_eq82_at_pwm_max(mixer: Mixer) -> None:
    assert mixer.thrust_max_n == pytest.approx(7.261, abs=1e-3)
    assert mixer.pwm.thrust_to_pwm_us(mixer.thrust_max_n) == pytest.approx(2000.0, abs=1e-9)


def test_pwm_round_trip_to_machine_precision(mixer: Mixer) -> None:
    for f in np.linspace(0.0, mixer.thrust_max_n, 101):
        assert mixer.pwm.pwm_to_thrust_n(mixer.pwm.thrust_to_pwm_us(f)) == pytest.approx(
            f, abs=1e-12
        )
    for pwm in np.linspace(1036.3, 2000.0, 101):
        assert mixer.pwm.thrust_to_pwm_us(mixer.pwm.pwm_to_thrust_n(pwm)) == pytest.approx(
            pwm, abs=1e-9
        )


def test_pwm_below_zero_thrust_gives_zero() -> None:
    from quadctl.core.params import PwmPolynomial

    pwm = PwmMap(PwmPolynomial(-13.0701, 227.6249, 1036.3))
    assert pwm.pwm_to_thrust_n(1000.0) == 0.0
    assert pwm.vertex_n == pytest.approx(8.708, abs=1e-3)


def test_plus_layout_is_eq3(config: Config, mixer: Mixer) -> None:
    h = config.vehicle.arm_length_m
    c = 1 / 72.17
    f = (1.0, 2.0, 3.5, 4.25)
    u1, tau = mixer.wrench(f)
    assert u1 == pytest.approx(sum(f))
    assert tau == pytest.approx(
        (h * (f[3] - f[1]), h * (f[2] - f[0]), c * (-f[0] + f[1] - f[2] + f[3])), abs=1e-15
    )


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_mixer_round_trip_inside_feasible_set(config: Config, frame: str) -> None:
    from dataclasses import replace

    motors = tuple(
        MotorSpec(x, y, s, i + 1) for i, (x, y, s) in enumerate(frame_preset(frame, 0.225))
    )
    mixer = Mixer(replace(config.vehicle, frame=frame, motors=motors))
    rng = np.random.default_rng(3)
    for _ in range(200):
        f = tuple(rng.uniform(0.1, mixer.thrust_max_n - 0.1, 4))
        u1, tau = mixer.wrench(f)
        alloc = mixer.allocate(u1, tau)
        assert alloc.motor_thrust_n == pytest.approx(f, abs=1e-12)
        assert not alloc.saturation.any
        assert (alloc.thrust_n, *alloc.torque_n_m) == pytest.approx((u1, *tau), abs=1e-12)


def test_yaw_gives_way_first_and_roll_pitch_and_thrust_are_kept(
    config: Config, mixer: Mixer
) -> None:
    weight = config.vehicle.weight_n
    alloc = mixer.allocate(weight, (0.2, -0.1, 0.5))  # 0.5 N m yaw needs ±9 N differentials
    assert 0.0 <= alloc.saturation.yaw_scale < 1.0
    assert alloc.saturation.roll_pitch_scale == 1.0
    assert not alloc.saturation.thrust_adjusted
    assert alloc.thrust_n == pytest.approx(weight, abs=1e-12)
    assert alloc.torque_n_m[:2] == pytest.approx((0.2, -0.1), abs=1e-12)
    assert alloc.torque_n_m[2] == pytest.approx(0.5 * alloc.saturation.yaw_scale, abs=1e-12)
    assert all(0.0 <= f <= mixer.thrust_max_n for f in alloc.motor_thrust_n)
    assert alloc.saturation.motors_at_limit >= 1


def test_thrust_gives_way_to_roll_pitch_near_the_ceiling(mixer: Mixer) -> None:
    top = 4 * mixer.thrust_max_n
    alloc = mixer.allocate(top, (0.5, 0.0, 0.0))
    assert alloc.saturation.thrust_adjusted
    assert alloc.saturation.roll_pitch_scale == 1.0
    assert alloc.torque_n_m[0] == pytest.approx(0.5, abs=1e-12)
    assert alloc.thrust_n < top


def test_roll_pitch_scaled_when_no_thrust_can_carry_it(mixer: Mixer) -> None:
    alloc = mixer.allocate(10.0, (3.0, 0.0, 0.2))  # 3 N m needs a 13.3 N differential > f_max
    k = alloc.saturation.roll_pitch_scale
    assert 0.0 < k < 1.0
    assert alloc.torque_n_m[0] == pytest.approx(3.0 * k, abs=1e-12)
    assert alloc.saturation.yaw_scale == 0.0
    assert all(-1e-12 <= f <= mixer.thrust_max_n + 1e-12 for f in alloc.motor_thrust_n)


def test_applied_wrench_is_what_the_motors_produce(mixer: Mixer) -> None:
    for wrench in [(30.0, (0.0, 0.0, 0.0)), (-5.0, (0.0, 0.0, 0.0)), (12.0, (1.0, -1.0, 0.3))]:
        alloc = mixer.allocate(*wrench)
        u1, tau = mixer.wrench(alloc.motor_thrust_n)
        assert alloc.thrust_n == u1
        assert alloc.torque_n_m == tau
    assert mixer.allocate(-5.0, (0.0, 0.0, 0.0)).motor_thrust_n == (0.0, 0.0, 0.0, 0.0)
