"""Gains scheduled on the position telemetry's noise, and the torque lead (issue 22; not in
the paper): core/control/schedule.py and its use in the controller and the config."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from quadctl.config import ConfigError, load_config
from quadctl.core.control.command_filter import CommandFilter
from quadctl.core.control.controller import MAX_OBSERVER_GAP_S, ndo_controller
from quadctl.core.control.observer import DisturbanceObserver
from quadctl.core.control.schedule import (
    LEAD_FILTER_S,
    LEAD_RAMP,
    NoiseSchedule,
    TorqueLead,
    blend,
)
from quadctl.core.trajectory import Hover
from quadctl.core.types import VehicleState
from tests.conftest import REALISTIC_CONFIG

DT = 1 / 250
CONFIG = load_config(REALISTIC_CONFIG)
SCHEDULE = CONFIG.gains.schedule
assert SCHEDULE is not None


def _circle(t_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The paper's circle (1 m, 0.5 rad/s) climbing at 0.1 m/s: a true position and velocity."""
    w = 0.5
    return ((math.cos(w * t_s), math.sin(w * t_s), 1.0 + 0.1 * t_s),
            (-w * math.sin(w * t_s), w * math.cos(w * t_s), 0.1))  # fmt: skip


def _fly(sched: NoiseSchedule, t0_s: float, seconds: float, sigma_m: float, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    t = t0_s
    for _ in range(round(seconds / DT)):
        t += DT
        p, v = _circle(t)
        n = rng.standard_normal(6)
        sched.update(t, tuple(p[i] + sigma_m * n[i] for i in range(3)),  # type: ignore[arg-type]
                     tuple(v[i] + 2 * sigma_m * n[3 + i] for i in range(3)))  # type: ignore[arg-type]  # fmt: skip
    return t


def test_quiet_telemetry_flies_the_quiet_set_and_noise_the_noisy_one_at_once() -> None:
    sched = NoiseSchedule(CONFIG.gains, SCHEDULE, MAX_OBSERVER_GAP_S)
    assert sched.alpha == 1.0 and sched.current.k2 == CONFIG.gains.k2  # takes off robust
    t = _fly(sched, 0.0, 12.0, 0.0)  # noise-free circle: the motion leaves < 1 µm
    assert sched.noise_m < 1e-6
    assert sched.alpha < 0.01 and sched.current.k2 == pytest.approx(SCHEDULE.quiet.k2, rel=0.01)
    # 1 mm of noise (the envelope's quiet EKF) is above noise_high_m: the noisy set within
    # a few samples, not a release time.
    t = _fly(sched, t, 0.1, 0.001, seed=1)
    assert sched.alpha == 1.0 and sched.current.k2 == CONFIG.gains.k2
    assert sched.current.cmd_filter_bw_rad_s == CONFIG.gains.cmd_filter_bw_rad_s
    # quiet again: back with release_s (2 s), not at once
    t = _fly(sched, t, SCHEDULE.release_s, 0.0)
    assert 0.2 < sched.alpha < 0.6
    _fly(sched, t, 5 * SCHEDULE.release_s, 0.0)
    assert sched.alpha < 0.05


def test_the_noise_estimate_is_the_samples_sigma() -> None:
    """White noise of σ per sample reads as σ: the mean over 4 s within 5 % (the estimate
    averages 12 samples, each reading scatters by ~15 %)."""
    sched = NoiseSchedule(CONFIG.gains, SCHEDULE, MAX_OBSERVER_GAP_S)
    rng = np.random.default_rng(2)
    sigma, readings = 0.0003, []
    for k in range(1, 1001):
        sched.update(k * DT, tuple(sigma * rng.standard_normal(3)), (0.0, 0.0, 0.0))  # type: ignore[arg-type]
        readings.append(sched.noise_m)
    assert np.mean(readings[100:]) == pytest.approx(sigma, rel=0.05)
    # between noise_low_m and noise_high_m: a blend of the two sets
    assert 0.2 < sched.alpha < 1.0


def test_a_gap_in_the_samples_goes_back_to_the_noisy_set() -> None:
    sched = NoiseSchedule(CONFIG.gains, SCHEDULE, MAX_OBSERVER_GAP_S)
    t = _fly(sched, 0.0, 12.0, 0.0)
    assert sched.alpha < 0.01
    p, v = _circle(t + 1.0)
    sched.update(t + 1.0, p, v)  # an outage of a second: nothing known of the noise across it
    assert sched.alpha == 1.0
    assert sched.update(t + 1.0, p, v) is sched.current  # the same sample again: no change


def test_the_blend_moves_the_lead_in_first_and_the_filter_by_its_time_constant() -> None:
    q, g = SCHEDULE.quiet, CONFIG.gains
    assert blend(g, SCHEDULE, 1.0).motor_lead_s == g.motor_lead_s == 0.0
    assert blend(g, SCHEDULE, 1.0 - 1.0 / LEAD_RAMP).motor_lead_s == pytest.approx(q.motor_lead_s)
    assert blend(g, SCHEDULE, 0.9).motor_lead_s == pytest.approx(0.3 * q.motor_lead_s)
    half = blend(g, SCHEDULE, 0.5)
    assert half.cmd_filter_bw_rad_s == pytest.approx(0.5 * (q.cmd_filter_bw_rad_s + 15.0))
    # quiet: off (a time constant of 0); noisy: 20 rad/s (50 ms); half-way 25 ms
    assert q.dist_filter_bw_rad_s == 0.0 and blend(g, SCHEDULE, 0.0).dist_filter_bw_rad_s == 0.0
    assert half.dist_filter_bw_rad_s == pytest.approx(40.0)


def test_a_new_observer_gain_keeps_the_estimate_and_converges_at_the_new_rate() -> None:
    obs = DisturbanceObserver((10.0, 10.0, 10.0))
    obs.reset((0.0, 0.0, 0.0))
    d, vel = 2.0, 0.0  # a constant disturbance of 2 m/s² on x, the model's a = 0
    for _ in range(50):
        vel += d * DT
        obs.update((vel, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    before = obs.estimate
    obs.set_gain((50.0, 50.0, 50.0))
    assert obs.estimate == before  # d̂ continuous
    gap = d - before[0]
    for _ in range(20):
        vel += d * DT
        obs.update((vel, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    # d/dt d̂ = −L (d̂ − d): 20 ticks leave e^(−50·0.08) = 1.8 % of the gap at the new L
    # (at the old one e^(−0.8) = 45 %); under 5 % allows the discretization's small bias.
    assert abs(d - obs.estimate[0]) < 0.05 * gap


def test_a_new_command_filter_bandwidth_keeps_its_state() -> None:
    f = CommandFilter(15.0, 1)
    f.reset([0.0])
    for _ in range(20):
        f.update([0.1], DT)
    value, rate = list(f.value), list(f.rate)
    f.set_bandwidth(40.0)
    assert (f.value, f.rate) == (value, rate)
    ref = CommandFilter(40.0, 1)
    ref.value, ref.rate = list(value), list(rate)
    assert f.update([0.1], DT) == ref.update([0.1], DT)


def test_the_torque_lead_is_the_identity_at_zero_and_its_transfer_function_otherwise() -> None:
    lead = TorqueLead()
    assert lead.step((0.3, -0.2, 0.1), 0.0, DT) == (0.3, -0.2, 0.1)
    lead.reset()
    assert lead.step((0.3, -0.2, 0.1), 0.02, DT) == (0.3, -0.2, 0.1)  # a constant: passes whole
    # A 20 rad/s sine, once settled: exactly the discrete filter's response (f_k = f_k−1 +
    # a (u_k − f_k−1), y = u + (T/T_f)(u − f)), and that within a tick's hold of
    # (1 + (T + T_f) s)/(1 + T_f s): gain within 5 %, phase within ω·dt = 0.08 rad.
    T, w = 0.02, 20.0
    lead.reset()
    t = np.arange(0, 3.0, DT)
    out = np.array([lead.step((math.sin(w * tk), 0.0, 0.0), T, DT)[0] for tk in t])
    a, z = 1 - math.exp(-DT / LEAD_FILTER_S), np.exp(1j * w * DT)
    h_z = 1 + (T / LEAD_FILTER_S) * (1 - a / (1 - (1 - a) / z))
    settled = t > 1.0
    expected = abs(h_z) * np.sin(w * t + np.angle(h_z))
    assert np.max(np.abs(out[settled] - expected[settled])) < 1e-9
    h_s = (1 + 1j * w * (T + LEAD_FILTER_S)) / (1 + 1j * w * LEAD_FILTER_S)
    assert abs(h_z) == pytest.approx(abs(h_s), rel=0.05)
    assert abs(np.angle(h_z) - np.angle(h_s)) < w * DT
    assert np.angle(h_s) > 0.3  # the lead: 20° at 20 rad/s


def test_the_controller_takes_off_on_the_noisy_set_and_resets_to_it() -> None:
    ctl = ndo_controller(CONFIG.vehicle, CONFIG.gains)
    state = VehicleState((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctl.reset(state)
    assert ctl.position.k2 == CONFIG.gains.k2 and ctl.cmd_filter.bandwidth_rad_s == 15.0
    ref = Hover((0.0, 0.0, 1.0)).sample(0.0)
    for _ in range(3000):  # 12 s at rest, noise-free: the quiet set
        ctl.step(state, ref, DT)
    assert ctl.position.k2 == pytest.approx(SCHEDULE.quiet.k2, rel=0.01)
    assert ctl.obs_pos.gain_1_s == pytest.approx(SCHEDULE.quiet.l_pos, rel=0.01)
    ctl.reset(state)
    assert ctl.position.k2 == CONFIG.gains.k2 and ctl.obs_pos.gain_1_s == CONFIG.gains.l_pos


def test_attitude_target_profiles_fly_without_schedule_or_lead() -> None:
    # The autopilot flies the attitude there; the quiet set's k2 14/s would meet its loop.
    for gains in CONFIG.attitude_target_gains.values():
        assert gains.schedule is None and gains.motor_lead_s == 0.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"noise_high_m": 0.0001}, r"gains\.schedule\.noise_high_m: must be above noise_low_m"),
        ({"quiet": {"k2": [14.0, 14.0, 12.0], "l_pos": [300.0, 50.0, 50.0],
                    "cmd_filter_bw_rad_s": 40.0, "dist_filter_bw_rad_s": 0.0,
                    "motor_lead_s": 0.02}},
         r"gains\.schedule\.quiet\.l_pos: 300/s is too fast for a 250 Hz loop"),
        ({"quiet": {"k2": [14.0, 14.0, 12.0], "l_pos": [50.0, 50.0, 50.0],
                    "cmd_filter_bw_rad_s": 40.0, "dist_filter_bw_rad_s": 0.0}},
         r"gains\.schedule\.quiet\.motor_lead_s"),
        ({"release": 2.0}, r"gains\.schedule\.release"),
    ],
)  # fmt: skip
def test_a_bad_schedule_is_named_by_its_key(tmp_path: Path, change: dict, message: str) -> None:
    doc = yaml.safe_load(CONFIG.document)
    doc["gains"]["schedule"].update(change)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_the_quiet_sets_lead_may_not_be_below_the_noisy_sets(tmp_path: Path) -> None:
    doc = yaml.safe_load(CONFIG.document)
    doc["gains"]["motor_lead_s"] = 0.05
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"gains\.schedule\.quiet\.motor_lead_s: the quiet set"):
        load_config(path)
