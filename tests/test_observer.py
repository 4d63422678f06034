"""The disturbance observer (eq. 6) against Proposition 1's closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadctl.core.control.observer import DisturbanceObserver

DT = 1 / 250


def _run(gain: float, disturbance, known_accel: tuple[float, float, float], seconds: float):  # type: ignore[no-untyped-def]
    """Feed the observer a vehicle obeying ẍ = a + d(t), ẋ integrated on a 40× finer grid."""
    obs = DisturbanceObserver((gain, gain, gain))
    a = np.array(known_accel)
    v = np.array([0.2, -0.1, 0.0])
    obs.reset(tuple(v), known_accel)
    times, errors = [], []
    sub = 40  # fine integration of ẋ between observer ticks
    t = 0.0
    for _ in range(round(seconds / DT)):
        for _ in range(sub):
            h = DT / sub
            # midpoint rule on ẍ = a + d(t): exact to O(h³) per step, far below the tolerances
            v = v + h * (a + np.array(disturbance(t + h / 2)))
            t += h
        est = obs.update(tuple(v), known_accel, DT)
        obs.begin_interval(known_accel)
        times.append(t)
        errors.append(np.array(est) - np.array(disturbance(t)))
    return np.array(times), np.array(errors)


def test_constant_disturbance_error_decays_like_exp_minus_lt() -> None:
    d = np.array([1.0, -2.0, 0.5])
    gain = 20.0
    t, err = _run(gain, lambda _t: d, (0.3, -0.4, -9.81), 1.0)
    predicted = -np.outer(np.exp(-gain * t), d)
    # Tolerance 0.5 % of |d|: the trapezoid hold of a linear ẋ errs by O((L dt)²/12) ≈ 0.05 %.
    assert np.max(np.abs(err - predicted)) < 0.005 * np.linalg.norm(d)
    # After 5 time constants only e^-5 of d remains, plus the hold's O((L dt)²/12)·|ẍ| bias
    # (ẍ = a + d is −9.3 m/s² on z here): 1 % of d plus 1.2 × that bias.
    accel = np.abs(np.array([0.3, -0.4, -9.81]) + d)
    bias = (gain * DT) ** 2 / 12 * accel
    assert np.all(np.abs(err[t > 5 / gain]) < 0.01 * np.abs(d) + 1.2 * bias)


@pytest.mark.parametrize("gain", [10.0, 20.0, 50.0])
def test_sinusoidal_gust_error_is_bounded_by_ddot_over_l(gain: float) -> None:
    amp, omega = 2.5, 4.0  # the paper's gust: 2.5 sin 4t
    t, err = _run(gain, lambda s: (amp * math.sin(omega * s), 0.0, 0.0), (0.0, 0.0, 0.0), 8.0)
    steady = np.abs(err[t > 1.0, 0])
    bound = amp * omega / gain  # sup|ḋ| / L
    first_order = amp * omega / math.hypot(omega, gain)  # |d̃/d| = ω/√(ω²+L²) for d/dt d̂ = −L(d̂ − d)
    assert steady.max() <= 1.01 * bound
    # The estimate is the predicted first-order lag, not better (that would mean it saw d).
    assert steady.max() == pytest.approx(first_order, rel=0.03)
