"""Gains scheduled on the position telemetry's noise, and a lead for the motors' lag.

Neither is in the paper. Its Sec. VII gust (2.5 sin 4t) wants a stiff position loop: a fast
command filter, a fast observer, d̂ unfiltered. On a vehicle whose EKF reports millimetres
of noise that stiffness turns the noise into motor chatter and, with 50 ms motors and 10 ms
of latency, into a tilt failsafe (issue 22's envelope); the filters that stop it lag the
gust (7.7 cm instead of 1.5). The two sets are each right for their vehicle, so the
controller measures which vehicle it flies and blends them (``GainSchedule``).

**The noise.** Each new position sample against the previous one carried by the mean of
their velocities, ``r = p_k − p_{k−1} − ½ (v_k + v_{k−1}) Δt`` per axis. The motion leaves
O(jerk·Δt³) in it (under a micrometre at 250 Hz under the paper's gust); white noise of σ
per sample leaves √2 σ. So σ̂ = √(mean r² / 2), the mean over ``NOISE_WINDOW_S``.

**The blend.** α = clip((σ̂ − noise_low) / (noise_high − noise_low), 0, 1); 1 flies the
``Gains`` fields (the noisy vehicle's set), 0 the ``quiet`` set. α rises at once and falls
with ``release_s``: a noisy vehicle must not fly the stiff set for long, a quiet one can
wait seconds for it. It starts at 1 (a vehicle takes off on the robust set), and a gap in
the samples sets it back to 1: nothing is known of the noise across it.

Blended: k2, l_pos (d̂ kept continuous, ``DisturbanceObserver.set_gain``), the command
filter's bandwidth, d̂'s filter (by its time constant; 0 rad/s is off) and the lead. The
lead comes in ``LEAD_RAMP`` times faster than the rest: half-way, the command filter is
already faster than the noisy set's, which 50 ms motors fly only with the lead (a linear
blend lost the envelope's ``lag-50ms`` flight there).

**The lead** (``TorqueLead``): τ' = τ + T · d/dt[τ low-passed at ``LEAD_FILTER_S``], i.e.
(1 + (T + T_f) s)/(1 + T_f s) on each axis, exact for τ held over the tick. A motor lag τ_m
puts a pole at 1/τ_m into the attitude loop; the lead's zero near it gives back the phase
(with T = 20 ms the 50 ms motors of ``lag-50ms`` fly at the paper's command filter).
At T = 0 it is the identity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadctl.core.params import Gains, GainSchedule
from quadctl.core.vec import Vec3, add, scale, sub

NOISE_WINDOW_S = 0.05  # the noise estimate's averaging time constant
LEAD_FILTER_S = 0.01  # T_f: the lead's derivative filter (its gain tops out at T/T_f)
LEAD_RAMP = 3.0  # the lead is whole from α = 1 − 1/LEAD_RAMP down
# α this close to where it is heading is there: the blend then stops changing (each change
# re-derives the observer's and the filter's discretization, ~10 µs a tick).
ALPHA_SNAP = 0.005


@dataclass(frozen=True)
class Blend:
    """The position gains to fly now, α's share of the noisy set."""

    alpha: float
    k2: Vec3
    l_pos: Vec3
    cmd_filter_bw_rad_s: float
    dist_filter_bw_rad_s: float  # 0 = off
    motor_lead_s: float


def blend(gains: Gains, schedule: GainSchedule, alpha: float) -> Blend:
    """The gains at ``alpha`` (0: ``schedule.quiet``; 1: the ``gains`` fields)."""
    q = schedule.quiet
    # d̂'s filter by its time constant: 0 rad/s (off) is a time constant of 0.
    tc_q = 1.0 / q.dist_filter_bw_rad_s if q.dist_filter_bw_rad_s > 0.0 else 0.0
    tc_n = 1.0 / gains.dist_filter_bw_rad_s if gains.dist_filter_bw_rad_s > 0.0 else 0.0
    tc = tc_q + alpha * (tc_n - tc_q)
    lead_share = min(max((1.0 - alpha) * LEAD_RAMP, 0.0), 1.0)  # of the quiet set's lead
    return Blend(
        alpha=alpha,
        k2=add(q.k2, scale(alpha, sub(gains.k2, q.k2))),
        l_pos=add(q.l_pos, scale(alpha, sub(gains.l_pos, q.l_pos))),
        cmd_filter_bw_rad_s=q.cmd_filter_bw_rad_s
        + alpha * (gains.cmd_filter_bw_rad_s - q.cmd_filter_bw_rad_s),
        dist_filter_bw_rad_s=1.0 / tc if tc > 0.0 else 0.0,
        motor_lead_s=gains.motor_lead_s + lead_share * (q.motor_lead_s - gains.motor_lead_s),
    )


class NoiseSchedule:
    """α from the position samples, and the gains it blends (module docstring)."""

    def __init__(self, gains: Gains, schedule: GainSchedule, max_gap_s: float) -> None:
        self.gains = gains
        self.schedule = schedule
        self.max_gap_s = max_gap_s
        self.reset()

    def reset(self) -> None:
        """The robust set, and a noise estimate at ``noise_high`` until samples show less."""
        self.alpha = 1.0
        self.noise_m = self.schedule.noise_high_m
        self._mean_r2 = 2.0 * self.schedule.noise_high_m**2
        self._last: tuple[float, Vec3, Vec3] | None = None
        self._decay_dt = -1.0
        self._decays = (0.0, 0.0)  # e^(−dt/NOISE_WINDOW_S), e^(−dt/release_s) at _decay_dt
        self.current = blend(self.gains, self.schedule, 1.0)

    def update(self, t_s: float, pos_m: Vec3, vel_m_s: Vec3) -> Blend:
        """Take the position sample of time ``t_s`` (the same sample again changes nothing);
        return the gains to fly."""
        last = self._last
        if last is not None and t_s == last[0]:
            return self.current
        self._last = (t_s, pos_m, vel_m_s)
        if last is None:
            return self.current
        dt = t_s - last[0]
        if not 0.0 < dt <= self.max_gap_s:  # an outage or a clock that went back
            self.reset()
            self._last = (t_s, pos_m, vel_m_s)
            return self.current
        p0, v0 = last[1], last[2]
        h = 0.5 * dt
        rx = pos_m[0] - p0[0] - h * (vel_m_s[0] + v0[0])
        ry = pos_m[1] - p0[1] - h * (vel_m_s[1] + v0[1])
        rz = pos_m[2] - p0[2] - h * (vel_m_s[2] + v0[2])
        r2 = (rx * rx + ry * ry + rz * rz) / 3.0
        s = self.schedule
        if dt != self._decay_dt:
            self._decay_dt = dt
            self._decays = (math.exp(-dt / NOISE_WINDOW_S), math.exp(-dt / s.release_s))
        window, release = self._decays
        self._mean_r2 += (1.0 - window) * (r2 - self._mean_r2)
        self.noise_m = math.sqrt(max(self._mean_r2, 0.0) / 2.0)
        share = (self.noise_m - s.noise_low_m) / (s.noise_high_m - s.noise_low_m)
        target = min(max(share, 0.0), 1.0)
        alpha = self.alpha
        if target >= alpha or alpha - target < ALPHA_SNAP:
            alpha = target
        else:
            alpha += (1.0 - release) * (target - alpha)
        if alpha != self.alpha:
            self.alpha = alpha
            self.current = blend(self.gains, s, alpha)
        return self.current


class TorqueLead:
    """τ + T · d/dt[τ low-passed at LEAD_FILTER_S], per axis (module docstring)."""

    def __init__(self) -> None:
        self._filtered: Vec3 | None = None
        self._dt = -1.0
        self._a = 0.0  # 1 − e^(−dt/LEAD_FILTER_S) at _dt

    def reset(self) -> None:
        self._filtered = None

    def step(self, torque: Vec3, lead_s: float, dt_s: float) -> Vec3:
        f = self._filtered
        if f is None:
            f = torque
        if dt_s != self._dt:
            self._dt, self._a = dt_s, 1.0 - math.exp(-dt_s / LEAD_FILTER_S)
        a = self._a
        f = (f[0] + a * (torque[0] - f[0]), f[1] + a * (torque[1] - f[1]),
             f[2] + a * (torque[2] - f[2]))  # fmt: skip
        self._filtered = f
        if lead_s == 0.0:
            return torque
        k = lead_s / LEAD_FILTER_S  # T · (τ − τ_f)/T_f: T times the filter's derivative
        return (torque[0] + k * (torque[0] - f[0]), torque[1] + k * (torque[1] - f[1]),
                torque[2] + k * (torque[2] - f[2]))  # fmt: skip
