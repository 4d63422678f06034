"""An attitude and collective-thrust target: what the position subsystem hands an autopilot.

The attitude-target output profiles (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS) send this in
SET_ATTITUDE_TARGET; the simulated autopilots' inner loops (``sim.inner_loop``) fly it.

Collective thrust is a throttle in [0, 1], which the autopilot turns into the same pulse
width on every motor (before its attitude loop adds its torque terms), linearly:

    actuator = spin_min + (spin_max − spin_min) · throttle
    pwm      = pwm_min + (pwm_max − pwm_min) · actuator

That is ArduPilot's ``AP_MotorsMulticopter`` with ``MOT_THST_EXPO = 0`` (its thrust curve
off: the companion linearizes) and PX4's mixer with ``THR_MDL_FAC = 0``. quadctl does the
linearization with the vehicle's own identified map (eq. 82): U1/4 per motor → its pulse
width → the throttle that gives it (``ThrottleMap.throttle_for_thrust``).
"""

from __future__ import annotations

from dataclasses import dataclass

from quadctl.core.allocation import PwmMap
from quadctl.core.frames import Quat, euler_rate_matrix, quat_from_euler
from quadctl.core.types import ControlOutput
from quadctl.core.vec import Vec3, mat_vec


@dataclass(frozen=True)
class ThrottleMap:
    """The autopilot's throttle → pulse-width rule (above), and its inverse through eq. 82."""

    pwm_min_us: float  # MOT_PWM_MIN / PWM_MAIN_MINn
    pwm_max_us: float  # MOT_PWM_MAX / PWM_MAIN_MAXn
    spin_min: float  # MOT_SPIN_MIN (ArduPilot, default 0.15); 0 for PX4
    spin_max: float  # MOT_SPIN_MAX (ArduPilot, default 0.95); 1 for PX4

    def __post_init__(self) -> None:
        if not (self.pwm_max_us > self.pwm_min_us and 0.0 <= self.spin_min < self.spin_max <= 1.0):
            raise ValueError(f"throttle map out of range: {self}")

    def actuator_to_pwm_us(self, actuator: float) -> float:
        """A motor's actuator level in [0, 1] → its pulse width (µs)."""
        a = min(max(actuator, 0.0), 1.0)
        return self.pwm_min_us + (self.pwm_max_us - self.pwm_min_us) * a

    def throttle_to_actuator(self, throttle: float) -> float:
        return self.spin_min + (self.spin_max - self.spin_min) * throttle

    def throttle_to_pwm_us(self, throttle: float) -> float:
        return self.actuator_to_pwm_us(self.throttle_to_actuator(min(max(throttle, 0.0), 1.0)))

    def pwm_to_throttle(self, pwm_us: float) -> float:
        """The throttle in [0, 1] whose pulse width is nearest ``pwm_us``."""
        actuator = (pwm_us - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        throttle = (actuator - self.spin_min) / (self.spin_max - self.spin_min)
        return min(max(throttle, 0.0), 1.0)

    def throttle_for_thrust(self, pwm_map: PwmMap, thrust_n: float) -> float:
        """The throttle at which four motors give ``thrust_n`` in total, by eq. 82."""
        return self.pwm_to_throttle(pwm_map.thrust_to_pwm_us(max(thrust_n, 0.0) / 4.0))


@dataclass(frozen=True)
class AttitudeTarget:
    """One tick's target. Frames as in ``frames.py``: world z up, body FLU."""

    euler_rad: Vec3  # (φ_r, θ_r, ψ_r), ZYX
    body_rate_rad_s: Vec3  # feed-forward Ω_r = M(Θ_r) Θ̇_r, body FLU
    throttle: float  # collective thrust in [0, 1] (ThrottleMap)

    @property
    def quat(self) -> Quat:
        """Body → world (w, x, y, z)."""
        return quat_from_euler(self.euler_rad)


def attitude_target(
    out: ControlOutput, throttle: ThrottleMap, pwm_map: PwmMap, lead_s: Vec3 = (0.0, 0.0, 0.0)
) -> AttitudeTarget:
    """The target of one controller tick: Θ_r, its rates as body rates, U1 as a throttle.

    ``lead_s``: for an autopilot that drops the body-rate feed-forward of an axis (PX4
    takes only the yaw rate with an attitude), the attitude is sent ahead by Θ̇_r / P on it,
    P its angle gain: its law P (Θ_sp − Θ) then asks Θ̇_r, what the feed-forward would add.
    """
    euler = out.att_ref_rad
    rates = mat_vec(euler_rate_matrix(euler), out.att_rate_ref_rad_s)
    if lead_s != (0.0, 0.0, 0.0):
        euler = tuple(
            e + k * r for e, k, r in zip(euler, lead_s, out.att_rate_ref_rad_s, strict=True)
        )  # type: ignore[assignment]
    return AttitudeTarget(euler, rates, throttle.throttle_for_thrust(pwm_map, out.thrust_cmd_n))


def level_target(yaw_rad: float, throttle: float) -> AttitudeTarget:
    """Level at ``yaw_rad``, no rotation: what a stop or an uncontrolled tick sends."""
    return AttitudeTarget((0.0, 0.0, yaw_rad), (0.0, 0.0, 0.0), throttle)
