"""Output profiles: what one autopilot accepts as motor commands.

``ardupilot-passthrough``: the paper's per-motor pulse widths in RC_CHANNELS_OVERRIDE on
the configured channels; ArduPilot passes them straight to outputs whose SERVOn_FUNCTION
is RCINn (51–66), bypassing its mixer. It accepts overrides only from SYSID_MYGCS
(default 255), so the link must use that system id; channels we do not drive carry
UINT16_MAX ("leave alone"), never 0 (0 releases a channel back to the RC receiver).

``ardupilot-guided`` and ``px4-offboard``: an attitude and collective-thrust target
(SET_ATTITUDE_TARGET) each tick, which the autopilot's own attitude and rate loops fly
(``core.attitude_target``). ArduPilot takes it only in GUIDED / GUIDED_NOGPS (quadctl
uses GUIDED_NOGPS, mode 20: no position source needed) and reads its thrust as thrust
only with GUID_OPTIONS bit 3; from any system id. PX4 takes it in OFFBOARD (main mode 6),
which it enters only while a setpoint stream (≥ 2 Hz) already runs, and only when it is
addressed to its own system id or 0; it records a companion's heartbeat only from its own
system id, so the link uses the vehicle's id.

``none``: sends nothing (dry runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.core.allocation import PwmMap
from quadctl.core.attitude_target import (
    AttitudeTarget,
    ThrottleMap,
    attitude_target,
    level_target,
)
from quadctl.core.types import ControlOutput
from quadctl.core.vec import Vec3
from quadctl.mavlink.codec import attitude_target_fields

UINT16_MAX = 65535
RC_OVERRIDE_CHANNELS = 18  # MAVLink 2 RC_CHANNELS_OVERRIDE carries 18 channels


ARDUPILOT_GUIDED_NOGPS = 20  # ArduCopter/mode.h
PX4_MAIN_MODE_OFFBOARD = 6  # px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_OFFBOARD
PX4_OFFBOARD_CUSTOM_MODE = PX4_MAIN_MODE_OFFBOARD << 16  # HEARTBEAT custom_mode: main << 16
# ArduPilot's MOT_SPIN_MIN / MOT_SPIN_MAX defaults; PX4 maps thrust 0..1 onto the whole range.
ARDUPILOT_SPIN = (0.15, 0.95)
PX4_SPIN = (0.0, 1.0)
# PX4's MC_ROLL_P / MC_PITCH_P defaults: with an attitude it drops the roll/pitch rate
# feed-forward, so the attitude is sent ahead by Θ̇_r / P (core.attitude_target).
PX4_ANGLE_P = (6.5, 6.5)
# ArduCopter keeps its motors at MOT_SPIN_ARM for ARMING_DELAY_SEC (2 s, ArduCopter/config.h;
# Copter::motors_output holds the interlock off), then spools up over MOT_SPOOL_TIME
# (0.5 s default) before a guided thrust reaches them (ModeGuided::angle_control_run). Seen
# on ArduCopter SITL: a take-off sent 0.7 s after the arm got no thrust for 1.7 s, the
# position loop wound U1 up to 125 N on a 3 kg vehicle and it leapt off the ground.
ARDUCOPTER_MOTOR_START_S = 2.0 + 0.5


class OutputProfile(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def flight_mode(self) -> int | None:
        """The autopilot mode (HEARTBEAT custom_mode) this profile flies in, set before
        arming; None: whatever mode the autopilot is in (passthrough)."""
        ...

    @property
    def system_id(self) -> int:
        """The system id the link must send as, for this autopilot to listen."""
        ...

    @property
    def motor_start_delay_s(self) -> float:
        """Seconds after the arm before the autopilot passes thrust to the motors: a
        take-off waits that long (0: at once)."""
        ...

    def motor_messages(
        self,
        pwm_us: tuple[float, ...],
        target_system: int,
        target_component: int,
        out: ControlOutput | None = None,
        yaw_rad: float = 0.0,
    ) -> list[Any]:
        """Messages that command these per-motor pulse widths (µs, motor order).

        ``out``: the controller's output on this tick, when it flew it; ``yaw_rad`` the
        vehicle's yaw (z-up), for an attitude-target profile's level target."""
        ...

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        """Messages that put every motor at its minimum (never a release to RC)."""
        ...


@dataclass(frozen=True)
class ArduPilotPassthrough:
    channels: tuple[int, ...]  # 1-based RC channel of each motor
    pwm_min_us: float
    pwm_max_us: float
    system_id: int = 255
    name: str = "ardupilot-passthrough"
    flight_mode: int | None = None
    motor_start_delay_s: float = 0.0  # RCIN passthrough is not held by the motor interlock

    def __post_init__(self) -> None:
        if len(set(self.channels)) != len(self.channels) or not all(
            1 <= c <= RC_OVERRIDE_CHANNELS for c in self.channels
        ):
            raise ValueError(f"override channels must be distinct in 1..18, got {self.channels}")

    def _message(self, values: list[int], target_system: int, target_component: int) -> Any:
        raw = [UINT16_MAX] * RC_OVERRIDE_CHANNELS
        for ch, v in zip(self.channels, values, strict=True):
            raw[ch - 1] = v
        return mavlink2.MAVLink_rc_channels_override_message(target_system, target_component, *raw)

    def motor_messages(
        self,
        pwm_us: tuple[float, ...],
        target_system: int,
        target_component: int,
        out: ControlOutput | None = None,
        yaw_rad: float = 0.0,
    ) -> list[Any]:
        lo, hi = self.pwm_min_us, self.pwm_max_us
        # Rounded to whole µs (the field is uint16) and clamped: nothing above pwm_max leaves here.
        values = [round(min(max(p, lo), hi)) for p in pwm_us]
        return [self._message(values, target_system, target_component)]

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        values = [round(self.pwm_min_us)] * len(self.channels)
        return [self._message(values, target_system, target_component)]


@dataclass(frozen=True)
class NoOutput:
    """Dry run: compute everything, command nothing."""

    system_id: int = 255
    name: str = "none"
    flight_mode: int | None = None
    motor_start_delay_s: float = 0.0

    def motor_messages(
        self,
        pwm_us: tuple[float, ...],
        target_system: int,
        target_component: int,
        out: ControlOutput | None = None,
        yaw_rad: float = 0.0,
    ) -> list[Any]:
        return []

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        return []


@dataclass(frozen=True)
class AttitudeTargetProfile:
    """SET_ATTITUDE_TARGET each tick: ``ardupilot-guided`` or ``px4-offboard``.

    What the motors may get is still decided by the gate in pulse widths (``daemon.output``):
    a tick whose pulse widths passed the gate as the controller made them sends the
    controller's target; any other (stopped, idle, blind, gated) sends level at the
    vehicle's yaw with the throttle of the gated pulse widths. A stop is throttle 0.
    """

    name: str
    system_id: int
    flight_mode: int
    throttle_map: ThrottleMap
    pwm_map: PwmMap
    lead_s: Vec3 = (0.0, 0.0, 0.0)
    motor_start_delay_s: float = 0.0

    def target(
        self, pwm_us: tuple[float, ...], out: ControlOutput | None, yaw_rad: float
    ) -> AttitudeTarget:
        if out is not None and tuple(pwm_us) == tuple(out.pwm_us):
            return attitude_target(out, self.throttle_map, self.pwm_map, self.lead_s)
        mean_us = sum(pwm_us) / len(pwm_us)
        return level_target(yaw_rad, self.throttle_map.pwm_to_throttle(mean_us))

    def message(self, target: AttitudeTarget, target_system: int, target_component: int) -> Any:
        q, rates = attitude_target_fields(target)
        return mavlink2.MAVLink_set_attitude_target_message(
            0, target_system, target_component, 0, q, *rates, target.throttle
        )

    def motor_messages(
        self,
        pwm_us: tuple[float, ...],
        target_system: int,
        target_component: int,
        out: ControlOutput | None = None,
        yaw_rad: float = 0.0,
    ) -> list[Any]:
        return [self.message(self.target(pwm_us, out, yaw_rad), target_system, target_component)]

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        return [self.message(level_target(0.0, 0.0), target_system, target_component)]


def ardupilot_guided(pwm_min_us: float, pwm_max_us: float, pwm_map: PwmMap, system_id: int
                     ) -> AttitudeTargetProfile:  # fmt: skip
    return AttitudeTargetProfile(
        "ardupilot-guided", system_id, ARDUPILOT_GUIDED_NOGPS,
        ThrottleMap(pwm_min_us, pwm_max_us, *ARDUPILOT_SPIN), pwm_map,
        motor_start_delay_s=ARDUCOPTER_MOTOR_START_S,
    )  # fmt: skip


def px4_offboard(pwm_min_us: float, pwm_max_us: float, pwm_map: PwmMap, system_id: int
                 ) -> AttitudeTargetProfile:  # fmt: skip
    return AttitudeTargetProfile(
        "px4-offboard", system_id, PX4_OFFBOARD_CUSTOM_MODE,
        ThrottleMap(pwm_min_us, pwm_max_us, *PX4_SPIN), pwm_map,
        (1.0 / PX4_ANGLE_P[0], 1.0 / PX4_ANGLE_P[1], 0.0),
    )  # fmt: skip
