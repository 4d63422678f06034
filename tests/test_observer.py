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
    obs.reset(tuple(v))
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


def _irregular_run(gain: float, d: np.ndarray, a: np.ndarray, intervals_ms: list[int]):  # type: ignore[no-untyped-def]
    """Measurements at uneven times, ticks between them holding (dt = 0), as a link gives.

    ẍ = a + d is constant, so ẋ is exact at every measurement. Returns the measurement
    times, d̂ there, and whether every holding tick returned the previous d̂ unchanged.
    """
    obs = DisturbanceObserver((gain, gain, gain))
    v = np.array([0.2, -0.1, 0.0])
    obs.reset(tuple(v))
    t, times, est, holds_kept = 0.0, [], [], True
    for k in range(500):
        dt = intervals_ms[k % len(intervals_ms)] / 1000
        if dt == 0:  # a tick with no new sample
            before = obs.estimate
            holds_kept &= obs.update(tuple(v), tuple(a), 0.0) == before
            continue
        t += dt
        v = v + dt * (a + d)
        est.append(obs.update(tuple(v), tuple(a), dt))
        times.append(t)
    return np.array(times), np.array(est), holds_kept


def test_uneven_measurement_times_follow_the_same_exponential() -> None:
    """With the true interval between samples (ms jitter, a missed tick then a double
    interval), d̂ still follows d(1 − e^(−Lt)); a tick without a sample holds d̂ exactly.

    Tolerance as for the even case, with the longest interval (12 ms): 0.5 % of |d| plus
    1.2 × the forcing hold's O((L dt)²/12)·|ẍ| bias per axis.
    """
    d, a, gain = np.array([1.0, -2.0, 0.5]), np.array([0.3, -0.4, -9.81]), 20.0
    times, est, holds_kept = _irregular_run(gain, d, a, [4, 3, 5, 0, 8, 4, 4, 0, 0, 12, 4])
    assert holds_kept
    predicted = np.outer(1 - np.exp(-gain * times), d)
    bias = (gain * 0.012) ** 2 / 12 * np.abs(a + d)
    assert np.all(np.abs(est - predicted) <= 0.005 * np.linalg.norm(d) + 1.2 * bias)


def test_uneven_times_taken_as_loop_periods_bias_the_estimate() -> None:
    """The control for the test above: the same samples, each taken as 4 ms after the last
    (what the daemon did before it used the samples' times), leave d̂ off by far more."""
    d, a, gain = np.array([1.0, -2.0, 0.5]), np.array([0.3, -0.4, -9.81]), 20.0
    obs = DisturbanceObserver((gain, gain, gain))
    v = np.array([0.2, -0.1, 0.0])
    obs.reset(tuple(v))
    errs = []
    for k in range(500):
        dt = [4, 3, 5, 8, 4, 4, 12, 4][k % 8] / 1000  # the true intervals
        v = v + dt * (a + d)
        est = obs.update(tuple(v), tuple(a), DT)  # told 4 ms every time
        if k > 250:
            errs.append(np.abs(np.array(est) - d))
    assert np.max(errs) > 0.1 * np.linalg.norm(d)


def test_resume_after_an_outage_keeps_the_estimate_and_converges() -> None:
    """After a gap, integrating across it would step d̂ by about L·Δẋ/2; resume keeps d̂
    (never more than 1 % of |d| further off than before the gap) and the estimate is
    within 1 % of d again 5/L later."""
    d, a, gain = np.array([1.0, -2.0, 0.5]), np.array([0.0, 0.0, 0.0]), 20.0
    obs = DisturbanceObserver((gain, gain, gain))
    v = np.zeros(3)
    obs.reset(tuple(v))
    for _ in range(250):  # converge first: d̂ ≈ d
        v = v + DT * (a + d)
        obs.update(tuple(v), tuple(a), DT)
    before = np.array(obs.estimate)
    v = v + np.array([3.0, -1.0, 2.0])  # a second without telemetry: ẋ is anywhere now
    assert np.array(obs.resume(tuple(v))) == pytest.approx(before)
    for _ in range(round(5 / gain / DT)):
        v = v + DT * (a + d)
        est_now = np.array(obs.update(tuple(v), tuple(a), DT))
        assert np.all(np.abs(est_now - d) <= np.abs(before - d) + 0.01 * np.linalg.norm(d))
    assert np.max(np.abs(est_now - d)) < 0.01 * np.linalg.norm(d)
