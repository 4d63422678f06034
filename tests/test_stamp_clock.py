"""StampClock: telemetry stamps (floored ms on the autopilot's clock) placed on ours."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadctl.mavlink.clock import STAMP_RESOLUTION_S, StampClock

OFFSET_S = 1234.5678  # our monotonic clock minus the autopilot's boot clock


def _run(
    drift: float = 0.0,
    latency_s: tuple[float, float] = (0.0003, 0.0013),  # a UART's 0.3 ms frame plus jitter
    read_delay_s: float = 0.0,
    late_every: int = 0,
    n: int = 5000,
    seed: int = 1,
) -> tuple[np.ndarray, np.ndarray, StampClock]:
    """Samples every 4 ms on an autopilot clock running ``drift`` fast; returns mapped
    times minus the true measurement times on our clock, and the clock's lower bound.
    Every ``late_every``-th sample is read 3 ms late (a tick was running)."""
    rng = np.random.default_rng(seed)
    clock = StampClock()
    err = []
    for k in range(n):
        t = 0.0001 + 0.004 * k  # on a 2.5 ms autopilot loop grid the phase would vary too
        t_autopilot = t * (1 + drift)
        stamp = math.floor(round(t_autopilot * 1e6) / 1000) / 1000  # floored ms, no float noise
        arrival = OFFSET_S + t + rng.uniform(*latency_s)
        read = arrival + read_delay_s + (0.003 if late_every and k % late_every == 0 else 0.0)
        err.append(clock.to_local(stamp, read) - (OFFSET_S + t))
    return np.array(err)[100:], np.array(latency_s), clock  # after the estimate settles


def test_read_on_arrival_times_are_within_the_stamp_resolution_of_the_quickest_delivery() -> None:
    """Mapped − true lies in [λ_min, λ_min + 1 ms]: beyond the shortest latency (a
    constant, which intervals and ages hardly see) only the stamp's rounding is left."""
    err, (lat_min, _), clock = _run()
    assert err.min() >= lat_min - 1e-9
    assert err.max() <= lat_min + STAMP_RESOLUTION_S + 1e-9
    assert clock.restarts == 0


@pytest.mark.parametrize("drift", [0.0, -500e-6, 500e-6])
def test_late_reads_are_bounded_by_the_stamp(drift: float) -> None:
    """Every third sample read 3 ms late (a tick was running), on a clock drifting up to
    500 ppm either way (a crystal's 50 ppm plus NTP's largest slew of CLOCK_MONOTONIC).
    Placed by arrival alone those would be λ + 3 ms off; the stamp keeps every sample
    within λ_min + 1 ms + the offset's rise between quickest deliveries. Measured over
    10 seeds: at most 1.36 ms (no drift) and 2.18 ms (+500 ppm); the bound is 2.5 ms."""
    err, (lat_min, _), _ = _run(drift=drift, late_every=3)
    assert err.min() >= lat_min - 1e-4
    assert err.max() <= lat_min + 0.0025


@pytest.mark.parametrize("drift", [-5e-3, 5e-3])
def test_a_simulators_clock_running_half_a_percent_off_is_followed(drift: float) -> None:
    """PX4 SITL's lockstep clock ran ~0.4 % slow against ours under load (150 ms behind
    after 40 s): the samples must still be placed within the stamp's millisecond of the
    quickest delivery, not taken for ever older (at 1000 ppm allowed they were 150 ms off).
    The skew is measured over two 2 s windows; from then on (8 s in) every sample is within
    λ_min + 3.5 ms, a late read (3 ms) at worst left uncorrected: measured 0.30..3.28 ms
    (slow) and 0.30..2.59 ms (fast), against 150 ms before the skew was tracked."""
    err, (lat_min, _), clock = _run(drift=drift, late_every=3, n=10000)
    settled = err[2000 - 100 :]
    assert settled.min() >= lat_min - 1e-4
    assert settled.max() <= lat_min + 0.0035
    assert clock.skew == pytest.approx(-drift, rel=0.05)  # theirs slow: ours runs ahead
    assert clock.restarts == 0


def test_a_reboot_of_the_autopilot_restarts_the_estimate() -> None:
    """time_boot_ms starts again from 0: the offset jumps by the uptime; the samples are
    placed at their arrival from the first one after the reboot."""
    clock = StampClock()
    for k in range(1, 500):
        clock.to_local(k * 0.004, OFFSET_S + k * 0.004 + 0.0005)
    after_reboot = OFFSET_S + 10.0
    for k in range(1, 50):
        mapped = clock.to_local(k * 0.004, after_reboot + k * 0.004 + 0.0005)
        assert mapped == pytest.approx(after_reboot + k * 0.004 + 0.0005, abs=STAMP_RESOLUTION_S)
    assert clock.restarts == 1
