"""The composed controller: NDOs + position backstepping + attitude BS-SMC + mixer.

One tick (``step``), in order:

1. model accelerations at the measured state under the input applied since the last
   tick; the observers integrate over that interval and give d̂_p, d̂_Θ;
2. position backstepping → U_p, U1 and the raw attitude reference (φ_r, θ_r);
3. the command filter → Θ_r, Θ̇_r, Θ̈_r (yaw and its derivatives from the trajectory);
4. attitude BS-SMC → U_Θ → τ = I M(Θ) U_Θ;
5. the mixer → saturated motor thrusts, PWM, and the **applied** (U1, τ), which is what
   the observers are told the motors did.

The baseline the paper compares against is the same law with d̂ ≡ 0 and A = 0
(``baseline_controller``).
"""

from __future__ import annotations

from typing import Protocol

from quadctl.core.allocation import Mixer
from quadctl.core.control.attitude import AttitudeSlidingMode
from quadctl.core.control.command_filter import CommandFilter
from quadctl.core.control.observer import DisturbanceObserver
from quadctl.core.control.position import PositionBackstepping
from quadctl.core.frames import thrust_axis
from quadctl.core.model import RigidBodyModel
from quadctl.core.params import Gains, VehicleParams
from quadctl.core.types import ControlOutput, Reference, VehicleState
from quadctl.core.vec import ZERO3, Vec3, add


class Controller(Protocol):
    """Every flight controller: memory in attributes, ``dt`` passed in, no clock reads."""

    def reset(self, state: VehicleState, thrust_n: float | None = None) -> None:
        """Forget all memory; ``thrust_n`` is the thrust applied now (default: the weight)."""
        ...

    def step(self, state: VehicleState, ref: Reference, dt_s: float) -> ControlOutput:
        """One control tick ``dt_s`` after the previous one."""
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
    ) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.use_observer = use_observer
        self.model = RigidBodyModel(vehicle)
        self.mixer = mixer if mixer is not None else Mixer(vehicle)
        self.position = PositionBackstepping(gains, vehicle.mass_kg, vehicle.gravity_m_s2)
        self.attitude = AttitudeSlidingMode(gains, use_switching=use_switching)
        self.obs_pos = DisturbanceObserver(gains.l_pos)
        self.obs_att = DisturbanceObserver(gains.l_att)
        self.cmd_filter = CommandFilter(gains.cmd_filter_bw_rad_s, 2)
        self._thrust_applied_n = vehicle.weight_n
        self._torque_applied_n_m: Vec3 = ZERO3
        self._rotor_momentum = 0.0
        self._ready = False

    def reset(self, state: VehicleState, thrust_n: float | None = None) -> None:
        thrust = self.vehicle.weight_n if thrust_n is None else thrust_n
        self._thrust_applied_n = thrust
        self._torque_applied_n_m = ZERO3
        self._rotor_momentum = self.model.rotor_momentum((thrust / 4,) * 4)
        m = self.model
        euler, rate = state.euler_rad, state.euler_rate_rad_s
        self.obs_pos.reset(state.vel_m_s, m.translational_accel(thrust_axis(euler), thrust))
        self.obs_att.reset(rate, m.drift(euler, rate, self._rotor_momentum))
        self.cmd_filter.reset([euler[0], euler[1]])
        self._ready = True

    def step(self, state: VehicleState, ref: Reference, dt_s: float) -> ControlOutput:
        if not self._ready:
            self.reset(state)
        m = self.model
        euler, rate = state.euler_rad, state.euler_rate_rad_s
        axis = thrust_axis(euler)
        drift = m.drift(euler, rate, self._rotor_momentum)

        if self.use_observer:
            a_pos = m.translational_accel(axis, self._thrust_applied_n)
            d_pos = self.obs_pos.update(state.vel_m_s, a_pos, dt_s)
            a_att = add(drift, m.torque_to_euler_accel(euler, self._torque_applied_n_m))
            d_att = self.obs_att.update(rate, a_att, dt_s)
        else:
            d_pos = d_att = ZERO3

        pos = self.position.step(state, ref, d_pos)
        (roll_r, pitch_r), (roll_rate_r, pitch_rate_r), (roll_acc_r, pitch_acc_r) = (
            self.cmd_filter.update([pos.roll_ref_rad, pos.pitch_ref_rad], dt_s)
        )
        att_ref = (roll_r, pitch_r, ref.yaw_rad)
        att_rate_ref = (roll_rate_r, pitch_rate_r, ref.yaw_rate_rad_s)
        att_acc_ref = (roll_acc_r, pitch_acc_r, ref.yaw_acc_rad_s2)
        att = self.attitude.step(euler, rate, att_ref, att_rate_ref, att_acc_ref, drift, d_att)
        torque_cmd = m.euler_accel_to_torque(euler, att.euler_accel_rad_s2)
        alloc = self.mixer.allocate(pos.thrust_n, torque_cmd)

        self._thrust_applied_n = alloc.thrust_n
        self._torque_applied_n_m = alloc.torque_n_m
        self._rotor_momentum = m.rotor_momentum(alloc.motor_thrust_n)
        if self.use_observer:
            self.obs_pos.begin_interval(m.translational_accel(axis, alloc.thrust_n))
            self.obs_att.begin_interval(
                add(drift, m.torque_to_euler_accel(euler, alloc.torque_n_m))
            )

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
