"""ArduCopter's own rules, as the simulated peer keeps them, with ArduCopter's defaults.

A simulated autopilot is worth what its refusals are worth: each rule here is read from
ArduPilot's source (master, 4.7.0-dev) and named after it, so that a setup that fails on
the vehicle fails in the sim with the same words.

* RC input (``RC_Channel``, ``RC_Channels``): every channel reads its override (from
  ``MAV_GCS_SYSID`` only, each expiring after ``RC_OVERRIDE_TIME``) or else the RC
  receiver. The simulated receiver is a transmitter at rest, as ArduPilot's SITL gives
  one: sticks centred at 1500 µs, throttle (RC3) and switches low at 1000 µs, on the first
  ``SIM_RC_CHANCOUNT`` channels (8); a channel beyond them carries no signal (0). Channels
  9..16 of a bigger receiver carry ``SIM_RC_SPARE_US`` (1500, as many transmitters send
  on channels nothing is assigned to).
* The pilot's sticks are RC ``RCMAP_ROLL/PITCH/THROTTLE/YAW`` (1, 2, 3, 4), read with
  ArduCopter's dead zones (20 µs; 30 µs at the bottom of the throttle) over 1100..1900 µs:
  an override on those channels *is* the pilot's stick (``RC_Channel::pwm_to_angle_dz``).
* Outputs (``SRV_Channel::output_ch``): ``SERVOn_FUNCTION`` 51..66 (RCIN1..16) and 1
  (RCPassThru) copy the channel's input, armed or not (passthrough ignores arming);
  33..36 (Motor1..4) carry ArduPilot's own mixer, which is not modelled beyond its spool
  logic: ``MOT_PWM_MIN`` disarmed, ``MOT_SPIN_ARM`` at ground idle, and the pilot's
  throttle above it, with no attitude control of its own; anything else sends no pulses.
* Arming (``AP_Arming_Copter::run_pre_arm_checks``, ``arm_checks``,
  ``AP_Arming::rc_arm_checks``, ``AP_MotorsMatrix`` arming checks): a frame of four
  motors, each motor function on some output; RC present and throttle above
  ``FS_THR_VALUE`` while ``FS_THR_ENABLE`` is set; the mode armable; not leaning beyond
  ``ANGLE_MAX``; throttle at zero in a manual-throttle mode; roll, pitch and yaw neutral
  (and throttle, ``RC_OPTIONS`` bit 5, set by default). Every failing check is reported,
  "PreArm: …" before "Arm: …", as ArduPilot does.
* The land detector (``land_detector.cpp``): disarmed means landed; armed and landed it
  stays landed until ArduPilot's own throttle output exceeds half of ``MOT_THST_HOVER``;
  flying, it is landed after 1 s of throttle at its lower limit, acceleration (1 Hz
  filtered, gravity removed) under 1 m/s² and vertical speed under 1 m/s.
* ``auto_disarm_check`` (``motors.cpp``): armed, landed and throttle at zero for
  ``DISARM_DELAY`` seconds (default 10) → disarm.
* ``crash_check`` (``crash_check.cpp``): armed, not landed, ``FS_CRASH_CHECK`` on, filtered
  acceleration under 3 m/s² and the thrust axis over 30° from the pilot's stick target for
  2 s → "Crash: Disarming".
* The radio failsafe (``events.cpp``): the receiver reports loss (``SIM_RC_FAIL``) with
  ``FS_THR_ENABLE`` on; on the ground, or with the throttle at zero in STABILIZE,
  ArduCopter disarms ("Radio Failsafe - Disarming"), else it lands (RTL is not modelled).
* A MAVLink disarm is refused while the land detector says flying, unless forced.

* The failover script (``config/ardupilot/scripts/quadctl_failover.lua``, ``FailoverScript``)
  when ``SCR_ENABLE`` was 1 at boot: armed in GUIDED_NOGPS, the companion's RC 9..12 (from
  MAV_GCS_SYSID, component 191) on Motor1..4 for 0.1 s each; the companion silent 0.3 s →
  LAND, latched until the disarm; NAMED_VALUE_FLOAT QCFO_VER once a second.
* LAND (``mode_land.cpp``): ArduPilot's own controllers descend (``sim.inner_loop``'s hold
  stand-in at ``LAND_SPEED``) and disarm once landed (the land detector's second on the
  ground).

What is not here: ArduPilot's position controller (LAND's is a stand-in), and its attitude
controller outside the guided modes and LAND (there the Motor outputs follow the throttle
stick only; in GUIDED / GUIDED_NOGPS ``sim.inner_loop`` flies the attitude target on them,
``mixer_pwm_us``), its EKF (positions are exact), the no-pulse RC timeout, GPS and compass
checks.

Size: ArduCopter's rules and defaults, each named after the source it is read from: one
module per firmware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadctl.autopilot.ardupilot_facts import (
    FRAME_CLASS_QUAD,
    MODES,
    MOTOR1,
    QUAD_MOTORS,
    RC_CHANNELS,
    RC_OPTION_ARMING_CHECK_THROTTLE,
    RC_OPTION_IGNORE_OVERRIDES,
    RC_PASSTHRU,
    RCIN1,
    SERVO_OUTPUTS,
    SPIN,
    STABILIZE,
)
from quadctl.autopilot.ardupilot_facts import GUIDED_NOGPS as GUIDED_NOGPS_MODE
from quadctl.autopilot.ardupilot_facts import LAND as LAND_MODE
from quadctl.autopilot.failover import COMPANION_COMPONENT, SCRIPT_HOLD_S, SCRIPT_SILENT_S
from quadctl.core.frames import Quat, rotation_from_quat
from quadctl.core.vec import Vec3
from quadctl.sim.autopilot_rules import Disarm

# RC_Channel ranges and ArduCopter's dead zones (Copter::init_rc_in).
RC_MIN_US, RC_TRIM_US, RC_MAX_US = 1100, 1500, 1900
ANGLE_DZ_US = 20
THROTTLE_DZ_US = 30
# A transmitter at rest, as SITL gives one: sticks centred, throttle and switches low.
RECEIVER_AT_REST_US = (1500, 1500, 1000, 1500, 1000, 1000, 1000, 1000)

LAND_DETECTOR_TRIGGER_S = 1.0
LAND_DETECTOR_ACCEL_MAX_M_S2 = 1.0
LAND_DETECTOR_DESCENT_MAX_M_S = 1.0
CRASH_CHECK_TRIGGER_S = 2.0
CRASH_CHECK_ANGLE_DEVIATION_DEG = 30.0
CRASH_CHECK_ACCEL_MAX_M_S2 = 3.0
ACCEL_FILTER_HZ = 1.0  # land_accel_ef_filter

# The modes this ArduCopter flies (ardupilot_facts.MODES names them all).
MODE_NAMES = {m: MODES[m] for m in (STABILIZE, 2, 4, LAND_MODE, GUIDED_NOGPS_MODE)}
MANUAL_THROTTLE_MODES = {STABILIZE}  # (ACRO is not simulated)
NOT_ARMABLE_MODES = {LAND_MODE}
LAND_SPEED_M_S = 0.5  # LAND_SPEED (cm/s 50) below LAND_ALT_LOW

# ArduCopter's defaults for every parameter these rules read. SITL --model quad sets the
# frame (FRAME_CLASS 1, FRAME_TYPE 0 '+'); the motor library puts Motor1..4 on outputs 1..4.
DEFAULT_PARAMS: dict[str, float] = {
    "MAV_SYSID": 1.0,
    "MAV_GCS_SYSID": 255.0,  # SYSID_MYGCS before 4.7
    "FRAME_CLASS": float(FRAME_CLASS_QUAD),
    "FRAME_TYPE": 0.0,
    **{f"SERVO{n}_FUNCTION": float(MOTOR1 + n - 1 if n <= 4 else 0) for n in range(1, 17)},
    "MOT_PWM_MIN": 1000.0,
    "MOT_PWM_MAX": 2000.0,
    "MOT_SPIN_ARM": 0.10,
    "MOT_THST_HOVER": 0.35,
    "RCMAP_ROLL": 1.0,
    "RCMAP_PITCH": 2.0,
    "RCMAP_THROTTLE": 3.0,
    "RCMAP_YAW": 4.0,
    "FLTMODE_CH": 5.0,
    **{f"RC{n}_OPTION": 0.0 for n in range(1, 17)},
    "RC_OVERRIDE_TIME": 3.0,
    "RC_OPTIONS": float(RC_OPTION_ARMING_CHECK_THROTTLE),
    "DISARM_DELAY": 10.0,
    "FS_CRASH_CHECK": 1.0,
    "FS_THR_ENABLE": 1.0,
    "FS_THR_VALUE": 975.0,
    "FS_GCS_ENABLE": 0.0,
    "ARMING_CHECK": 1.0,
    "ANGLE_MAX": 3000.0,  # centidegrees
    # Guided attitude targets (ModeGuided, GCS_MAVLink_Copter, AP_MotorsMulticopter).
    "GUID_OPTIONS": 0.0,  # bit 3 (8): SET_ATTITUDE_TARGET's thrust is thrust, else a climb rate
    "GUID_TIMEOUT": 3.0,  # s without a target: level, climb rate 0
    "WPNAV_SPEED_UP": 250.0,  # cm/s: a climb-rate "thrust" of 1
    "WPNAV_SPEED_DN": 150.0,
    "ATC_ANGLE_BOOST": 1.0,  # throttle / cos(tilt) on top of the target's thrust
    "ATC_INPUT_TC": 0.15,  # s: input shaping of the attitude target (not modelled: inner_loop)
    "MOT_SPOOL_TIME": 0.5,  # s: spool-up from ground idle once the interlock is on
    "MOT_THST_EXPO": 0.65,  # thrust curve; 0 = linear (the companion linearizes)
    "MOT_SPIN_MIN": SPIN[0],
    "MOT_SPIN_MAX": SPIN[1],
    # SITL's board has this parameter (no safety switch: 0), as ArduCopter 4.7 SITL answered
    # (tests/data/firmware/ardupilot.json): the audit's advice about it shows here too.
    "BRD_SAFETY_DEFLT": 0.0,
    "SCR_ENABLE": 0.0,  # Lua scripting (read at boot)
    "RC_SPEED": 490.0,  # Hz: the motor outputs' rate
    # The companion's port (the sim's links are all one port): 2 MAVLink 2; 1 MAVLink 1,
    # which ArduPilot answers in even when spoken to in MAVLink 2 (GCS_Common.cpp,
    # packetReceived switches only a port set to 2)
    "SERIAL0_PROTOCOL": 2.0,
}
# The simulated receiver, settable like SITL's SIM_ parameters.
RECEIVER_PARAMS: dict[str, float] = {
    "SIM_RC_CHANCOUNT": 8.0,  # receiver channels, as SITL's (beyond them: no signal)
    "SIM_RC_FAIL": 0.0,  # 1: the receiver reports loss of the transmitter
    "SIM_RC_SPARE_US": 1500.0,  # what a receiver with more than 8 channels sends on 9..16
}


@dataclass(frozen=True)
class Sticks:
    """The pilot's inputs as ArduCopter reads them: roll/pitch/yaw in ±4500, throttle 0..1000."""

    roll: int
    pitch: int
    throttle: int
    yaw: int


def angle_in(radio_us: int) -> int:
    """RC_Channel::pwm_to_angle_dz: ±4500 over 1100..1900 µs, 0 within the dead zone."""
    r = min(max(radio_us, RC_MIN_US), RC_MAX_US)
    if r > RC_TRIM_US + ANGLE_DZ_US:
        return round(4500 * (r - RC_TRIM_US - ANGLE_DZ_US) / (RC_MAX_US - RC_TRIM_US - ANGLE_DZ_US))
    if r < RC_TRIM_US - ANGLE_DZ_US:
        return round(4500 * (r - RC_TRIM_US + ANGLE_DZ_US) / (RC_TRIM_US - ANGLE_DZ_US - RC_MIN_US))
    return 0


def throttle_in(radio_us: int) -> int:
    """RC_Channel::pwm_to_range_dz: 0..1000 over 1100..1900 µs, 0 up to 30 µs above the bottom."""
    r = min(max(radio_us, RC_MIN_US), RC_MAX_US)
    low = RC_MIN_US + THROTTLE_DZ_US
    return round(1000 * (r - low) / (RC_MAX_US - low)) if r > low else 0


def pilot_throttle(throttle: int, hover: float) -> float:
    """Mode::get_pilot_desired_throttle: mid stick gives MOT_THST_HOVER, through its expo."""
    t = min(max(throttle, 0), 1000)
    x = t * 0.5 / 500 if t < 500 else 0.5 + (t - 500) * 0.5 / 500
    expo = min(max(-(hover - 0.5) / 0.375, -0.5), 1.0)
    return x * (1.0 - expo) + expo * x**3


def _tilt_between(quat: Quat, roll_rad: float, pitch_rad: float) -> float:
    """Angle (rad) between the body z axis and that of a level-yaw target attitude."""
    r = rotation_from_quat(quat)
    z = (r[0][2], r[1][2], r[2][2])
    sr, cr, sp, cp = (
        math.sin(roll_rad),
        math.cos(roll_rad),
        math.sin(pitch_rad),
        math.cos(pitch_rad),
    )
    zt = (cr * sp, -sr, cr * cp)  # body z of R_z(0) R_y(pitch) R_x(roll)
    dot = sum(a * b for a, b in zip(z, zt, strict=True))
    return math.acos(max(-1.0, min(1.0, dot)))


@dataclass
class ArduCopterRules:
    """The state those rules keep. ``params`` is the peer's live parameter table, with
    DEFAULT_PARAMS and RECEIVER_PARAMS (or values for them) in it."""

    params: dict[str, float]
    overrides: dict[int, tuple[int, float]] = field(default_factory=dict)  # ch → (µs, set at)
    had_override: bool = False
    land_complete: bool = True
    _land_count_s: float = 0.0
    _disarm_timer_s: float = 0.0
    _crash_timer_s: float = 0.0
    _accel_filt: Vec3 = (0.0, 0.0, 0.0)
    _last_vel: Vec3 | None = None
    radio_failsafe: bool = False
    # Motor1..4 outputs while ArduPilot's own attitude loop flies (guided attitude target):
    # the mixer's pulse widths, set by the peer each loop; None: the stick-throttle model.
    mixer_pwm_us: tuple[float, ...] | None = None
    # Motor1..4 while the failover script holds the companion's pulse widths on them.
    script_pwm_us: tuple[int, ...] | None = None

    def p(self, name: str) -> float:
        return self.params[name]

    # ---- RC input ----------------------------------------------------------------------

    def receiver_us(self, ch: int) -> int:
        """What the RC receiver gives channel ``ch`` (1-based); 0 is no signal."""
        if self.p("SIM_RC_FAIL") != 0 or ch > int(self.p("SIM_RC_CHANCOUNT")):
            return 0
        if ch <= len(RECEIVER_AT_REST_US):
            return RECEIVER_AT_REST_US[ch - 1]
        return int(self.p("SIM_RC_SPARE_US"))

    def has_receiver(self) -> bool:
        return self.receiver_us(1) != 0

    def radio_in(self, ch: int) -> int:
        """RC_Channel::get_radio_in: the override while it lasts, else the receiver."""
        override = self.overrides.get(ch)
        if override is not None and not int(self.p("RC_OPTIONS")) & RC_OPTION_IGNORE_OVERRIDES:
            return override[0]
        return self.receiver_us(ch)

    def sticks(self) -> Sticks:
        def read(name: str) -> int:
            return self.radio_in(int(self.p(name)))

        def angle(name: str) -> int:
            us = read(name)
            return angle_in(us) if us else 0  # no signal: no stick (ArduPilot is in failsafe)

        thr = read("RCMAP_THROTTLE")
        return Sticks(
            angle("RCMAP_ROLL"), angle("RCMAP_PITCH"), throttle_in(thr) if thr else 0,
            angle("RCMAP_YAW"),
        )  # fmt: skip

    def expire_overrides(self, now: float) -> list[int]:
        """Drop overrides older than RC_OVERRIDE_TIME (−1: never); returns the channels dropped."""
        timeout = self.p("RC_OVERRIDE_TIME")
        if timeout < 0:
            return []
        expired = [ch for ch, (_, t) in self.overrides.items() if now - t > timeout]
        for ch in expired:
            del self.overrides[ch]
        return expired

    # ---- outputs -----------------------------------------------------------------------

    def servo_output(self, n: int, armed: bool) -> int:
        """Pulse width (µs, 0 = none) on SERVOn, as SRV_Channel::output_ch sets it."""
        func = int(self.p(f"SERVO{n}_FUNCTION"))
        if RCIN1 <= func < RCIN1 + RC_CHANNELS:
            return self.radio_in(func - RCIN1 + 1)
        if func == RC_PASSTHRU:
            return self.radio_in(n)
        if MOTOR1 <= func < MOTOR1 + QUAD_MOTORS:
            if self.script_pwm_us is not None:  # the script's override, armed or not
                return self.script_pwm_us[func - MOTOR1]
            if not armed:
                return round(self.p("MOT_PWM_MIN"))
            if self.mixer_pwm_us is not None:
                return round(self.mixer_pwm_us[func - MOTOR1])
            throttle = pilot_throttle(self.sticks().throttle, self.p("MOT_THST_HOVER"))
            spin_arm = self.p("MOT_SPIN_ARM")
            level = spin_arm + (1.0 - spin_arm) * throttle
            lo, hi = self.p("MOT_PWM_MIN"), self.p("MOT_PWM_MAX")
            return round(lo + (hi - lo) * level)
        return 0

    def servo_outputs(self, armed: bool) -> list[int]:
        """SERVO1..16 (SERVO_OUTPUT_RAW)."""
        return [self.servo_output(n, armed) for n in range(1, SERVO_OUTPUTS + 1)]

    # ---- arming ------------------------------------------------------------------------

    def prearm_failures(self) -> list[str]:
        """AP_Arming_Copter::run_pre_arm_checks, the parts this sim has (motors, RC)."""
        if int(self.p("FRAME_CLASS")) != FRAME_CLASS_QUAD:
            return ["PreArm: Motors: Check frame class and type"]
        functions = {int(self.p(f"SERVO{n}_FUNCTION")) for n in range(1, SERVO_OUTPUTS + 1)}
        for i in range(QUAD_MOTORS):
            if MOTOR1 + i not in functions:
                return [f"PreArm: Motors: no SERVOx_FUNCTION set to Motor{i + 1}"]
        if self.p("ARMING_CHECK") == 0 or self.p("FS_THR_ENABLE") == 0:
            return []
        if not self.has_receiver() and not self.had_override:
            return ["PreArm: RC not found"]
        if self.radio_in(int(self.p("RCMAP_THROTTLE"))) < self.p("FS_THR_VALUE"):
            return ["PreArm: Throttle below failsafe"]
        return []

    def arm_failures(self, mode: int, tilt_rad: float) -> list[str]:
        """AP_Arming_Copter::arm_checks and AP_Arming::rc_arm_checks."""
        if mode in NOT_ARMABLE_MODES:
            return [f"Arm: {MODE_NAMES.get(mode, str(mode))} mode not armable"]
        if self.p("ARMING_CHECK") == 0:
            return []
        if math.degrees(tilt_rad) * 100 > self.p("ANGLE_MAX"):
            return ["Arm: Leaning"]
        sticks = self.sticks()
        if mode in MANUAL_THROTTLE_MODES and sticks.throttle > 0:
            return ["Arm: Throttle too high"]
        if not self.has_receiver() and not self.overrides:
            return []  # rc_arm_checks run only with RC input in the last second
        failures = []
        for label, key, value in (
            ("Roll", "RCMAP_ROLL", sticks.roll),
            ("Pitch", "RCMAP_PITCH", sticks.pitch),
            ("Yaw", "RCMAP_YAW", sticks.yaw),
        ):
            if value != 0:
                failures.append(f"Arm: {label} (RC{int(self.p(key))}) is not neutral")
        if int(self.p("RC_OPTIONS")) & RC_OPTION_ARMING_CHECK_THROTTLE and sticks.throttle != 0:
            failures.append(f"Arm: Throttle (RC{int(self.p('RCMAP_THROTTLE'))}) is not neutral")
        return failures

    def on_armed(self) -> None:
        self.land_complete = True  # disarmed was landed; arming leaves it so
        self._land_count_s = self._disarm_timer_s = self._crash_timer_s = 0.0

    def gcs_disarm_allowed(self) -> bool:
        """AP_Arming_Copter::disarm: a MAVLink disarm only while the land detector says landed."""
        return self.land_complete

    # ---- the detectors, each physics step ----------------------------------------------

    def update(
        self,
        dt: float,
        armed: bool,
        mode: int,
        vel_m_s: Vec3,
        quat: Quat,
        autopilot_throttle: float | None = None,
        target_euler: Vec3 | None = None,
    ) -> Disarm | int | None:
        """Land detector, auto-disarm, crash check and radio failsafe over ``dt`` seconds.

        ``autopilot_throttle``: in a mode whose throttle is ArduPilot's own (guided), the
        throttle it outputs (0..1), which the land detector reads instead of the stick's;
        ``target_euler`` (z-up): the attitude target the crash check measures against.
        Returns a Disarm when ArduCopter disarms itself, a mode when it changes mode
        (radio failsafe in the air), else None.
        """
        accel = (0.0, 0.0, 0.0)
        if self._last_vel is not None and dt > 0:
            accel = tuple((v - w) / dt for v, w in zip(vel_m_s, self._last_vel, strict=True))  # type: ignore[assignment]
        self._last_vel = vel_m_s
        alpha = 1.0 - math.exp(-2 * math.pi * ACCEL_FILTER_HZ * dt)
        self._accel_filt = tuple(  # type: ignore[assignment]
            f + alpha * (a - f) for f, a in zip(self._accel_filt, accel, strict=True)
        )
        if not armed:
            self.land_complete = True
            self._land_count_s = self._disarm_timer_s = self._crash_timer_s = 0.0
            self.radio_failsafe = self.p("SIM_RC_FAIL") != 0
            return None
        sticks = self.sticks()
        throttle_zero = sticks.throttle <= 0
        hover = self.p("MOT_THST_HOVER")
        throttle_out = (
            pilot_throttle(sticks.throttle, hover)
            if autopilot_throttle is None
            else autopilot_throttle
        )
        accel_len = math.sqrt(sum(a * a for a in self._accel_filt))
        if self.land_complete:
            if throttle_out > hover / 2.0:  # get_non_takeoff_throttle
                self.land_complete = False
                self._land_count_s = 0.0
        else:
            # throttle output at its lower limit
            lower_limit = throttle_zero if autopilot_throttle is None else throttle_out <= 0.01
            still = accel_len <= LAND_DETECTOR_ACCEL_MAX_M_S2
            slow = abs(vel_m_s[2]) < LAND_DETECTOR_DESCENT_MAX_M_S
            if lower_limit and still and slow:
                self._land_count_s += dt
                if self._land_count_s >= LAND_DETECTOR_TRIGGER_S:
                    self.land_complete = True
                    self._land_count_s = 0.0
            else:
                self._land_count_s = 0.0
        # Radio failsafe: the receiver reports loss (events.cpp failsafe_radio_on_event).
        rc_lost = self.p("SIM_RC_FAIL") != 0 and self.p("FS_THR_ENABLE") != 0
        if rc_lost and not self.radio_failsafe:
            self.radio_failsafe = True
            on_ground = self.land_complete or (mode in MANUAL_THROTTLE_MODES and throttle_zero)
            if on_ground:  # should_disarm_on_failsafe
                return Disarm("Radio Failsafe - Disarming", "RADIOFAILSAFE")
            return LAND_MODE
        if not rc_lost:
            self.radio_failsafe = False
        # auto_disarm_check: landed with the throttle at zero for DISARM_DELAY seconds.
        delay_s = min(max(self.p("DISARM_DELAY"), 0.0), 127.0)
        if delay_s > 0 and throttle_zero and self.land_complete:
            self._disarm_timer_s += dt
            if self._disarm_timer_s >= delay_s:
                return Disarm(None, "DISARMDELAY")
        else:
            self._disarm_timer_s = 0.0
        # crash_check: the thrust axis far from the stick target while not accelerating.
        crashing = (
            not self.land_complete
            and self.p("FS_CRASH_CHECK") != 0
            and accel_len < CRASH_CHECK_ACCEL_MAX_M_S2
        )
        if crashing:
            angle_max_rad = math.radians(self.p("ANGLE_MAX") / 100.0)
            target_roll = sticks.roll / 4500 * angle_max_rad
            # ArduPilot's pitch is nose-up positive (NED/FRD); about FLU's y nose-up is negative.
            target_pitch = -sticks.pitch / 4500 * angle_max_rad
            if target_euler is not None:  # the attitude controller's target: the guided one
                target_roll, target_pitch = target_euler[0], target_euler[1]
            error_deg = math.degrees(_tilt_between(quat, target_roll, target_pitch))
            crashing = error_deg > CRASH_CHECK_ANGLE_DEVIATION_DEG
        self._crash_timer_s = self._crash_timer_s + dt if crashing else 0.0
        if self._crash_timer_s >= CRASH_CHECK_TRIGGER_S:
            return Disarm("Crash: Disarming", "CRASH")
        return None


# ---- the failover script ----------------------------------------------------------------
SCRIPT_PWM_RANGE_US = (800, 2200)  # the script's PWM_MIN_US, PWM_MAX_US: else not a pulse width


@dataclass
class FailoverScript:
    """quadctl_failover.lua on the simulated ArduPilot. ``command`` for each of the
    companion's RC_CHANNELS_OVERRIDE / SET_ATTITUDE_TARGET as it arrives; ``update`` each
    step: what the Motor outputs carry (``pwm_us``), and whether it switches to LAND."""

    gcs_sysid: int
    pwm_us: tuple[int, ...] | None = None  # on the outputs until hold_until_s
    hold_until_s: float = -math.inf
    failed_over: bool = False
    _pending: tuple[int, ...] | None = None
    _newest_s: float | None = None  # a command since the last update
    _last_s: float | None = None  # the newest command while in control

    def command(self, sysid: int, compid: int, now_s: float, rc9_12: tuple[int, ...] | None
                ) -> None:  # fmt: skip
        if sysid != self.gcs_sysid or compid != COMPANION_COMPONENT:
            return
        lo, hi = SCRIPT_PWM_RANGE_US
        if rc9_12 is not None and all(lo <= v <= hi for v in rc9_12):
            self._pending = rc9_12
        self._newest_s = now_s

    def update(self, now_s: float, armed: bool, mode: int) -> str | None:
        """One run; returns the STATUSTEXT it sends when it lands the vehicle, else None."""
        newest, self._newest_s = self._newest_s, None
        said = None
        if not armed:
            self.failed_over, self._last_s, self._pending = False, None, None
            self.release()
        elif self.failed_over or mode != GUIDED_NOGPS_MODE:
            self._last_s, self._pending = None, None
            self.release()
        else:
            if newest is not None:
                self._last_s = newest
            if self._last_s is not None and now_s - self._last_s > SCRIPT_SILENT_S:
                silent_ms = round((now_s - self._last_s) * 1000)
                self.failed_over, self._last_s = True, None
                self.release()
                said = f"quadctl: companion silent {silent_ms} ms: LAND"
            elif self._pending is not None:
                self.pwm_us, self.hold_until_s = self._pending, now_s + SCRIPT_HOLD_S
                self._pending = None
        if self.pwm_us is not None and now_s > self.hold_until_s:
            self.pwm_us = None  # the override timed out: ArduPilot's output again
        return said

    def release(self) -> None:
        self.pwm_us = None
