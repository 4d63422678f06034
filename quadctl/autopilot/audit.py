"""The autopilot's parameters against what the configured output profile needs.

Pure: parameter values in, findings out. ``quadctl preflight`` and the daemon (before
every arm) read the parameters (``mavlink.params``) and call ``audit``. Each rule says
what ArduPilot would do otherwise, from its source (the reasons are the ones the shipped
``config/ardupilot/quadctl-passthrough.parm`` gives line by line).

A finding is *required* (the daemon refuses to arm on it, unless ``daemon.audit: warn``)
or advice (printed, logged, never refused).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from quadctl.autopilot import profiles
from quadctl.core.params import Config

RCIN1 = 51  # SERVOn_FUNCTION of RCIN1; RCINn = 50 + n, n = 1..16
RC_PASSTHROUGH_CHANNELS = 16
MOTOR1 = 33  # Motor1..4 = 33..36
QUAD_MOTORS = 4
SERVO_OUTPUTS = 16
RC_OPTION_IGNORE_OVERRIDES = 1 << 1
OVERRIDE_TIME_MAX_S = 3.0  # ArduPilot's default; longer only holds a dead companion's command
# ArduPilot 4.7 renamed the GCS system id; older firmware has the old name.
GCS_SYSID_NAMES = ("MAV_GCS_SYSID", "SYSID_MYGCS")
ADVICE_PARAMS = ("BRD_SAFETY_DEFLT",)  # only boards with a safety switch have it
# The pilot's sticks: RCMAP parameter, name, ArduPilot's default channel.
STICKS = (
    ("RCMAP_ROLL", "Roll", 1),
    ("RCMAP_PITCH", "Pitch", 2),
    ("RCMAP_THROTTLE", "Throttle", 3),
    ("RCMAP_YAW", "Yaw", 4),
)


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
GUIDED_THRUST_AS_THRUST = 1 << 3  # GUID_OPTIONS bit 3
GUIDED_TIMEOUT_MAX_S = 3.0  # ArduPilot's default; longer flies a dead companion's target longer
ARDUPILOT_SPIN = dict(zip(("MOT_SPIN_MIN", "MOT_SPIN_MAX"), profiles.ARDUPILOT_SPIN, strict=True))
PX4_ANGLE_P = dict(zip(("MC_ROLL_P", "MC_PITCH_P"), profiles.PX4_ANGLE_P, strict=True))
OFFBOARD_LOSS_MAX_S = 1.0  # PX4's default COM_OF_LOSS_T
PX4_RCL_EXCEPT_OFFBOARD = 1 << 2
PX4_OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land",
                   5: "Hold", 6: "Terminate", 7: "Disarm"}  # fmt: skip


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
        "GUID_OPTIONS",
        "GUID_TIMEOUT",
        "ATC_ANGLE_BOOST",
        "ATC_INPUT_TC",
        "MOT_THST_EXPO",
        *ARDUPILOT_SPIN,
        "MOT_PWM_MIN",
        "MOT_PWM_MAX",
    ]


# PX4 ≥ 1.13 assigns outputs by function: PWM_MAIN_FUNCn = 101..108 is Motor1..8
# (src/lib/mixer_module/output_functions.yaml). Every PX4 build has PWM_MAIN_FUNCn; the
# PWM range PWM_MAIN_MINn/MAXn exists only where a PWM driver runs (a Pixhawk's outputs,
# not px4_sitl's simulated ones, nor DShot), so it is read where present.
PX4_MOTOR1_FUNCTION = 101
PX4_MAIN_OUTPUTS = 8


def _px4_params() -> list[str]:
    return [
        "MAV_SYS_ID",
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "COM_RCL_EXCEPT",
        "THR_MDL_FAC",
        *PX4_ANGLE_P,
        *(f"PWM_MAIN_FUNC{n}" for n in range(1, PX4_MAIN_OUTPUTS + 1)),
    ]


def px4_motor_outputs(params: dict[str, float | None]) -> dict[int, int]:
    """Motor number (1..4) → the main output that drives it (PWM_MAIN_FUNCn = 100 + motor)."""
    outputs: dict[int, int] = {}
    for n in range(1, PX4_MAIN_OUTPUTS + 1):
        function = params.get(f"PWM_MAIN_FUNC{n}")
        motor = int(function) - PX4_MOTOR1_FUNCTION + 1 if function is not None else 0
        if 1 <= motor <= QUAD_MOTORS:
            outputs.setdefault(motor, n)
    return outputs


def px4_range_params(params: dict[str, float | None]) -> list[str]:
    """The PWM range parameters of the outputs that drive motors, to read where present."""
    return [f"PWM_MAIN_{k}{n}" for n in sorted(px4_motor_outputs(params).values())
            for k in ("MIN", "MAX")]  # fmt: skip


def _close(a: float | None, b: float) -> bool:
    return a is not None and abs(a - b) <= 1e-4 * max(1.0, abs(b))


def guided_audit(config: Config, params: dict[str, float | None]) -> list[Finding]:
    """ArduPilot GUIDED_NOGPS with SET_ATTITUDE_TARGET (ModeGuided, GCS_MAVLink_Copter)."""
    found, need, expect = _findings(params)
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
                f"{PX4_MOTOR1_FUNCTION + k - 1} (Motor{k}) on some main output",
                f"no PWM_MAIN_FUNCn is Motor{k}: PX4 drives no output with motor {k}'s thrust",
                f"PWM_MAIN_FUNCn {PX4_MOTOR1_FUNCTION + k - 1} on the output wired to its ESC",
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
    if action is not None and int(action) in (6, 7):
        need(
            "COM_OBL_RC_ACT",
            "0..5 (a flying mode)",
            f"{PX4_OBL_ACTIONS[int(action)]} on offboard loss stops the motors in the air",
            "COM_OBL_RC_ACT 0 (Position) or 4 (Land)",
        )
    elif action is not None:
        need(
            "COM_OBL_RC_ACT",
            "the failsafe you want",
            f"on offboard loss PX4 switches to {PX4_OBL_ACTIONS.get(int(action), str(action))}",
            "COM_OBL_RC_ACT",
            required=False,
        )
    except_bits = params.get("COM_RCL_EXCEPT")
    if except_bits is not None and int(except_bits) & PX4_RCL_EXCEPT_OFFBOARD:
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
    profile = config.daemon.link.profile
    if profile == "ardupilot-guided":
        return _guided_params()
    if profile == "px4-offboard":
        return _px4_params()
    if profile != "ardupilot-passthrough":
        return []
    channels = [m.output_channel for m in config.vehicle.motors]
    return [
        "FRAME_CLASS",
        *(f"SERVO{n}_FUNCTION" for n in range(1, SERVO_OUTPUTS + 1)),
        "DISARM_DELAY",
        "RC_OVERRIDE_TIME",
        "RC_OPTIONS",
        *(name for name, _, _ in STICKS),
        "FLTMODE_CH",
        *(f"RC{c}_OPTION" for c in channels if c <= RC_PASSTHROUGH_CHANNELS),
        "FS_CRASH_CHECK",
    ]


def receiver_findings(config: Config, rc_in_us: dict[int, int] | None) -> list[Finding]:
    """The RC receiver on quadctl's motor channels, read (RC_CHANNELS) before any override of
    ours masks it. When overrides expire (RC_OVERRIDE_TIME after the daemon stops or dies)
    the passthrough outputs take the receiver's value: it must be no signal or a stop."""
    if config.daemon.link.profile != "ardupilot-passthrough":
        return []
    if rc_in_us is None:
        return [
            Finding(
                "RC_CHANNELS",
                None,
                "an answer",
                "the autopilot did not send its RC "
                "inputs: what the receiver puts on the motor channels was not checked",
                "check that the transmitter sends nothing on the motor channels",
                required=False,
            )
        ]
    found = []
    stop_us = config.vehicle.pwm_min_us
    for k, ch in enumerate((m.output_channel for m in config.vehicle.motors), 1):
        us = rc_in_us.get(ch, 0)
        if us > stop_us:
            found.append(
                Finding(
                    f"RC{ch} input",
                    float(us),
                    f"0 (no signal) or at most {stop_us:g} us",
                    f"when quadctl's overrides expire, motor {k}'s ESC gets the receiver's "
                    f"RC {ch}: {us} us would spin it",
                    f"send nothing on RC {ch} from the transmitter (or "
                    "its minimum), or bind a receiver with 8 channels",
                )
            )
    return found


def full_audit(
    config: Config, params: dict[str, float | None], rc_in_us: dict[int, int] | None
) -> list[Finding]:
    """``audit`` and ``receiver_findings`` together, required findings first."""
    both = audit(config, params) + receiver_findings(config, rc_in_us)
    return sorted(both, key=lambda f: not f.required)


def audit(config: Config, params: dict[str, float | None]) -> list[Finding]:
    """Findings for ``params`` (name → value, None when the autopilot has no such name),
    required ones first, in the order a user should fix them."""
    profile = config.daemon.link.profile
    if profile == "ardupilot-guided":
        return sorted(guided_audit(config, params), key=lambda f: not f.required)
    if profile == "px4-offboard":
        return sorted(px4_audit(config, params), key=lambda f: not f.required)
    if profile != "ardupilot-passthrough":
        return []
    found, need, _ = _findings(params)
    channels = [m.output_channel for m in config.vehicle.motors]
    servo = {n: params.get(f"SERVO{n}_FUNCTION") for n in range(1, SERVO_OUTPUTS + 1)}
    functions = {int(v) for v in servo.values() if v is not None}

    frame = params.get("FRAME_CLASS")
    if frame != 1:
        need(
            "FRAME_CLASS",
            "1 (Quad)",
            "quadctl mixes four motors; ArduPilot's motor arming check wants the frame it drives",
            "FRAME_CLASS 1",
        )

    # Passthrough: each motor's override channel copied to some output.
    for k, ch in enumerate(channels, 1):
        if ch > RC_PASSTHROUGH_CHANNELS:
            found.append(
                Finding(
                    "vehicle.output_channels",
                    float(ch),
                    f"1..{RC_PASSTHROUGH_CHANNELS}",
                    f"motor {k} is on RC {ch}, but passthrough (RCIN1..16) reaches only RC "
                    f"1..{RC_PASSTHROUGH_CHANNELS}",
                    "use RC 9..12 in the config",
                )
            )
            continue
        if RCIN1 + ch - 1 not in functions:
            name = f"SERVO{k}_FUNCTION"
            found.append(
                Finding(
                    name,
                    servo[k],
                    f"{RCIN1 + ch - 1} (RCIN{ch}) on motor {k}'s ESC output",
                    f"no SERVOn_FUNCTION is RCIN{ch}: motor {k}'s pulse widths on RC {ch} reach "
                    "no output",
                    f"{name} {RCIN1 + ch - 1}  (on the output wired to motor {k}'s ESC)",
                )
            )

    # ArduPilot's motor library wants an output for each of the frame's motors.
    free = [n for n in range(5, SERVO_OUTPUTS + 1) if not servo[n]]
    for i in range(QUAD_MOTORS):
        if MOTOR1 + i not in functions:
            out = free.pop(0) if free else 5 + i
            found.append(
                Finding(
                    f"SERVO{out}_FUNCTION",
                    servo.get(out),
                    f"{MOTOR1 + i} (Motor{i + 1}) on an output with no ESC",
                    f"no SERVOn_FUNCTION is Motor{i + 1}: ArduPilot refuses "
                    f'to arm ("PreArm: Motors: no SERVOx_FUNCTION set to Motor{i + 1}")',
                    f"SERVO{out}_FUNCTION {MOTOR1 + i}  (an output with nothing plugged in)",
                )
            )

    # The pilot's sticks and mode switch must not be quadctl's motor channels.
    for name, stick, default in STICKS:
        value = params.get(name)
        mapped = int(value) if value is not None else default
        if mapped in channels:
            need(
                name,
                f"not one of the override channels {channels}",
                f"RC {mapped} is the pilot's {stick.lower()} and would carry motor "
                f"{channels.index(mapped) + 1}'s pulse widths: ArduPilot refuses to arm "
                f'("Arm: {stick} (RC{mapped}) is not neutral") and its STABILIZE would '
                "fly by them",
                "vehicle.output_channels: [9, 10, 11, 12] in the config, with the "
                "SERVOn_FUNCTION lines of config/ardupilot/quadctl-passthrough.parm",
            )
    mode_ch = params.get("FLTMODE_CH")
    if mode_ch is not None and int(mode_ch) in channels:
        need(
            "FLTMODE_CH",
            f"not one of {channels}",
            f"RC {int(mode_ch)} carries a motor's pulse widths and would switch flight modes",
            "FLTMODE_CH 5",
        )
    for ch in channels:
        option = params.get(f"RC{ch}_OPTION")
        if option:
            need(
                f"RC{ch}_OPTION",
                "0",
                f"an aux function on RC {ch} would fire with motor "
                f"{channels.index(ch) + 1}'s pulse widths",
                f"RC{ch}_OPTION 0",
            )

    delay = params.get("DISARM_DELAY")
    if delay != 0:
        need(
            "DISARM_DELAY",
            "0",
            f"ArduPilot would disarm in flight {delay or 10:g} s after "
            "arming (its land detector believes the vehicle landed while RC 1..4 rest)",
            "DISARM_DELAY 0",
        )

    gcs_name = next((n for n in GCS_SYSID_NAMES if params.get(n) is not None), GCS_SYSID_NAMES[0])
    sysid = config.daemon.link.system_id
    if params.get(gcs_name) != sysid:
        need(
            gcs_name,
            f"{sysid} (daemon.link.system_id)",
            "ArduPilot silently ignores overrides from any other system id",
            f"{gcs_name} {sysid}",
        )

    override_s = params.get("RC_OVERRIDE_TIME")
    if override_s is None or not 0 < override_s <= OVERRIDE_TIME_MAX_S:
        why = {
            0.0: "0 disables overrides: nothing would reach the motors",
            -1.0: "-1 never expires: a dead daemon's last pulse widths would be held for ever",
        }.get(override_s or 0.0, "a longer hold flies a dead companion's last command longer")
        need("RC_OVERRIDE_TIME", f"0 < s <= {OVERRIDE_TIME_MAX_S:g}", why, "RC_OVERRIDE_TIME 1")
    rc_options = params.get("RC_OPTIONS")
    if rc_options is not None and int(rc_options) & RC_OPTION_IGNORE_OVERRIDES:
        need(
            "RC_OPTIONS",
            "bit 1 (2) clear",
            "ArduPilot ignores MAVLink overrides",
            f"RC_OPTIONS {int(rc_options) & ~RC_OPTION_IGNORE_OVERRIDES}",
        )

    if params.get("FS_CRASH_CHECK") not in (0.0, None):
        need(
            "FS_CRASH_CHECK",
            "0",
            "the crash check measures the lean against ArduPilot's "
            "level stick target, not quadctl's; live whenever the pilot's throttle stick is "
            "above its minimum, it disarms a vehicle leaning over 30 deg for 2 s (the paper's "
            "gust needs 34)",
            "FS_CRASH_CHECK 0",
            required=False,
        )
    if params.get("BRD_SAFETY_DEFLT") == 0:
        need(
            "BRD_SAFETY_DEFLT",
            "1 on a board with a safety switch",
            "outputs are live from "
            "boot: passthrough drives the ESCs whenever overrides arrive, armed or not",
            "BRD_SAFETY_DEFLT 1 (if the board has a safety switch)",
            required=False,
        )
    return sorted(found, key=lambda f: not f.required)


def first_problem(findings: list[Finding]) -> Finding | None:
    return next((f for f in findings if f.required), None)
