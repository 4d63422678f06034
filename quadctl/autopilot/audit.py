"""The autopilot's parameters against what the configured output profile needs.

Pure: parameter values (and what the failover script reported) in, findings out.
``quadctl preflight`` and the daemon (before every arm) read the parameters
(``mavlink.param_protocol``) and call ``audit``. Each rule says what the autopilot would do
otherwise, from its source (the reasons are the ones the shipped parameter files give
line by line).

A finding is *required* (the daemon refuses to arm on it, unless ``daemon.audit: warn``)
or advice (printed, logged, never refused).

Size: every rule of every profile with its why, in the order a user fixes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from quadctl.autopilot import ardupilot_facts as ardupilot
from quadctl.autopilot import profiles
from quadctl.autopilot import px4_facts as px4
from quadctl.autopilot.ardupilot_facts import (
    FRAME_TYPES,
    GCS_SYSID_NAMES,
    GUIDED_THRUST_AS_THRUST,
    MOTOR1,
    QUAD_MOTORS,
    RC_CHANNELS,
    RC_OPTION_IGNORE_OVERRIDES,
    RC_PASSTHRU,
    RCIN1,
    SERVO_OUTPUTS,
)
from quadctl.autopilot.failover import (
    COMPANION_COMPONENT,
    REPORT_NAME,
    SCRIPT_FIRST_CHANNEL,
    SCRIPT_VERSION,
)
from quadctl.core.params import MotorSpec
from quadctl.settings import Config

ADVICE_PARAMS = ("BRD_SAFETY_DEFLT",)  # only boards with a safety switch have it
MAVLINK2 = 2
LINK_FINDING = "MAVLink version of this link"  # a finding's "param": the wire, not a parameter


@dataclass(frozen=True)
class Finding:
    param: str
    found: float | None  # None: the autopilot has no such parameter
    needed: str
    why: str
    fix: str  # the .parm line that fixes it, or what to change in the quadctl config
    required: bool = True

    def text(self) -> str:
        found = "absent" if self.found is None else f"{self.found:g}"
        return f"{self.param} is {found} (needed: {self.needed}): {self.why}; fix: {self.fix}"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---- the attitude-target profiles ---------------------------------------------------
# What core.attitude_target's throttle map and the lead assume of each autopilot.
GUIDED_TIMEOUT_MAX_S = 3.0  # ArduPilot's default; longer flies a dead companion's target longer
ARDUPILOT_SPIN = dict(zip(("MOT_SPIN_MIN", "MOT_SPIN_MAX"), ardupilot.SPIN, strict=True))
PX4_ANGLE_P = dict(zip(("MC_ROLL_P", "MC_PITCH_P"), px4.ANGLE_P, strict=True))
OFFBOARD_LOSS_MAX_S = px4.OF_LOSS_T_DEFAULT_S
PX4_OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land",
                   5: "Hold", 6: "Terminate", 7: "Disarm"}  # fmt: skip
PX4_OBL_LAND = 4


def _findings(
    params: dict[str, float | None],
) -> tuple[list[Finding], Callable[..., None], Callable[..., None]]:
    """A list of findings; ``need(name, needed, why, fix, required=True)``, which adds one
    with the value the autopilot has for ``name``; and ``expect(name, value, why,
    needed=None)``, which adds one (fix: ``name value``) unless the autopilot has ``value``."""
    found: list[Finding] = []

    def need(name: str, needed: str, why: str, fix: str, required: bool = True) -> None:
        found.append(Finding(name, params.get(name), needed, why, fix, required))

    def expect(name: str, value: float, why: str, needed: str | None = None) -> None:
        if not _close(params.get(name), value):
            need(name, needed or f"{value:g}", why, f"{name} {value:g}")

    return found, need, expect


def _guided_params() -> list[str]:
    return [
        "FRAME_CLASS",
        "SCR_ENABLE",
        "GUID_OPTIONS",
        "GUID_TIMEOUT",
        "ATC_ANGLE_BOOST",
        "ATC_INPUT_TC",
        "MOT_THST_EXPO",
        *ARDUPILOT_SPIN,
        "MOT_PWM_MIN",
        "MOT_PWM_MAX",
    ]


# PX4 ≥ 1.13 assigns outputs by function (px4_facts.MOTOR1_FUNCTION). Every PX4 build has
# PWM_MAIN_FUNCn; the PWM range PWM_MAIN_MINn/MAXn exists only where a PWM driver runs (a
# Pixhawk's outputs, not px4_sitl's simulated ones, nor DShot), so it is read where present.


def _px4_params() -> list[str]:
    return [
        "MAV_SYS_ID",
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "COM_RCL_EXCEPT",
        "THR_MDL_FAC",
        *PX4_ANGLE_P,
        *(f"PWM_MAIN_FUNC{n}" for n in range(1, px4.MAIN_OUTPUTS + 1)),
    ]


def px4_motor_outputs(params: dict[str, float | None]) -> dict[int, int]:
    """Motor number (1..4) → the main output that drives it (PWM_MAIN_FUNCn = 100 + motor)."""
    outputs: dict[int, int] = {}
    for n in range(1, px4.MAIN_OUTPUTS + 1):
        function = params.get(f"PWM_MAIN_FUNC{n}")
        motor = int(function) - px4.MOTOR1_FUNCTION + 1 if function is not None else 0
        if 1 <= motor <= QUAD_MOTORS:
            outputs.setdefault(motor, n)
    return outputs


def px4_range_params(params: dict[str, float | None]) -> list[str]:
    """The PWM range parameters of the outputs that drive motors, to read where present."""
    return [f"PWM_MAIN_{k}{n}" for n in sorted(px4_motor_outputs(params).values())
            for k in ("MIN", "MAX")]  # fmt: skip


def _close(a: float | None, b: float) -> bool:
    return a is not None and abs(a - b) <= 1e-4 * max(1.0, abs(b))


def failover_findings(
    config: Config, params: dict[str, float | None], script_version: float | None
) -> list[Finding]:
    """ArduPilot, either profile: the failover script runs, and takes quadctl's commands."""
    found, need, _ = _findings(params)
    if params.get("SCR_ENABLE") != 1:
        need(
            "SCR_ENABLE",
            "1, then a reboot",
            "without Lua scripting nothing lands the vehicle when quadctl dies (the "
            "passthrough outputs would hold its last pulse widths; GUIDED_NOGPS would level "
            "and drift away)",
            "SCR_ENABLE 1, copy quadctl_failover.lua to APM/scripts/, reboot",
        )
    elif script_version is None or script_version != SCRIPT_VERSION:
        found.append(
            Finding(
                "quadctl_failover.lua",
                script_version,
                f"running, version {SCRIPT_VERSION} (its NAMED_VALUE_FLOAT {REPORT_NAME})",
                "no report from the failover script" if script_version is None else
                f"the autopilot runs version {script_version:g} of the script",
                "copy config/ardupilot/scripts/quadctl_failover.lua to the SD card's "
                "APM/scripts/ and reboot (a Lua error shows as \"Lua: ...\" in the messages)",
            )
        )  # fmt: skip
    gcs_name = next((n for n in GCS_SYSID_NAMES if params.get(n) is not None), GCS_SYSID_NAMES[0])
    sysid = config.daemon.link.system_id
    if params.get(gcs_name) != sysid:
        need(
            gcs_name,
            f"{sysid} (daemon.link.system_id)",
            "the failover script takes quadctl's commands from this system id only",
            f"{gcs_name} {sysid}",
        )
    component = config.daemon.link.component_id
    if component != COMPANION_COMPONENT:
        found.append(
            Finding(
                "daemon.link.component_id",
                float(component),
                f"{COMPANION_COMPONENT} (MAV_COMP_ID_ONBOARD_COMPUTER)",
                "the failover script takes quadctl's commands from this component only (a "
                "ground station with the same system id is another)",
                f"daemon.link.component_id: {COMPANION_COMPONENT} in the config",
            )
        )
    return found


def guided_audit(
    config: Config, params: dict[str, float | None], script_version: float | None = None
) -> list[Finding]:
    """ArduPilot GUIDED_NOGPS with SET_ATTITUDE_TARGET (ModeGuided, GCS_MAVLink_Copter):
    what quadctl's target and thrust assume, and the failover script."""
    found, need, expect = _findings(params)
    found += failover_findings(config, params, script_version)
    v = config.vehicle

    if params.get("FRAME_CLASS") != 1:
        need(
            "FRAME_CLASS", "1 (Quad)", "the thrust map shares U1 among four motors", "FRAME_CLASS 1"
        )
    options = params.get("GUID_OPTIONS")
    if options is None or not int(options) & GUIDED_THRUST_AS_THRUST:
        fixed = int(options or 0) | GUIDED_THRUST_AS_THRUST
        need(
            "GUID_OPTIONS",
            "bit 3 (8) set",
            "without it ArduPilot reads SET_ATTITUDE_TARGET's "
            "thrust as a climb rate: quadctl's hover thrust (~0.6) would climb at 0.5 m/s",
            f"GUID_OPTIONS {fixed}",
        )
    expect(
        "ATC_ANGLE_BOOST",
        0.0,
        "ArduPilot would divide the thrust by cos(tilt): "
        "quadctl's U1 already is the thrust along the tilted axis",
    )
    expect(
        "ATC_INPUT_TC",
        0.0,
        "ArduPilot's input shaping lags quadctl's target (smooth already, with its rate "
        "feed-forward) by its time constant: on ArduCopter SITL the position loop then "
        "oscillated and tipped the vehicle over",
    )
    expect(
        "MOT_THST_EXPO",
        0.0,
        "quadctl linearizes the thrust with the identified map "
        "(eq. 82); ArduPilot's curve on top would bend it again",
    )
    for name, value in ARDUPILOT_SPIN.items():
        expect(name, value, "quadctl's throttle map assumes ArduCopter's default throttle range")
    for name, value in (("MOT_PWM_MIN", v.pwm_min_us), ("MOT_PWM_MAX", v.pwm_max_us)):
        expect(
            name,
            value,
            "the throttle map maps 0..1 onto the vehicle's pulse-width range",
            f"{value:g} (vehicle.{name[4:].lower()}_us)",
        )
    timeout = params.get("GUID_TIMEOUT")
    if timeout is None or not 0 < timeout <= GUIDED_TIMEOUT_MAX_S:
        need(
            "GUID_TIMEOUT",
            f"0 < s <= {GUIDED_TIMEOUT_MAX_S:g}",
            "how long ArduPilot flies "
            "a silent companion's last target before it levels and holds its altitude",
            "GUID_TIMEOUT 3",
        )
    return found


def px4_audit(config: Config, params: dict[str, float | None]) -> list[Finding]:
    """PX4 OFFBOARD with SET_ATTITUDE_TARGET (mavlink_receiver, Commander's failsafes)."""
    found, need, expect = _findings(params)
    v = config.vehicle

    sysid = config.daemon.link.system_id
    if params.get("MAV_SYS_ID") != sysid:
        need(
            "MAV_SYS_ID",
            f"{sysid} (daemon.link.system_id)",
            "PX4 counts a companion's heartbeat only from its own system id",
            f"daemon.link.system_id: {int(params.get('MAV_SYS_ID') or 1)} in the config",
        )
    expect(
        "THR_MDL_FAC",
        0.0,
        "quadctl linearizes the thrust with the identified map "
        "(eq. 82); PX4's thrust model on top would bend it again",
    )
    for name, value in PX4_ANGLE_P.items():
        expect(
            name,
            value,
            "PX4 drops the roll/pitch rate feed-forward with an attitude; "
            f"quadctl sends the attitude ahead by rate / {value:g} instead",
        )
    motors = px4_motor_outputs(params)
    for k in range(1, QUAD_MOTORS + 1):
        if k not in motors:
            need(
                f"PWM_MAIN_FUNC{k}",
                f"{px4.MOTOR1_FUNCTION + k - 1} (Motor{k}) on some main output",
                f"no PWM_MAIN_FUNCn is Motor{k}: PX4 drives no output with motor {k}'s thrust",
                f"PWM_MAIN_FUNCn {px4.MOTOR1_FUNCTION + k - 1} on the output wired to its ESC",
            )
            continue
        n = motors[k]
        for name, value in ((f"PWM_MAIN_MIN{n}", v.pwm_min_us), (f"PWM_MAIN_MAX{n}", v.pwm_max_us)):
            if params.get(name) is not None:  # a PWM output (absent: simulated or DShot)
                expect(
                    name,
                    value,
                    f"thrust 0..1 maps onto output {n}'s pulse-width range, which quadctl's "
                    "thrust map takes for the vehicle's",
                )
    loss = params.get("COM_OF_LOSS_T")
    if loss is None or not 0 < loss <= OFFBOARD_LOSS_MAX_S:
        need(
            "COM_OF_LOSS_T",
            f"0 < s <= {OFFBOARD_LOSS_MAX_S:g}",
            "how long PX4 flies a "
            "silent companion's last setpoint before its failsafe (COM_OBL_RC_ACT)",
            "COM_OF_LOSS_T 1",
        )
    action = params.get("COM_OBL_RC_ACT")
    if action is None or int(action) != PX4_OBL_LAND:
        what = "absent" if action is None else PX4_OBL_ACTIONS.get(int(action), str(action))
        need(
            "COM_OBL_RC_ACT",
            f"{PX4_OBL_LAND} (Land)",
            f"on offboard loss (quadctl silent) PX4 would switch to {what}: Position and "
            "Altitude wait for a pilot's sticks, Return climbs, Hold hovers until the "
            "battery ends, Terminate and Disarm stop the motors in the air",
            f"COM_OBL_RC_ACT {PX4_OBL_LAND}",
        )
    except_bits = params.get("COM_RCL_EXCEPT")
    if except_bits is not None and int(except_bits) & px4.RCL_EXCEPT_OFFBOARD:
        need(
            "COM_RCL_EXCEPT",
            "bit 2 clear with a pilot on RC",
            "RC loss is ignored in OFFBOARD: the pilot's transmitter cannot take over by losing it",
            "COM_RCL_EXCEPT 0 unless flying without RC",
            required=False,
        )
    return found


def required_params(config: Config) -> list[str]:
    """The parameters every audit of this config reads (besides the GCS system id, which
    has two names, and the advice-only ones)."""
    profile = profiles.facts(config.daemon.link.profile)
    if profile.autopilot == "px4":
        return _px4_params()
    if profile.autopilot != "ardupilot":
        return []
    if not profile.motors_on_overrides:
        return _guided_params()
    return [
        *_guided_params(),
        "FRAME_TYPE",
        *(f"SERVO{n}_FUNCTION" for n in range(1, SERVO_OUTPUTS + 1)),
        "RC_SPEED",
        "RC_OPTIONS",
    ]


def ardupilot_motor_layout(frame_type: int) -> list[tuple[float, int]] | None:
    """ArduPilot's Motor1..4 of a quad (AP_MotorsMatrix::setup_quad_matrix): each motor's
    direction from the nose (deg, positive to the right) and spin (+1 counter-clockwise),
    for FRAME_TYPE 0 ('+') and 1 ('X'); None for another type."""
    if frame_type == 0:
        return [(90.0, +1), (-90.0, +1), (0.0, -1), (180.0, -1)]
    if frame_type == 1:
        return [(45.0, +1), (-135.0, +1), (-45.0, -1), (135.0, -1)]
    return None


def motor_bearing_deg(spec: MotorSpec) -> float:
    """Where a config's motor sits, as ArduPilot's layout says it: degrees from the nose,
    positive to the right (quadctl's body y is left)."""
    return math.degrees(math.atan2(-spec.y_m, spec.x_m))


def motor_is_at(spec: MotorSpec, bearing_deg: float, spin: int) -> bool:
    """The config's motor is the one at ``bearing_deg`` turning ``spin`` (within 10°)."""
    off_deg = abs((motor_bearing_deg(spec) - bearing_deg + 180.0) % 360.0 - 180.0)
    return off_deg <= 10.0 and spec.spin == spin


def frame_findings(config: Config, params: dict[str, float | None]) -> list[Finding]:
    """ArduPilot's mixer flies the vehicle once the failover takes over: its frame must be
    quadctl's, motor for motor (RC 8 + k is ArduPilot's Motor k). Advice only: the paper's
    '+' numbering (s500.yaml) has the front and back rotors turning the other way from
    ArduPilot's '+', which no FRAME_TYPE describes."""
    frame_type = params.get("FRAME_TYPE")
    layout = ardupilot_motor_layout(int(frame_type)) if frame_type is not None else None
    if layout is None:
        return []
    mismatches = []
    for i, m in enumerate(config.vehicle.motors, 1):
        k = m.output_channel - SCRIPT_FIRST_CHANNEL + 1
        if not 1 <= k <= QUAD_MOTORS:
            continue  # passthrough_audit names the channel
        if not motor_is_at(m, *layout[k - 1]):
            mismatches.append(f"motor {i} (RC {m.output_channel})")
    if not mismatches:
        return []
    name = FRAME_TYPES.get(int(frame_type or 0), str(frame_type))
    return [
        Finding(
            "FRAME_TYPE",
            frame_type,
            "the frame of vehicle.frame / vehicle.motors, motor for motor",
            f"{', '.join(mismatches)} {'is' if len(mismatches) == 1 else 'are'} not where "
            f"ArduPilot's {name} frame puts Motor k (RC 8 + k), or turn the other way: when "
            "the failover lands the vehicle, ArduPilot's mixer would drive them as other motors",
            "FRAME_TYPE of the vehicle, and vehicle.frame / output_channels that match it",
            required=False,
        )
    ]


def passthrough_audit(
    config: Config, params: dict[str, float | None], script_version: float | None = None
) -> list[Finding]:
    """ArduPilot with the failover script applying quadctl's pulse widths to Motor1..4,
    ArduPilot's own controllers flying the same attitude target in GUIDED_NOGPS meanwhile
    (``guided_audit``: what that target assumes)."""
    found = guided_audit(config, params, script_version)
    extra, need, _ = _findings(params)
    channels = [m.output_channel for m in config.vehicle.motors]
    servo = {n: params.get(f"SERVO{n}_FUNCTION") for n in range(1, SERVO_OUTPUTS + 1)}
    functions = {int(v) for v in servo.values() if v is not None}

    script_channels = list(range(SCRIPT_FIRST_CHANNEL, SCRIPT_FIRST_CHANNEL + QUAD_MOTORS))
    if sorted(channels) != script_channels:
        found.append(
            Finding(
                "vehicle.output_channels",
                None,
                f"{script_channels} in some order (RC 8 + k is ArduPilot's Motor k)",
                f"the failover script reads RC 9..12 only; the config sends on {channels}",
                "vehicle.output_channels: RC 8 + the ArduPilot motor number of each motor",
            )
        )
    for k in range(1, QUAD_MOTORS + 1):
        if MOTOR1 + k - 1 not in functions:
            name = f"SERVO{k}_FUNCTION"
            found.append(
                Finding(
                    name,
                    servo[k],
                    f"{MOTOR1 + k - 1} (Motor{k}) on the output wired to its ESC",
                    f"no SERVOn_FUNCTION is Motor{k}: the script puts motor {k}'s pulse widths "
                    'nowhere, and ArduPilot refuses to arm ("PreArm: Motors: no SERVOx_FUNCTION '
                    f'set to Motor{k}")',
                    f"{name} {MOTOR1 + k - 1}  (on the output wired to motor {k}'s ESC)",
                )
            )
    for n, function in servo.items():
        f = int(function or 0)
        if f == RC_PASSTHRU or RCIN1 <= f < RCIN1 + RC_CHANNELS:
            found.append(
                Finding(
                    f"SERVO{n}_FUNCTION",
                    function,
                    "a Motor function, or one that is not RC passthrough",
                    f"output {n} copies an RC input (the old passthrough set-up): it runs at "
                    "SERVO_RATE (50 Hz on a real board) and ignores arming, the emergency stop "
                    "and the failover",
                    f"SERVO{n}_FUNCTION {MOTOR1 + n - 1 if n <= QUAD_MOTORS else 0}",
                )
            )
    rc_options = params.get("RC_OPTIONS")
    if rc_options is None or not int(rc_options) & RC_OPTION_IGNORE_OVERRIDES:
        fixed = int(rc_options or 0) | RC_OPTION_IGNORE_OVERRIDES
        need(
            "RC_OPTIONS",
            "bit 1 (2) set",
            "ArduPilot would take quadctl's pulse widths on RC 9..12 as RC input too: "
            "they would mask a lost receiver from its radio failsafe",
            f"RC_OPTIONS {fixed}",
        )
    rate = params.get("RC_SPEED")
    loop_hz = config.loop.rate_hz
    if rate is None or rate < loop_hz:
        need(
            "RC_SPEED",
            f">= {loop_hz:g} Hz (the loop rate)",
            "the motor outputs would drop most of quadctl's pulse widths",
            "RC_SPEED 490",
        )
    if params.get("FRAME_CLASS") == 1:
        found += frame_findings(config, params)
    if params.get("BRD_SAFETY_DEFLT") == 0:
        need(
            "BRD_SAFETY_DEFLT",
            "1 on a board with a safety switch",
            "outputs are live from boot",
            "BRD_SAFETY_DEFLT 1 (if the board has a safety switch)",
            required=False,
        )
    return found + extra


def link_findings(config: Config, link_version: int | None) -> list[Finding]:
    """The link the audit runs on (the daemon's own): the autopilot's port speaks MAVLink 2.
    ``link_version`` is what its heartbeats arrived in (None: not known)."""
    if link_version is None or link_version == MAVLINK2:
        return []
    if profiles.facts(config.daemon.link.profile).autopilot == "ardupilot":
        fix = (
            "SERIALn_PROTOCOL 2 for the companion's port n (SERIAL2 is TELEM2 on most "
            "Pixhawks; the shipped .parm sets it), then reboot"
        )
    else:
        fix = "MAV_PROTO_VER 0 (PX4's default: MAVLink 2 once quadctl speaks it), then reboot"
    why = (
        "the autopilot's port answers in MAVLink 1: it cannot sign (daemon.link."
        "signing_key_file), sends no message above id 255 (PX4's EVENT, its arming reasons) "
        "and drops extension fields (COMMAND_ACK's details, long STATUSTEXTs)"
    )
    return [Finding(LINK_FINDING, float(link_version), f"MAVLink {MAVLINK2}", why, fix)]


def audit(
    config: Config,
    params: dict[str, float | None],
    script_version: float | None = None,
    link_version: int | None = None,
) -> list[Finding]:
    """Findings for ``params`` (name → value, None when the autopilot has no such name),
    the failover script's reported version (None: no report) and the MAVLink version of
    the autopilot's side of this link (None: not known), required ones first, in the order
    a user should fix them."""
    profile = profiles.facts(config.daemon.link.profile)
    if profile.autopilot == "px4":
        found = px4_audit(config, params)
    elif profile.autopilot != "ardupilot":
        return []
    elif profile.motors_on_overrides:
        found = passthrough_audit(config, params, script_version)
    else:
        found = guided_audit(config, params, script_version)
    found = link_findings(config, link_version) + found
    return sorted(found, key=lambda f: not f.required)


def first_problem(findings: list[Finding]) -> Finding | None:
    return next((f for f in findings if f.required), None)
