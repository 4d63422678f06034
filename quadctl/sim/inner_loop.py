"""The autopilot's own attitude and rate loops, standing in for ArduPilot's and PX4's.

What the simulated autopilots fly an attitude target (``core.attitude_target``) with, on
the same plant as the passthrough profile. The structure is the one both autopilots share:

1. attitude: the body-frame quaternion error q_e = q⁻¹ ⊗ q_sp gives the rate setpoint
   ω_sp = P_angle ⊙ 2 sgn(w_e) (x_e, y_e, z_e) + ω_ff (ArduPilot ``AC_AttitudeControl::
   attitude_controller_run_quat``, PX4 ``AttitudeControl::update``);
2. rate: a PID per axis on ω_sp − ω with a low-passed derivative and a clamped integrator,
   giving a normalized torque u ∈ [−1, 1] per axis (``AC_AttitudeControl_Multi::
   rate_controller_run``, PX4 ``RateControl::update``; ArduPilot's D acts on the error,
   PX4's on the measurement);
3. mixer: per motor, throttle + Σ factor · u, the roll/pitch/yaw factors of the frame's
   geometry normalized to ±0.5 (``AP_MotorsMatrix::normalise_rpy_factors``); roll/pitch
   come first, then throttle moves to make room, then yaw takes what is left
   (``output_armed_stabilizing``); then ``ThrottleMap`` to pulse widths.

The gains are each autopilot's defaults: ArduCopter ``ATC_ANG_*_P`` 4.5, ``ATC_RAT_RLL/PIT``
P 0.135 I 0.135 D 0.0036 IMAX 0.5 filter 20 Hz, ``ATC_RAT_YAW`` P 0.18 I 0.018 filter
2.5 Hz (``AC_AttitudeControl_Multi.h``), at its 400 Hz loop; PX4 ``MC_ROLL_P``/``MC_PITCH_P``
6.5, ``MC_YAW_P`` 2.8, ``MC_ROLLRATE``/``MC_PITCHRATE`` P 0.15 I 0.2 D 0.003,
``MC_YAWRATE`` P 0.2 I 0.1, integrator limit 0.3, rate limit 220°/s roll/pitch and
200°/s yaw, at 400 Hz (``IMU_GYRO_RATEMAX``'s usual value).

Not modelled: ArduPilot's input shaping and square-root controller (with a target given
every tick both pass it through), PX4's yaw de-prioritization in the attitude error and
its control-allocation effectiveness matrix (the matrix mixer above stands in for both),
thrust/angle boost (the profiles require it off), the motors' spool states beyond
"disarmed: minimum, armed and landed: spin-arm".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from quadctl.autopilot import px4_facts
from quadctl.core.allocation import Mixer, Motors
from quadctl.core.attitude_target import AttitudeTarget, ThrottleMap
from quadctl.core.frames import Quat
from quadctl.core.vec import Vec3


@dataclass(frozen=True)
class InnerLoopGains:
    name: str
    angle_p: Vec3  # rad/s of rate setpoint per rad of attitude error (roll, pitch, yaw)
    rate_p: Vec3  # normalized torque per rad/s
    rate_i: Vec3  # normalized torque per rad
    rate_d: Vec3  # normalized torque per rad/s²
    rate_imax: float  # |integrator| limit, normalized torque
    d_filter_hz: Vec3  # low-pass on the derivative
    rate_max_rad_s: Vec3  # rate setpoint limit (inf: none)
    loop_hz: float
    d_on_measurement: bool
    # Which of SET_ATTITUDE_TARGET's body rates the autopilot takes as feed-forward when
    # it also takes the attitude: ArduPilot all three (ModeGuided::set_angle → input_quaternion),
    # PX4 the yaw rate only (mavlink_receiver: yaw_sp_move_rate; roll/pitch rates dropped).
    rate_ff: tuple[bool, bool, bool]


ARDUCOPTER_GAINS = InnerLoopGains(
    name="ArduCopter AC_AttitudeControl_Multi defaults",
    angle_p=(4.5, 4.5, 4.5),
    rate_p=(0.135, 0.135, 0.18),
    rate_i=(0.135, 0.135, 0.018),
    rate_d=(0.0036, 0.0036, 0.0),
    rate_imax=0.5,
    d_filter_hz=(20.0, 20.0, 2.5),
    rate_max_rad_s=(math.inf, math.inf, math.inf),  # ATC_RATE_*_MAX 0: unlimited
    loop_hz=400.0,
    d_on_measurement=False,
    rate_ff=(True, True, True),
)
PX4_GAINS = InnerLoopGains(
    name="PX4 mc_att_control / mc_rate_control defaults",
    angle_p=(*px4_facts.ANGLE_P, 2.8),
    rate_p=(0.15, 0.15, 0.2),
    rate_i=(0.2, 0.2, 0.1),
    rate_d=(0.003, 0.003, 0.0),
    rate_imax=0.3,
    d_filter_hz=(30.0, 30.0, 30.0),  # IMU_DGYRO_CUTOFF
    rate_max_rad_s=(math.radians(220.0), math.radians(220.0), math.radians(200.0)),
    loop_hz=400.0,
    d_on_measurement=True,
    rate_ff=(False, False, True),
)


def _quat_error(q: Quat, q_sp: Quat) -> Quat:
    """q⁻¹ ⊗ q_sp (Hamilton, unit q): from the attitude to the setpoint, in body axes."""
    w, x, y, z = q[0], -q[1], -q[2], -q[3]
    a, b, c, d = q_sp
    return (
        w * a - x * b - y * c - z * d,
        w * b + x * a + y * d - z * c,
        w * c - x * d + y * a + z * b,
        w * d + x * c - y * b + z * a,
    )


@dataclass
class InnerLoop:
    """The attitude → rate → mixer chain; ``step`` once per autopilot loop."""

    gains: InnerLoopGains
    mixer: Mixer
    throttle_map: ThrottleMap
    spin_arm: float = 0.10  # MOT_SPIN_ARM: armed on the ground
    thrust_expo: float = 0.0  # MOT_THST_EXPO: ArduPilot's thrust curve (0: linear)
    _integral: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _d_state: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _last: list[float] | None = None

    def __post_init__(self) -> None:
        # ∂f_i/∂τ_axis of the frame (columns of B⁻¹), scaled so the largest is 0.5.
        cols = [[self.mixer.unconstrained(0.0, axis)[i] for i in range(4)] for axis in
                ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]  # fmt: skip
        self.factors = [[v * 0.5 / max(abs(c) for c in col) for v in col] for col in cols]

    def reset(self) -> None:
        self._integral = [0.0, 0.0, 0.0]
        self._d_state = [0.0, 0.0, 0.0]
        self._last = None

    def rate_setpoint(self, quat: Quat, target: AttitudeTarget) -> Vec3:
        e = _quat_error(quat, target.quat)
        sign = 1.0 if e[0] >= 0.0 else -1.0
        g = self.gains
        sp = [
            g.angle_p[i] * 2.0 * sign * e[i + 1]
            + (target.body_rate_rad_s[i] if g.rate_ff[i] else 0.0)
            for i in range(3)
        ]
        return tuple(  # type: ignore[return-value]
            min(max(sp[i], -g.rate_max_rad_s[i]), g.rate_max_rad_s[i]) for i in range(3)
        )

    def step(
        self, dt_s: float, quat: Quat, rate_body_rad_s: Vec3, target: AttitudeTarget, landed: bool
    ) -> Motors:
        """Pulse widths (µs, motor order) for one loop of ``dt_s``, armed."""
        g = self.gains
        sp = self.rate_setpoint(quat, target)
        err = [sp[i] - rate_body_rad_s[i] for i in range(3)]
        d_in = [-rate_body_rad_s[i] if g.d_on_measurement else err[i] for i in range(3)]
        u = [0.0, 0.0, 0.0]
        for i in range(3):
            deriv = 0.0 if self._last is None else (d_in[i] - self._last[i]) / dt_s
            alpha = 1.0 - math.exp(-2.0 * math.pi * g.d_filter_hz[i] * dt_s)
            self._d_state[i] += alpha * (deriv - self._d_state[i])
            if landed:  # both autopilots relax their integrators on the ground
                self._integral[i] = 0.0
            else:
                self._integral[i] = min(
                    max(self._integral[i] + g.rate_i[i] * err[i] * dt_s, -g.rate_imax), g.rate_imax
                )
            pid = g.rate_p[i] * err[i] + self._integral[i] + g.rate_d[i] * self._d_state[i]
            u[i] = min(max(pid, -1.0), 1.0)
        self._last = d_in
        return self.mix(target.throttle, u, landed)

    def mix(self, throttle: float, u: list[float], landed: bool) -> Motors:
        """Throttle and normalized torques → pulse widths, with ArduPilot's priorities."""
        fr, fp, fy = self.factors
        rp = [fr[i] * u[0] + fp[i] * u[1] for i in range(4)]
        yaw = [fy[i] * u[2] for i in range(4)]
        spread = max(rp) - min(rp)
        if spread > 1.0:  # roll/pitch alone does not fit: scale it to the range
            rp = [v / spread for v in rp]
        thr = min(max(throttle, -min(rp)), 1.0 - max(rp))
        k_yaw = 1.0
        for i in range(4):
            base = thr + rp[i]
            if yaw[i] > 0.0:
                k_yaw = min(k_yaw, (1.0 - base) / yaw[i])
            elif yaw[i] < 0.0:
                k_yaw = min(k_yaw, -base / yaw[i])
        k_yaw = max(k_yaw, 0.0)
        tm = self.throttle_map
        if landed and throttle <= 0.0:  # on the ground at zero thrust: spin-arm, no torque
            return (tm.actuator_to_pwm_us(self.spin_arm),) * 4
        return tuple(  # type: ignore[return-value]
            tm.throttle_to_pwm_us(self._curve(thr + rp[i] + k_yaw * yaw[i])) for i in range(4)
        )

    def _curve(self, thrust: float) -> float:
        """AP_MotorsMulticopter::thrust_to_actuator's curve: the throttle whose thrust, on a
        motor with thrust ∝ (1 − e)·a + e·a², is ``thrust`` (identity for e = 0)."""
        e = self.thrust_expo
        t = min(max(thrust, 0.0), 1.0)
        if e == 0.0:
            return t
        return ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * t)) / (2.0 * e)


@dataclass
class HoldStandIn:
    """The autopilot's own position/altitude hold, for its failsafes and timeouts only: a PD
    on position (or altitude alone) to an attitude target, as the inner loop's input.

    Stands in for PX4's Position/Altitude/Land modes and ArduPilot's guided timeout (level,
    climb rate 0); not modelled after either controller beyond "holds, or sinks at
    ``land_speed_m_s``" (PX4's ``MPC_LAND_SPEED`` default 0.7 m/s).
    """

    throttle_map: ThrottleMap
    pwm_map: Any
    mass_kg: float
    gravity_m_s2: float
    hold_pos_m: Vec3
    horizontal: bool  # hold x, y too (position), or only level (altitude)
    land_speed_m_s: float = 0.0  # > 0: descend at this speed instead of holding z
    kp: float = 1.0  # 1/s²
    kd: float = 2.0  # 1/s
    ki: float = 2.0  # 1/s²: on the vertical speed error (the hover thrust is not known exactly)
    climb_m_s: float = 0.0  # with neither z hold nor landing: follow this vertical speed
    hold_z: bool = True
    tilt_max_rad: float = math.radians(20.0)
    _iz: float = 0.0

    def target(self, pos_m: Vec3, vel_m_s: Vec3, yaw_rad: float, dt_s: float) -> AttitudeTarget:
        kp, kd = self.kp, self.kd
        ax = kp * (self.hold_pos_m[0] - pos_m[0]) - kd * vel_m_s[0] if self.horizontal else 0.0
        ay = kp * (self.hold_pos_m[1] - pos_m[1]) - kd * vel_m_s[1] if self.horizontal else 0.0
        if self.land_speed_m_s > 0.0:
            vz_sp = -self.land_speed_m_s
        elif self.hold_z:
            vz_sp = kp * (self.hold_pos_m[2] - pos_m[2])
        else:
            vz_sp = self.climb_m_s
        vz_err = vz_sp - vel_m_s[2]
        self._iz = min(max(self._iz + self.ki * vz_err * dt_s, -3.0), 3.0)
        az = kd * vz_err + self._iz
        g = self.gravity_m_s2
        # World acceleration → tilt at this yaw (small-angle ZYX): pitch forward, roll left.
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        fwd, left = c * ax + s * ay, -s * ax + c * ay
        pitch = min(max(math.atan2(fwd, g + az), -self.tilt_max_rad), self.tilt_max_rad)
        roll = min(max(-math.atan2(left, g + az), -self.tilt_max_rad), self.tilt_max_rad)
        thrust = self.mass_kg * max(g + az, 0.2 * g) / (math.cos(roll) * math.cos(pitch))
        throttle = self.throttle_map.throttle_for_thrust(self.pwm_map, thrust)
        return AttitudeTarget((roll, pitch, yaw_rad), (0.0, 0.0, 0.0), throttle)
