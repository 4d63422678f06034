"""Output profiles: what one autopilot accepts as motor commands.

``ardupilot-passthrough``: the paper's per-motor pulse widths in RC_CHANNELS_OVERRIDE on
the configured channels (RC 8 + k for ArduPilot's Motor k), which the shipped script
``config/ardupilot/scripts/quadctl_failover.lua`` puts on the outputs of Motor1..4 while
quadctl is in control (ArduPilot itself ignores the overrides: RC_OPTIONS bit 1). Beside
them, each tick, the attitude target of the same tick (SET_ATTITUDE_TARGET, as
``ardupilot-guided`` sends it) in GUIDED_NOGPS: ArduPilot's own controllers fly it in the
background, so that when the script lands the vehicle (quadctl silent) they take over from
where it is. The script takes both only from system MAV_GCS_SYSID, component 191.

``ardupilot-guided`` and ``px4-offboard``: an attitude and collective-thrust target
(SET_ATTITUDE_TARGET) each tick, which the autopilot's own attitude and rate loops fly
(``core.attitude_target``). ArduPilot takes it only in GUIDED / GUIDED_NOGPS (quadctl
uses GUIDED_NOGPS, mode 20: no position source needed) and reads its thrust as thrust
only with GUID_OPTIONS bit 3; from any system id. PX4 takes it in OFFBOARD (main mode 6),
which it enters only while a setpoint stream (≥ 2 Hz) already runs, and only when it is
addressed to its own system id or 0; it records a companion's heartbeat only from its own
system id, so the link uses the vehicle's id.

Every profile flies in a mode of the autopilot's (``flight_mode``) and the autopilot owns
the motors' outputs: when it leaves that mode (its failover, its own failsafes, a pilot's
switch) or disarms, quadctl's commands no longer reach them.

``none``: sends nothing (dry runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.autopilot import ardupilot_facts as ardupilot
from quadctl.autopilot import px4_facts as px4
from quadctl.core.allocation import PwmMap
from quadctl.core.attitude_target import (
    AttitudeTarget,
    ThrottleMap,
    attitude_target,
    level_target,
)
from quadctl.core.types import ControlOutput
from quadctl.core.vec import Vec3
from quadctl.mavlink.codec import RC_OVERRIDE_UNCHANGED, attitude_target_fields
from quadctl.settings import Config

RC_OVERRIDE_CHANNELS = 18  # MAVLink 2 RC_CHANNELS_OVERRIDE carries 18 channels


@dataclass(frozen=True)
class ProfileFacts:
    """What the rest of quadctl asks of an output profile besides its messages. ``PROFILES``
    holds one per name: the only place a profile's name decides anything (the config checks
    a name against it, a log's reader looks the name it recorded up in it)."""

    name: str
    autopilot: str  # whose rules: "ardupilot", "px4" or "none"
    # The autopilot's attitude and rate loops fly quadctl's attitude targets: the position
    # law alone runs (with the profile's attitude_target_gains), and the targets stream from
    # the connection on, before the arm (PX4 enters OFFBOARD only with them running).
    attitude_targets: bool
    # The paper's pulse widths as RC overrides, which the failover script puts on Motor1..4.
    motors_on_overrides: bool
    # The shipped failover script (ArduPilot's Lua) reports once a second and lands the
    # vehicle when quadctl falls silent; its absence is a finding and, armed, a failsafe.
    failover_script: bool
    # The autopilot's own motor test (props off) spins one motor at a time.
    motor_test: bool
    sends: bool = True  # False: a dry run's profile, which sends nothing and checks nothing


PROFILES = {
    f.name: f
    for f in (
        ProfileFacts("ardupilot-passthrough", "ardupilot", attitude_targets=False,
                     motors_on_overrides=True, failover_script=True, motor_test=True),
        ProfileFacts("ardupilot-guided", "ardupilot", attitude_targets=True,
                     motors_on_overrides=False, failover_script=True, motor_test=True),
        ProfileFacts("px4-offboard", "px4", attitude_targets=True,
                     motors_on_overrides=False, failover_script=False, motor_test=True),
        ProfileFacts("none", "none", attitude_targets=False, motors_on_overrides=False,
                     failover_script=False, motor_test=False, sends=False),
    )
}  # fmt: skip


def facts(profile: str) -> ProfileFacts:
    """The facts of the profile named ``profile`` (a config's ``daemon.link.profile``, or
    what a flight log recorded). Raises ValueError naming the known profiles."""
    try:
        return PROFILES[profile]
    except KeyError:
        raise ValueError(
            f"unknown output profile {profile!r}: one of {', '.join(PROFILES)}"
        ) from None


def flew_attitude_targets(logged: str) -> bool:
    """Whether the profile a flight log recorded (its "quadctl" metadata) sent attitude
    targets; False for a name this version does not know (an older log's, or none)."""
    flew = PROFILES.get(logged)
    return flew is not None and flew.attitude_targets


def mode_name(autopilot: str, custom_mode: int) -> str:
    """A HEARTBEAT custom_mode as the autopilot's ground stations name it, with its number:
    ``autopilot`` "px4" or anything else (ArduCopter)."""
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = px4.MAIN_MODES.get(main, f"main mode {main}")
        if main == px4.MAIN_AUTO:
            name = px4.AUTO_MODES.get(sub, f"Auto sub mode {sub}")
        return f"{name} ({custom_mode:#x})"
    return f"{ardupilot.MODES.get(custom_mode, 'mode')} ({custom_mode})"


class OutputProfile(Protocol):
    """An output profile as the daemon holds it, built once from the config (``for_config``):
    its facts, and the messages it turns the output stage's pulse widths into."""

    @property
    def facts(self) -> ProfileFacts: ...

    @property
    def name(self) -> str: ...

    @property
    def flight_mode(self) -> int | None:
        """The autopilot mode (HEARTBEAT custom_mode) this profile flies in, set before
        arming; None: none (dry runs)."""
        ...

    @property
    def system_id(self) -> int:
        """The system id the link must send as, for this autopilot to listen."""
        ...

    @property
    def autopilot(self) -> str:
        """Whose rules: "ardupilot", "px4" (or "none"); the same as ``facts.autopilot``."""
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


class _Named:
    """A profile's name and whose rules it follows, from its facts."""

    facts: ProfileFacts

    @property
    def name(self) -> str:
        return self.facts.name

    @property
    def autopilot(self) -> str:
        return self.facts.autopilot


@dataclass(frozen=True)
class NoOutput(_Named):
    """Dry run: compute everything, command nothing."""

    system_id: int = 255
    facts: ProfileFacts = PROFILES["none"]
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
class AttitudeTargetProfile(_Named):
    """SET_ATTITUDE_TARGET each tick: ``ardupilot-guided`` or ``px4-offboard``.

    What the motors may get is still decided by the gate in pulse widths (``daemon.output``):
    a tick whose pulse widths passed the gate as the controller made them sends the
    controller's target; any other (stopped, idle, blind, gated) sends level at the
    vehicle's yaw with the throttle of the gated pulse widths. A stop is throttle 0.
    """

    facts: ProfileFacts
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


@dataclass(frozen=True)
class ArduPilotPassthrough(_Named):
    """The pulse widths on RC 9..12 and, beside them, the same tick's attitude target for
    ArduPilot's controllers in the background (``shadow``)."""

    channels: tuple[int, ...]  # 1-based RC channel of each motor
    pwm_min_us: float
    pwm_max_us: float
    shadow: AttitudeTargetProfile
    system_id: int = 255
    facts: ProfileFacts = PROFILES["ardupilot-passthrough"]
    flight_mode: int = ardupilot.GUIDED_NOGPS
    # ArduCopter's background flight starts with its motors (the land detector and the
    # altitude controller follow its spool state): the take-off waits as in guided.
    motor_start_delay_s: float = ardupilot.MOTOR_START_S

    def __post_init__(self) -> None:
        if len(set(self.channels)) != len(self.channels) or not all(
            1 <= c <= RC_OVERRIDE_CHANNELS for c in self.channels
        ):
            raise ValueError(f"override channels must be distinct in 1..18, got {self.channels}")

    def _message(self, values: list[int], target_system: int, target_component: int) -> Any:
        raw = [RC_OVERRIDE_UNCHANGED] * RC_OVERRIDE_CHANNELS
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
        return [
            self._message(values, target_system, target_component),
            self.shadow.message(
                self.shadow_target(pwm_us, out, yaw_rad), target_system, target_component
            ),
        ]

    def shadow_target(
        self, pwm_us: tuple[float, ...], out: ControlOutput | None, yaw_rad: float
    ) -> AttitudeTarget:
        """What ArduPilot's controllers fly meanwhile: the controller's attitude reference
        (level at the vehicle's yaw on a tick it did not fly), at the throttle of the mean
        pulse width sent, which is what ArduPilot's linear throttle (MOT_THST_EXPO 0) puts
        on every motor: its land detector and hover learning see the vehicle as it flies."""
        throttle = self.shadow.throttle_map.pwm_to_throttle(sum(pwm_us) / len(pwm_us))
        if out is not None and tuple(pwm_us) == tuple(out.pwm_us):
            target = attitude_target(out, self.shadow.throttle_map, self.shadow.pwm_map)
            return AttitudeTarget(target.euler_rad, target.body_rate_rad_s, throttle)
        return level_target(yaw_rad, throttle)

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        values = [round(self.pwm_min_us)] * len(self.channels)
        return [
            self._message(values, target_system, target_component),
            *self.shadow.stop_messages(target_system, target_component),
        ]


def ardupilot_guided(pwm_min_us: float, pwm_max_us: float, pwm_map: PwmMap, system_id: int
                     ) -> AttitudeTargetProfile:  # fmt: skip
    return AttitudeTargetProfile(
        PROFILES["ardupilot-guided"], system_id, ardupilot.GUIDED_NOGPS,
        ThrottleMap(pwm_min_us, pwm_max_us, *ardupilot.SPIN), pwm_map,
        motor_start_delay_s=ardupilot.MOTOR_START_S,
    )  # fmt: skip


def ardupilot_passthrough(channels: tuple[int, ...], pwm_min_us: float, pwm_max_us: float,
                          pwm_map: PwmMap, system_id: int) -> ArduPilotPassthrough:  # fmt: skip
    shadow = ardupilot_guided(pwm_min_us, pwm_max_us, pwm_map, system_id)
    return ArduPilotPassthrough(channels, pwm_min_us, pwm_max_us, shadow, system_id)


def px4_offboard(pwm_min_us: float, pwm_max_us: float, pwm_map: PwmMap, system_id: int
                 ) -> AttitudeTargetProfile:  # fmt: skip
    return AttitudeTargetProfile(
        PROFILES["px4-offboard"], system_id, px4.OFFBOARD,
        ThrottleMap(pwm_min_us, pwm_max_us, *px4.SPIN), pwm_map,
        (1.0 / px4.ANGLE_P[0], 1.0 / px4.ANGLE_P[1], 0.0),
    )  # fmt: skip


def for_config(config: Config, dry_run: bool = False) -> OutputProfile:
    """The output profile ``config`` names, built from its vehicle (``dry_run``: sends
    nothing, whatever the config names)."""
    link, v = config.daemon.link, config.vehicle
    name = facts(link.profile).name
    if dry_run or name == "none":
        return NoOutput(system_id=link.system_id)
    pwm_map = PwmMap(v.pwm)
    if name == "ardupilot-guided":
        return ardupilot_guided(v.pwm_min_us, v.pwm_max_us, pwm_map, link.system_id)
    if name == "px4-offboard":
        return px4_offboard(v.pwm_min_us, v.pwm_max_us, pwm_map, link.system_id)
    return ardupilot_passthrough(
        tuple(m.output_channel for m in v.motors), v.pwm_min_us, v.pwm_max_us, pwm_map,
        link.system_id,
    )  # fmt: skip
