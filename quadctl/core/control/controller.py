"""The composed controller: NDOs + position backstepping + attitude BS-SMC + mixer.

One tick (``step``), in order:

0. (not in the paper, ``gains.velocity_bias_tau_s``) the measured velocity corrected by its
   slow bias against the position's rate (``velocity_bias.py``), for everything below;
1. each observer whose subsystem has a new sample integrates over the interval since the
   previous one, with the model acceleration averaged over it under the inputs applied
   then, and gives d̂_p, d̂_Θ (a subsystem without a new sample holds its d̂);
2. position backstepping → U_p, U1 and the raw attitude reference (φ_r, θ_r);
3. the command filter → Θ_r, Θ̇_r, Θ̈_r (yaw and its derivatives from the trajectory);
4. attitude BS-SMC → U_Θ → τ = I M(Θ) U_Θ;
5. the mixer → saturated motor thrusts, PWM, and the **applied** (U1, τ), which is what
   the observers are told the motors did from this tick on.

On a real link, samples arrive out of step with the loop (at 250 Hz from a 400 Hz
autopilot loop, 2.5 and 5 ms apart, 0–4 ms before the tick that uses them): ``times``
says when each was measured, on the tick's clock. Taking every tick for a new sample
one period after the last, and the last input for the whole interval, puts an error of
about L·ẍ·δt into d̂ at every irregular sample: single-tick PWM spikes of 200–400 µs
under the paper's gust (scripts/bench_smoothness.py). Without ``times`` every tick is a
sample taken at the tick (in-process flights), and the two ways agree exactly.

The baseline the paper compares against is the same law with d̂ ≡ 0 and A = 0
(``baseline_controller``).

With ``attitude_loop=False`` (the attitude-target output profiles, ``position_controller``)
steps 4 and 5 belong to the autopilot: the tick ends at U1 and the filtered Θ_r, Θ̇_r, which
the autopilot's own attitude and rate loops follow. d̂_Θ and the sliding-mode law are not
computed; the position observer is told that U1 (within what four motors can give) was
applied along the measured thrust axis, so what the autopilot's loops make of it (their lag,
its thrust map's error) shows up in d̂_p, where the position law cancels it.

Size: the one tick of the law, in the order above, with its state between ticks; each
equation lives in the module its step names.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Protocol

from quadctl.core.allocation import Mixer
from quadctl.core.control.attitude import AttitudeCommand, AttitudeSlidingMode
from quadctl.core.control.command_filter import CommandFilter
from quadctl.core.control.observer import DisturbanceObserver
from quadctl.core.control.position import PositionBackstepping
from quadctl.core.control.schedule import Blend, NoiseSchedule, TorqueLead
from quadctl.core.control.velocity_bias import VelocityBias
from quadctl.core.frames import thrust_axis
from quadctl.core.model import RigidBodyModel
from quadctl.core.params import Gains, VehicleParams
from quadctl.core.types import ControlOutput, Reference, SampleTimes, VehicleState
from quadctl.core.vec import ZERO3, Vec3, add, scale, sub, wrap_pi

# Longer than this between two measurements and the forcing held over the interval means
# nothing (a link outage): the observer restarts at the new measurement, keeping its d̂.
# 50 ms is a dozen samples at 250 Hz, well past the 0/2-samples-a-tick jitter of a link.
MAX_OBSERVER_GAP_S = 0.05
# Inputs remembered for attributing them to sample intervals: 64 ticks (0.26 s at 250 Hz)
# covers any interval short of MAX_OBSERVER_GAP_S at rates up to 1 kHz.
INPUT_HISTORY = 64
# Samples are carried forward to the tick by at most this (a few periods of a healthy
# link); older telemetry is the failsafe's business, not the predictor's.
MAX_PREDICTION_S = 0.02
# The velocity bias the laws are corrected by at most, per axis: more is an estimator fault
# to see (the tracking gets worse), not something to hide.
VELOCITY_BIAS_LIMIT_M_S = 0.1


class Controller(Protocol):
    """Every flight controller: memory in attributes, ``dt`` passed in, no clock reads."""

    def reset(self, state: VehicleState, thrust_n: float | None = None) -> None:
        """Forget all memory; ``thrust_n`` is the thrust applied now (default: the weight)."""
        ...

    def step(
        self,
        state: VehicleState,
        ref: Reference,
        dt_s: float,
        times: SampleTimes | None = None,
    ) -> ControlOutput:
        """One control tick ``dt_s`` after the previous one.

        ``times``: when this tick runs and when the position and attitude in ``state``
        were measured, or None when every tick measures the vehicle at the tick.
        """
        ...


class NdoBacksteppingController:
    def __init__(
        self,
        vehicle: VehicleParams,
        gains: Gains,
        mixer: Mixer | None = None,
        *,
        use_observer: bool = True,
        use_switching: bool = True,
        attitude_loop: bool = True,
    ) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.use_observer = use_observer
        self.attitude_loop = attitude_loop
        self.model = RigidBodyModel(vehicle)
        self.mixer = mixer if mixer is not None else Mixer(vehicle)
        self.position = PositionBackstepping(gains, vehicle.mass_kg, vehicle.gravity_m_s2)
        self.attitude = AttitudeSlidingMode(gains, use_switching=use_switching)
        self.obs_pos = DisturbanceObserver(gains.l_pos)
        self.obs_att = DisturbanceObserver(gains.l_att)
        self.cmd_filter = CommandFilter(gains.cmd_filter_bw_rad_s, 2)
        self._dist_bw_rad_s = gains.dist_filter_bw_rad_s  # d̂'s filter now (0: off)
        self._d_pos_f: Vec3 = ZERO3  # d̂ as the laws use it (gains.dist_filter_bw_rad_s)
        self._d_att_f: Vec3 = ZERO3
        self._rotor_momentum = 0.0
        # (start s, thrust N, torque N m) of each input, on the tick clock
        self._inputs: deque[tuple[float, float, Vec3]] = deque(maxlen=INPUT_HISTORY)
        # What the motors delivered when each input began, (thrust, torque), in step with
        # ``_inputs`` (the previous input, at once, without a motor lag).
        self.motor_tau_s = vehicle.motor_time_constant_s
        self._delivered: deque[tuple[float, Vec3]] = deque(maxlen=INPUT_HISTORY)
        self._clock_s = 0.0  # the tick clock when no SampleTimes are given
        self._pos_last: tuple[float, Vec3] | None = None  # (time, thrust axis) of the sample
        self._att_last: tuple[float, Vec3, Vec3] | None = None  # (time, Θ, drift)
        self._timed = False
        self._ready = False
        # Not in the paper (core.control.schedule): the gains blended by the measured noise,
        # and the lead for the motors' lag.
        self.schedule = (
            NoiseSchedule(gains, gains.schedule, MAX_OBSERVER_GAP_S)
            if gains.schedule is not None
            else None
        )
        self._blend: Blend | None = None  # the blend in force
        self._lead_s = gains.motor_lead_s
        self.lead = TorqueLead() if gains.motor_lead_s > 0.0 or self.schedule is not None else None
        self.velocity_bias = (
            VelocityBias(gains.velocity_bias_tau_s, VELOCITY_BIAS_LIMIT_M_S)
            if gains.velocity_bias_tau_s > 0.0
            else None
        )

    def reset(self, state: VehicleState, thrust_n: float | None = None) -> None:
        thrust = self.vehicle.weight_n if thrust_n is None else thrust_n
        m = self.model
        self._rotor_momentum = m.rotor_momentum((thrust / 4,) * 4)
        self._inputs.clear()
        self._inputs.append((-math.inf, thrust, ZERO3))
        self._delivered.clear()
        self._delivered.append((thrust, ZERO3))
        euler, rate = state.euler_rad, state.euler_rate_rad_s
        self.obs_pos.reset(state.vel_m_s)
        self.obs_att.reset(rate)
        self._d_pos_f = self._d_att_f = ZERO3
        # Without SampleTimes, the reset state is the sample at t = 0 of the tick clock;
        # with them, the first sample after the reset starts the observers' integration.
        self._clock_s = 0.0
        self._pos_last = (0.0, thrust_axis(euler))
        self._att_last = (0.0, euler, m.drift(euler, rate, self._rotor_momentum))
        self._timed = False  # whether steps have come with SampleTimes since the reset
        self.cmd_filter.reset([euler[0], euler[1]])
        if self.schedule is not None:
            self.schedule.reset()
            self._apply(self.schedule.current)
        if self.lead is not None:
            self.lead.reset()
        if self.velocity_bias is not None:
            self.velocity_bias.reset()
        self._ready = True

    def _apply(self, b: Blend) -> None:
        """Fly the scheduled gains ``b`` from this tick on."""
        if b is self._blend:
            return
        self._blend = b
        self.position.k2 = b.k2
        self.obs_pos.set_gain(b.l_pos)
        self.cmd_filter.set_bandwidth(b.cmd_filter_bw_rad_s)
        self._dist_bw_rad_s = b.dist_filter_bw_rad_s
        self._lead_s = b.motor_lead_s

    def _mean_input(self, t0_s: float, t1_s: float) -> tuple[float, Vec3]:
        """Time-weighted mean of the applied (thrust, torque) over [t0, t1].

        With a motor lag τ (vehicle.motor_time_constant_s > 0; not in the paper) "applied"
        is what the motors delivered: each input's first-order response from what they
        gave when it began, integrated exactly. Told the commands instead, d̂ takes the lag
        for a disturbance and cancels it a lag too late (with 50 ms motors the loop fought
        itself in the envelope sweep). Without a lag each input is delivered as commanded."""
        tau_m = self.motor_tau_s
        start, f, tau = self._inputs[-1]
        if start <= t0_s and tau_m == 0.0:  # one input over the whole interval (in step)
            return f, tau
        total = thrust = 0.0
        tx = ty = tz = 0.0
        end = math.inf
        for (start, f, tau), (f0, tau0) in zip(
            reversed(self._inputs), reversed(self._delivered), strict=True
        ):
            a, b = max(t0_s, start), min(t1_s, end)
            w = b - a
            if w > 0.0:
                # ∫ c + (d0 − c) e^(−(t−s)/τ) dt over [a, b]; d0 = c without a lag
                k = (
                    tau_m * (math.exp(-(a - start) / tau_m) - math.exp(-(b - start) / tau_m))
                    if tau_m > 0.0 and start > -math.inf
                    else 0.0
                )
                total += w
                thrust += w * f + (f0 - f) * k
                tx += w * tau[0] + (tau0[0] - tau[0]) * k
                ty += w * tau[1] + (tau0[1] - tau[1]) * k
                tz += w * tau[2] + (tau0[2] - tau[2]) * k
            if start <= t0_s:
                break
            end = start
        if total <= 0.0:
            return self._delivered_at(t1_s)
        return thrust / total, (tx / total, ty / total, tz / total)

    def _delivered_at(self, t_s: float) -> tuple[float, Vec3]:
        """(thrust, torque) the motors give at ``t_s`` under the latest input: first order,
        τ = vehicle.motor_time_constant_s, from what they gave when that input began (the
        input itself without a lag)."""
        start, f, tau = self._inputs[-1]
        if self.motor_tau_s == 0.0:
            return f, tau
        f0, tau0 = self._delivered[-1]
        e = math.exp(-(t_s - start) / self.motor_tau_s) if start > -math.inf else 0.0
        return f + (f0 - f) * e, (tau[0] + (tau0[0] - tau[0]) * e,
                                  tau[1] + (tau0[1] - tau[1]) * e,
                                  tau[2] + (tau0[2] - tau[2]) * e)  # fmt: skip

    def _add_input(self, t_s: float, thrust_n: float, torque_n_m: Vec3) -> None:
        self._delivered.append(self._delivered_at(t_s))  # before the new input replaces it
        self._inputs.append((t_s, thrust_n, torque_n_m))

    def _observe_position(self, t_s: float, vel: Vec3, axis: Vec3, gap_s: float) -> Vec3:
        assert self._pos_last is not None
        t_last, axis_last = self._pos_last
        dt = t_s - t_last
        if dt == 0.0:
            return self.obs_pos.estimate  # the same sample as last tick
        self._pos_last = (t_s, axis)
        if not 0.0 < dt <= gap_s:  # an outage, or a clock that went back (reboot)
            return self.obs_pos.resume(vel)
        thrust, _ = self._mean_input(t_last, t_s)
        # a = R e3 U1/m − g e3: the axis averaged over the interval (trapezoid), U1 as applied
        mean_axis = scale(0.5, add(axis_last, axis))
        return self.obs_pos.update(vel, self.model.translational_accel(mean_axis, thrust), dt)

    def _observe_attitude(
        self, t_s: float, euler: Vec3, rate: Vec3, drift: Vec3, gap_s: float
    ) -> Vec3:
        assert self._att_last is not None
        t_last, euler_last, drift_last = self._att_last
        dt = t_s - t_last
        if dt == 0.0:
            return self.obs_att.estimate
        self._att_last = (t_s, euler, drift)
        if not 0.0 < dt <= gap_s:
            return self.obs_att.resume(rate)
        _, torque = self._mean_input(t_last, t_s)
        m = self.model
        # a = Φ + Ψ(Θ)τ: the trapezoid in the state, τ averaged as applied
        accel = scale(
            0.5,
            add(
                add(drift_last, drift),
                add(
                    m.torque_to_euler_accel(euler_last, torque),
                    m.torque_to_euler_accel(euler, torque),
                ),
            ),
        )
        return self.obs_att.update(rate, accel, dt)

    def _filter_disturbances(self, d_pos: Vec3, d_att: Vec3, dt_s: float) -> tuple[Vec3, Vec3]:
        """d̂ through a first-order low-pass at ``gains.dist_filter_bw_rad_s`` (exact for d̂
        held over the tick). Not the paper's: its d̂ = z + L·ẋ carries the measured rate's
        noise at gain L into U1 and τ every tick (with 5 mm of EKF noise, 477 µs of PWM step
        RMS in the envelope sweep); a slow disturbance passes with a small lag."""
        a = 1.0 - math.exp(-self._dist_bw_rad_s * dt_s)
        fp, fa = self._d_pos_f, self._d_att_f
        self._d_pos_f = (fp[0] + a * (d_pos[0] - fp[0]), fp[1] + a * (d_pos[1] - fp[1]),
                         fp[2] + a * (d_pos[2] - fp[2]))  # fmt: skip
        self._d_att_f = (fa[0] + a * (d_att[0] - fa[0]), fa[1] + a * (d_att[1] - fa[1]),
                         fa[2] + a * (d_att[2] - fa[2]))  # fmt: skip
        return self._d_pos_f, self._d_att_f

    def _predict(
        self,
        state: VehicleState,
        times: SampleTimes,
        d_pos: Vec3,
        d_att: Vec3,
        drift: Vec3,
        axis: Vec3,
    ) -> VehicleState:
        """The state carried from its samples' times to the tick, by the model with d̂.

        The laws act on the vehicle as it is now; fed a sample 0–4 ms old (how old
        depends on the tick), their rate feedback alone moves τ by about K·Θ̈·δt from
        tick to tick. Second order over the age, capped at MAX_PREDICTION_S.
        """
        m = self.model
        age_pos, age_att = _age(times.tick_s, times.pos_s), _age(times.tick_s, times.att_s)
        euler, rate = state.euler_rad, state.euler_rate_rad_s
        thrust, torque = self._mean_input(times.tick_s - age_att, times.tick_s)
        acc_att = add(add(drift, m.torque_to_euler_accel(euler, torque)), d_att)
        euler_now = add(add(euler, scale(age_att, rate)), scale(0.5 * age_att**2, acc_att))
        rate_now = add(rate, scale(age_att, acc_att))
        if age_pos != age_att:
            thrust, _ = self._mean_input(times.tick_s - age_pos, times.tick_s)
        acc_pos = add(m.translational_accel(axis, thrust), d_pos)
        vel = state.vel_m_s
        pos_now = add(add(state.pos_m, scale(age_pos, vel)), scale(0.5 * age_pos**2, acc_pos))
        vel_now = add(vel, scale(age_pos, acc_pos))
        return VehicleState(pos_now, vel_now, euler_now, rate_now)

    def step(
        self,
        state: VehicleState,
        ref: Reference,
        dt_s: float,
        times: SampleTimes | None = None,
    ) -> ControlOutput:
        if not self._ready:
            self.reset(state)
        m = self.model
        euler, rate = state.euler_rad, state.euler_rate_rad_s
        axis = thrust_axis(euler)
        drift = m.drift(euler, rate, self._rotor_momentum)

        if times is None:
            self._clock_s += dt_s
            times = SampleTimes(self._clock_s, self._clock_s, self._clock_s)
            gap_s = math.inf
        else:
            gap_s = MAX_OBSERVER_GAP_S
            if not self._timed:  # the first sample on the real clock: start there
                self._timed = True
                _, thrust, torque = self._inputs[-1]
                self._inputs.clear()
                self._inputs.append((-math.inf, thrust, torque))
                self._delivered.clear()
                self._delivered.append((thrust, torque))
                self._pos_last = (math.inf, axis)  # any interval to it reads as a restart
                self._att_last = (math.inf, euler, drift)
        if self.velocity_bias is not None:
            bias = self.velocity_bias.update(times.pos_s, state.pos_m, state.vel_m_s)
            state = VehicleState(state.pos_m, sub(state.vel_m_s, bias), euler, rate)
        if self.schedule is not None:
            self._apply(self.schedule.update(times.pos_s, state.pos_m, state.vel_m_s))
        if self.use_observer:
            d_pos = self._observe_position(times.pos_s, state.vel_m_s, axis, gap_s)
            d_att = (
                self._observe_attitude(times.att_s, euler, rate, drift, gap_s)
                if self.attitude_loop
                else ZERO3
            )
        else:
            d_pos = d_att = ZERO3
        late = times.pos_s != times.tick_s or times.att_s != times.tick_s
        if late and self.use_observer:
            # d̂ moves with the disturbance; held at its sample's value it would step at
            # each tick without a new sample (the command filter's ω² then turns that step
            # into a torque spike).
            d_pos = self.obs_pos.extrapolate(_age(times.tick_s, times.pos_s))
            if self.attitude_loop:
                d_att = self.obs_att.extrapolate(_age(times.tick_s, times.att_s))
        if self._dist_bw_rad_s > 0.0 and self.use_observer:
            d_pos, d_att = self._filter_disturbances(d_pos, d_att, dt_s)
        elif self.schedule is not None:  # off for now: the filter starts from d̂ when it opens
            self._d_pos_f, self._d_att_f = d_pos, d_att
        if late:
            state = self._predict(state, times, d_pos, d_att, drift, axis)
            # Φ(Θ, Θ̇) stays the sample's: its terms are products of rates, which change
            # by a percent or so over the few ms carried (and it costs a fifth of a tick).
            euler, rate = state.euler_rad, state.euler_rate_rad_s

        pos = self.position.step(state, ref, d_pos)
        (roll_r, pitch_r), (roll_rate_r, pitch_rate_r), (roll_acc_r, pitch_acc_r) = (
            self.cmd_filter.update([pos.roll_ref_rad, pos.pitch_ref_rad], dt_s)
        )
        att_ref = (roll_r, pitch_r, ref.yaw_rad)
        att_rate_ref = (roll_rate_r, pitch_rate_r, ref.yaw_rate_rad_s)
        att_acc_ref = (roll_acc_r, pitch_acc_r, ref.yaw_acc_rad_s2)
        if self.attitude_loop:
            att = self.attitude.step(euler, rate, att_ref, att_rate_ref, att_acc_ref, drift, d_att)
            torque_cmd = m.euler_accel_to_torque(euler, att.euler_accel_rad_s2)
            if self.lead is not None:
                torque_cmd = self.lead.step(torque_cmd, self._lead_s, dt_s)
            alloc = self.mixer.allocate(pos.thrust_n, torque_cmd)
        else:
            torque_cmd = ZERO3
            alloc = self.mixer.collective(pos.thrust_n)
            att = AttitudeCommand(
                ZERO3,
                (att_ref[0] - euler[0], att_ref[1] - euler[1], wrap_pi(att_ref[2] - euler[2])),
                ZERO3,
            )

        self._add_input(times.tick_s, alloc.thrust_n, alloc.torque_n_m)
        self._rotor_momentum = m.rotor_momentum(alloc.motor_thrust_n)

        return ControlOutput(
            thrust_cmd_n=pos.thrust_n,
            torque_cmd_n_m=torque_cmd,
            thrust_n=alloc.thrust_n,
            torque_n_m=alloc.torque_n_m,
            motor_thrust_n=alloc.motor_thrust_n,
            pwm_us=alloc.pwm_us,
            saturation=alloc.saturation,
            pos_err_m=pos.pos_err_m,
            vel_err_m_s=pos.vel_err_m_s,
            att_err_rad=att.att_err_rad,
            sliding_rad_s=att.sliding_rad_s,
            dist_pos_m_s2=d_pos,
            dist_att_rad_s2=d_att,
            force_cmd_n=pos.force_n,
            att_ref_rad=att_ref,
            att_rate_ref_rad_s=att_rate_ref,
            att_acc_ref_rad_s2=att_acc_ref,
            tilt_clamped=pos.tilt_clamped,
            vertical_floor=pos.vertical_floor,
        )


def _age(tick_s: float, sample_s: float) -> float:
    """How far a sample is carried to the tick: its age, within [0, MAX_PREDICTION_S]."""
    return min(max(tick_s - sample_s, 0.0), MAX_PREDICTION_S)


def ndo_controller(
    vehicle: VehicleParams, gains: Gains, mixer: Mixer | None = None
) -> NdoBacksteppingController:
    """The paper's scheme: observers and the switching term on."""
    return NdoBacksteppingController(vehicle, gains, mixer)


def baseline_controller(
    vehicle: VehicleParams, gains: Gains, mixer: Mixer | None = None
) -> NdoBacksteppingController:
    """The paper's comparison: the same backstepping, no observer, no switching term."""
    return NdoBacksteppingController(vehicle, gains, mixer, use_observer=False, use_switching=False)


def position_controller(
    vehicle: VehicleParams, gains: Gains, mixer: Mixer | None = None
) -> NdoBacksteppingController:
    """The position subsystem alone (NDO for d_p, backstepping, the attitude reference), for
    an autopilot that flies the attitude target itself."""
    return NdoBacksteppingController(vehicle, gains, mixer, attitude_loop=False)
