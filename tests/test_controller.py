"""The composed controller: hover equilibrium, predicted error decay, baseline wiring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadctl.core.control.controller import baseline_controller, ndo_controller
from quadctl.core.trajectory import Hover
from quadctl.core.types import VehicleState
from quadctl.settings import Config
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import LinkTiming, fly, paper_scenario
from quadctl.tools.summary import pwm_steps

HOVER = VehicleState((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_at_rest_at_hover_point_u1_is_mg_and_tau_zero(config: Config) -> None:
    ctl = ndo_controller(config.vehicle, config.gains)
    ctl.reset(HOVER)
    out = ctl.step(HOVER, Hover((0.0, 0.0, 1.0)).sample(0.0), 1 / 250)
    weight = config.vehicle.mass_kg * config.vehicle.gravity_m_s2
    assert out.thrust_cmd_n == weight  # exactly: every error term is 0.0
    assert out.torque_cmd_n_m == (0.0, 0.0, 0.0)
    assert out.pwm_us == pytest.approx((1629.1683,) * 4, abs=1e-4)
    assert out.dist_pos_m_s2 == (0.0, 0.0, 0.0)
    assert not out.saturation.any and not out.tilt_clamped


def test_closed_loop_stays_at_hover(config: Config) -> None:
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 1.0), hover=True)
    ctl = ndo_controller(config.vehicle, config.gains)
    ctl.reset(plant.measure())
    rec = fly(ctl, plant, Hover((0.0, 0.0, 1.0)), 10.0, 250)
    assert np.max(np.abs(rec.pos_m - [0.0, 0.0, 1.0])) < 1e-9
    assert np.max(np.abs(rec.euler_rad)) < 1e-9
    assert np.ptp(rec.pwm_us) < 1e-6


@pytest.mark.parametrize("kind", ["ndo", "baseline"])
def test_vertical_step_follows_predicted_error_dynamics(config: Config, kind: str) -> None:
    """z error obeys s² + (k1+k2)s + (k1k2+1) = 0 (the corrected eq. 52 derivation).

    Level attitude keeps z decoupled. Tolerance 2 % of the step: the controller's
    zero-order hold at 500 Hz delays the loop by about a millisecond.
    """
    factory = ndo_controller if kind == "ndo" else baseline_controller
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 1.0), hover=True)
    ctl = factory(config.vehicle, config.gains)
    ctl.reset(plant.measure())
    step = 0.1
    rec = fly(ctl, plant, Hover((0.0, 0.0, 1.0 + step)), 3.0, 500)
    k1, k2 = config.gains.k1[2], config.gains.k2[2]
    b, c = k1 + k2, k1 * k2 + 1
    disc = math.sqrt(b * b / 4 - c)
    r1, r2 = -b / 2 + disc, -b / 2 - disc
    # e(0) = step, ė(0) = 0
    a1 = step * r2 / (r2 - r1)
    a2 = -step * r1 / (r2 - r1)
    predicted = a1 * np.exp(r1 * rec.t_s) + a2 * np.exp(r2 * rec.t_s)
    error = rec.pos_ref_m[:, 2] - rec.pos_m[:, 2]
    assert np.max(np.abs(error - predicted)) < 0.02 * step
    assert abs(error[-1]) < 0.01 * step


def test_baseline_has_no_observer_and_no_switching(config: Config) -> None:
    ctl = baseline_controller(config.vehicle, config.gains)
    assert ctl.attitude.a_smc == (0.0, 0.0, 0.0)
    moving = VehicleState((0.1, 0.0, 1.0), (0.3, 0.0, 0.0), (0.05, 0.0, 0.0), (0.2, 0.0, 0.0))
    ctl.reset(moving)
    out = ctl.step(moving, Hover((0.0, 0.0, 1.0)).sample(0.0), 1 / 250)
    assert out.dist_pos_m_s2 == (0.0, 0.0, 0.0)
    assert out.dist_att_rad_s2 == (0.0, 0.0, 0.0)


def test_yaw_error_is_wrapped(config: Config) -> None:
    ctl = ndo_controller(config.vehicle, config.gains)
    state = VehicleState(
        (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(179)), (0.0, 0.0, 0.0)
    )
    ctl.reset(state)
    out = ctl.step(state, Hover((0.0, 0.0, 1.0), yaw_rad=math.radians(-179)).sample(0.0), 1 / 250)
    assert out.att_err_rad[2] == pytest.approx(math.radians(2), abs=1e-12)


def test_tilt_clamp_keeps_thrust_from_climbing(config: Config) -> None:
    """A 10 m horizontal error: the tilt is clamped and U1 = Uz/(Cφ Cθ), not ‖U_p‖ unclamped."""
    ctl = ndo_controller(config.vehicle, config.gains)
    ctl.reset(HOVER)
    out = ctl.step(HOVER, Hover((10.0, 0.0, 1.0)).sample(0.0), 1 / 250)
    assert out.tilt_clamped
    fx, fy, fz = out.force_cmd_n
    assert math.atan2(math.hypot(fx, fy), fz) == pytest.approx(config.gains.tilt_max_rad, abs=1e-12)
    assert fz == pytest.approx(config.vehicle.mass_kg * config.vehicle.gravity_m_s2, rel=1e-12)
    assert out.thrust_cmd_n == pytest.approx(fz / math.cos(config.gains.tilt_max_rad), rel=1e-12)


def test_telemetry_out_of_step_with_the_loop_makes_no_pwm_spikes(config: Config) -> None:
    """The paper circle under the gust, with telemetry as a link delivers it: 250 Hz from
    a 400 Hz autopilot loop (2.5/5 ms apart), 0–2 ms late, ms stamps (LinkTiming).

    Given the samples' times (placed by StampClock, as the daemon does), the controller
    makes next to no single-tick spikes (> 100 µs out of line with both neighbours) and
    keeps the tick-to-tick PWM step's p99 under 150 µs. Measured over 3 seeds × 40 s:
    0.4 spikes/s and p99 92 µs, against 4 µs with telemetry in step with the ticks; the
    bounds leave 2× margin. Without the times (every tick a new sample one period after
    the last) the same flight spikes ≥ 10 times a second (measured 34/s): the aliasing
    this guards against, and the proof that the measure sees it.
    """
    timed = [
        pwm_steps(
            paper_scenario(config, "ndo", 20.0, link=LinkTiming(seed=s)).pwm_us[2500:], 1 / 250
        )
        for s in range(2)
    ]
    for steps in timed:
        assert steps.spikes_per_s <= 2.0
        assert steps.step_p99_us <= 150.0
    untimed = paper_scenario(config, "ndo", 20.0, link=LinkTiming(times="none"))
    assert pwm_steps(untimed.pwm_us[2500:], 1 / 250).spikes_per_s >= 10.0


def test_the_disturbance_filter_cuts_rate_noise_and_keeps_a_steady_disturbance(
    config: Config,
) -> None:
    """gains.dist_filter_bw_rad_s (not in the paper): d̂ = z + L·ẋ carries velocity noise
    into the law at gain L; a first-order low-pass at ω cuts white noise's standard
    deviation by √(a/(2−a)), a = 1 − e^(−ω·dt): 0.20 at 20 rad/s and 250 Hz. Asserted below
    0.3 (the d̂ noise is not quite white: z integrates part of it). A constant push passes
    whole: the same d̂ and the same hover once settled, filter or not."""
    from dataclasses import replace

    ref = Hover((0.0, 0.0, 1.0)).sample(0.0)

    def noisy_d_hat_x(bw: float) -> np.ndarray:
        rng = np.random.default_rng(3)
        ctl = ndo_controller(config.vehicle, replace(config.gains, dist_filter_bw_rad_s=bw))
        ctl.reset(HOVER)
        seen = []
        for _ in range(2500):  # 10 s at hover, 1 cm/s of velocity noise
            vx = 0.01 * rng.standard_normal()
            state = VehicleState((0.0, 0.0, 1.0), (vx, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 3)
            seen.append(ctl.step(state, ref, 1 / 250).dist_pos_m_s2[0])
        return np.array(seen[500:])

    raw, filtered = noisy_d_hat_x(0.0), noisy_d_hat_x(20.0)
    assert filtered.std() < 0.3 * raw.std(), (filtered.std(), raw.std())

    class Push:
        def advance(self, t_s: float, dt_s: float) -> None:
            pass

        def accel(self, t_s: float, vel_m_s: object) -> tuple[tuple[float, ...], ...]:
            return (0.5, 0.0, 0.0), (0.0, 0.0, 0.0)

    def settled(bw: float) -> tuple[float, float]:
        plant = Plant(config.vehicle, config.sim, Push())  # type: ignore[arg-type]
        plant.reset(pos_m=(0.0, 0.0, 1.0), hover=True)
        ctl = ndo_controller(config.vehicle, replace(config.gains, dist_filter_bw_rad_s=bw))
        ctl.reset(plant.measure())
        rec = fly(ctl, plant, Hover((0.0, 0.0, 1.0)), 10.0, 250)
        return float(rec.dist_pos_est[-1][0]), float(rec.pos_m[-1][0])

    (d_raw, x_raw), (d_filtered, x_filtered) = settled(0.0), settled(20.0)
    assert d_raw == pytest.approx(0.5, rel=1e-3) and d_filtered == pytest.approx(0.5, rel=1e-3)
    assert abs(x_raw) < 1e-3 and abs(x_filtered) < 1e-3  # held at the hover point either way


def test_with_a_motor_lag_the_observers_are_told_what_the_motors_delivered(
    config: Config,
) -> None:
    """vehicle.motor_time_constant_s (not in the paper's model): an input that steps from
    f0 to f1 at t = 0 is delivered as f1 + (f0 − f1) e^(−t/τ); its mean over [a, b] is
    f1 + (f0 − f1) τ (e^(−a/τ) − e^(−b/τ)) / (b − a). Exact to rounding."""
    from dataclasses import replace

    tau = 0.03
    ctl = ndo_controller(replace(config.vehicle, motor_time_constant_s=tau), config.gains)
    ctl.reset(HOVER, thrust_n=10.0)
    ctl._add_input(0.0, 14.0, (0.1, -0.2, 0.0))
    for a, b in ((0.0, 0.004), (0.004, 0.008), (0.0, 0.1)):
        f, torque = ctl._mean_input(a, b)
        decay = tau * (math.exp(-a / tau) - math.exp(-b / tau)) / (b - a)
        assert f == pytest.approx(14.0 + (10.0 - 14.0) * decay, rel=1e-12)
        assert torque[0] == pytest.approx(0.1 * (1 - decay), rel=1e-12)
        assert torque[1] == pytest.approx(-0.2 * (1 - decay), rel=1e-12)
    # A second step at 4 ms starts from what the motors gave then, not from the command.
    ctl._add_input(0.004, 12.0, (0.0, 0.0, 0.0))
    given = 14.0 + (10.0 - 14.0) * math.exp(-0.004 / tau)
    f, _ = ctl._mean_input(0.004, 0.008)
    decay = tau * (1 - math.exp(-0.004 / tau)) / 0.004
    assert f == pytest.approx(12.0 + (given - 12.0) * decay, rel=1e-12)
    # Without a lag the mean is the command (the paper's model, unchanged).
    plain = ndo_controller(config.vehicle, config.gains)
    plain.reset(HOVER, thrust_n=10.0)
    plain._add_input(0.0, 14.0, (0.1, -0.2, 0.0))
    assert plain._mean_input(0.0, 0.004) == (14.0, (0.1, -0.2, 0.0))


def test_a_modelled_motor_lag_keeps_it_out_of_the_disturbance_estimate(config: Config) -> None:
    """A 10 cm climb with 50 ms motors and no disturbance at all: told the commands, the
    position observer reads the motors' lag as a disturbance (d̂_z swings by 2.6 m/s²,
    measured); told what the motors delivered (the same τ), it stays near zero (0.015).
    Asserted: more than 1, and under a twentieth of that."""
    from dataclasses import replace

    sim = replace(config.sim, motor_time_constant_s=0.05)

    def d_hat_z_swing(model_tau_s: float) -> float:
        vehicle = replace(config.vehicle, motor_time_constant_s=model_tau_s)
        plant = Plant(config.vehicle, sim)
        plant.reset(pos_m=(0.0, 0.0, 1.0), hover=True)
        ctl = ndo_controller(vehicle, config.gains)
        ctl.reset(plant.measure())
        rec = fly(ctl, plant, Hover((0.0, 0.0, 1.1)), 3.0, 250)
        return float(np.abs(rec.dist_pos_est[:, 2]).max())

    told_commands, told_delivered = d_hat_z_swing(0.0), d_hat_z_swing(0.05)
    assert told_commands > 1.0, told_commands
    assert told_delivered < 0.05 * told_commands, (told_delivered, told_commands)
