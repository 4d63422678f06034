"""The velocity bias estimate (core/control/velocity_bias.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quadctl.core.control.controller import ndo_controller
from quadctl.core.control.velocity_bias import VelocityBias
from quadctl.core.trajectory import Hover
from quadctl.settings import Config
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import fly

RATE_HZ = 250.0


def run(vb: VelocityBias, seconds: float, pos, vel) -> tuple[float, float, float]:
    n = int(seconds * RATE_HZ)
    for k in range(n + 1):
        t = k / RATE_HZ
        vb.update(t, pos(t), vel(t))
    return vb.bias


def test_a_constant_velocity_bias_is_found_on_a_circle() -> None:
    # The paper's circle (0.5 m, 10 s a turn) with the velocity 2 cm/s off in x and y, as
    # ArduCopter SITL's estimate was in wind. b̂ rises from 0 as 1 − e^(−t/τ): after 6 τ it
    # is within 0.25 % (5e-5 m/s); the circle through the sampled filters adds ~1e-5 m/s.
    w, r, b = 2 * math.pi / 10, 0.5, (-0.02, 0.019, 0.0)
    vb = VelocityBias(tau_s=5.0, limit_m_s=0.1)
    got = run(
        vb,
        30.0,
        lambda t: (r * math.cos(w * t), r * math.sin(w * t), 1.0),
        lambda t: (-r * w * math.sin(w * t) + b[0], r * w * math.cos(w * t) + b[1], b[2]),
    )
    assert all(abs(g - e) < 2e-4 for g, e in zip(got, b, strict=True)), got


def test_a_velocity_consistent_with_the_position_is_left_alone() -> None:
    # A climb and a circle, the velocity the position's exact derivative: no bias. The only
    # error is the filters' sampled hold of a moving signal, O(dt) of the circle's speed.
    w, r = 2 * math.pi / 10, 0.5
    vb = VelocityBias(tau_s=5.0, limit_m_s=0.1)
    got = run(
        vb,
        30.0,
        lambda t: (r * math.cos(w * t), r * math.sin(w * t), 0.2 * t),
        lambda t: (-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.2),
    )
    assert all(abs(g) < 1e-3 for g in got), got


def test_the_correction_is_limited_and_a_repeated_sample_changes_nothing() -> None:
    vb = VelocityBias(tau_s=1.0, limit_m_s=0.05)
    got = run(vb, 10.0, lambda t: (0.0, 0.0, 0.0), lambda t: (1.0, -1.0, 0.0))
    assert got == (0.05, -0.05, 0.0)
    assert vb.update(10.0, (5.0, 5.0, 5.0), (0.0, 0.0, 0.0)) == got
    vb.reset()
    assert vb.update(11.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)


def hover_offset_m(config: Config, tau_s: float, bias: tuple[float, float, float]) -> np.ndarray:
    """The mean true position error over the last 5 s of 40 s at hover, the controller told a
    velocity ``bias`` m/s off."""
    gains = dataclasses.replace(config.gains, velocity_bias_tau_s=tau_s)
    plant = Plant(config.vehicle, config.sim)
    plant.reset(pos_m=(0.0, 0.0, 1.0), hover=True)
    ctl = ndo_controller(config.vehicle, gains)
    ctl.reset(plant.measure())
    rec = fly(ctl, plant, Hover((0.0, 0.0, 1.0)), 40.0, 250, velocity_bias_m_s=bias)
    last = rec.t_s >= rec.t_s[-1] - 5.0
    return np.asarray(rec.pos_m[last] - [0.0, 0.0, 1.0]).mean(axis=0)


def test_the_paper_law_holds_a_velocity_bias_as_a_steady_offset_and_the_correction_removes_it(
    config: Config,
) -> None:
    # Told v = v_true + b, at rest the law sees ė1 = −b (e1 = p_r − p) and settles where
    # e1 + K1 ė1 + K2 (ė1 + K1 e1) = 0: e1 = (K1 + K2) b / (1 + K1 K2), the vehicle at p = −e1.
    # The true position is what the plant did; 2 % covers the discrete loop.
    bias = (0.02, -0.02, 0.01)
    k1, k2 = np.asarray(config.gains.k1), np.asarray(config.gains.k2)
    expected = -(k1 + k2) / (1 + k1 * k2) * np.asarray(bias)
    off = hover_offset_m(config, 0.0, bias)
    assert np.allclose(off, expected, rtol=0.02, atol=1e-5), (off, expected)
    # With the estimate on (τ 5 s): 40 s is 8 τ, the offset left is e^-7 ≈ 0.1 % of it over
    # the last 5 s; 2 % of the uncorrected offset leaves room for the loop's discreteness.
    corrected = hover_offset_m(config, 5.0, bias)
    assert np.all(np.abs(corrected) <= 0.02 * np.abs(expected)), (corrected, expected)
