"""PX4's rules for the simulated peer's PX4 personality (``quadctl sim --autopilot px4``).

Read from PX4's source (main, early 2026) and named after it; the peer keeps them with
PX4's default parameters, so that a companion that fails on a PX4 vehicle fails here:

* Modes (``px4_custom_mode.h``): HEARTBEAT custom_mode = main << 16 | sub << 24; main
  modes MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 (sub LOITER 3, LAND 6), ACRO 5, OFFBOARD 6,
  STABILIZED 7. Set by MAV_CMD_DO_SET_MODE(1, main, sub) or SET_MODE.
* OFFBOARD (``Commander``, ``offboard_control_mode`` checks): disarmed, PX4 1.15 grants
  any mode it has (recorded: OFFBOARD without a setpoint stream ACCEPTED, a main mode it
  lacks ACCEPTED and ignored); its arm checks then refuse. Armed, OFFBOARD is entered only
  while a setpoint stream runs (a setpoint in the last ``COM_OF_LOSS_T`` and at ≥ 2 Hz),
  else TEMPORARILY_REJECTED and the EVENT "Switching to mode 'Offboard' is currently not
  possible" (from PX4's event metadata; not recorded on the firmware).
  SET_ATTITUDE_TARGET is taken from any system id when addressed to PX4's own id or 0
  (``mavlink_receiver``), and is the stream's proof of life.
* Offboard loss: no setpoint for ``COM_OF_LOSS_T`` (default 1 s) in OFFBOARD → the
  failsafe action ``COM_OBL_RC_ACT`` (default 0): 0 Position, 1 Altitude, 2 Manual
  (Stabilized), 3 Return (not modelled: land), 4 Land, 5 Hold, 6 Terminate, 7 Disarm.
* RC loss (``SIM_RC_FAIL``) in OFFBOARD is ignored when ``COM_RCL_EXCEPT`` bit 2 is set,
  else ``NAV_RCL_ACT`` (default 2: Return, here Land).
* Arming (``HealthAndArmingChecks``): refused in a mode that needs what it lacks (OFFBOARD
  without the stream) or may not arm in (LAND), answered TEMPORARILY_REJECTED with one
  EVENT, "Arming denied: Resolve system health failures first", and no STATUSTEXT
  (recorded; ``mavlink.px4_events``); after arming, ``COM_DISARM_PRFLT`` (10 s) without taking off
  disarms; landed for ``COM_DISARM_LAND`` (2 s) disarms. A MAVLink disarm in the air is
  refused unless forced (21196).
* Outputs: PX4 drives motors 1..4 itself (no passthrough), on the outputs whose
  ``PWM_MAIN_FUNCn`` is Motor1..4 (101..104): disarmed ``DISARMED_US`` (900 µs, PX4's
  PWM_MAIN_DISn default: below any ESC's start), armed the mixer's (``sim.inner_loop``),
  thrust 0..1 mapped linearly onto ``OUTPUT_RANGE_US`` (``THR_MDL_FAC`` 0). Like
  px4_sitl (whose simulated outputs have no PWM driver), it has no PWM_MAIN_MIN/MAX/DIS
  parameters: the range is PX4's PWM default, a constant.
* Parameters as PX4 1.15 SITL answers them (recorded in ``tests/data/firmware/``): integer
  ones typed INT32 and sent bytewise in PARAM_VALUE's float
  (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); HEARTBEAT at 1 Hz whatever is asked.

The STATUSTEXTs the sim sends for PX4's failsafes are approximations of its wording.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from quadctl.autopilot.px4_facts import (
    ANGLE_P,
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    OFFBOARD,
    SUB_AUTO_LAND,
    SUB_AUTO_LOITER,
    custom_mode,
)
from quadctl.sim.autopilot_rules import Disarm, SetpointArrivals

MODE_NAMES = {
    custom_mode(MAIN_MANUAL): "Manual",
    custom_mode(MAIN_ALTCTL): "Altitude",
    custom_mode(MAIN_POSCTL): "Position",
    custom_mode(MAIN_AUTO, SUB_AUTO_LOITER): "Hold",
    custom_mode(MAIN_AUTO, SUB_AUTO_LAND): "Land",
    custom_mode(MAIN_ACRO): "Acro",
    custom_mode(MAIN_OFFBOARD): "Offboard",
    custom_mode(MAIN_STABILIZED): "Stabilized",
}
POSCTL = custom_mode(MAIN_POSCTL)
ALTCTL = custom_mode(MAIN_ALTCTL)
LAND = custom_mode(MAIN_AUTO, SUB_AUTO_LAND)
HOLD = custom_mode(MAIN_AUTO, SUB_AUTO_LOITER)
STABILIZED = custom_mode(MAIN_STABILIZED)
# PX4 1.15 SIH with no RC, ready: its heartbeat shows Hold (AUTO.LOITER), the nav state
# its no-manual-control failsafe gives the Position mode it starts in (recorded).
BOOT_MODE = HOLD
# The fastest PX4 SIH sends what the daemon streams, whatever interval is asked (ACK
# ACCEPTED): ATTITUDE per IMU sample (SIH's 250 Hz), LOCAL_POSITION_NED per EKF2 update
# (every second sample: EKF2_PREDICT_US 10 ms rounded to the IMU's 4 ms grid). Recorded
# 219-260 and 122-136 Hz (tests/data/firmware/px4.json, the tier's status: 227-238, 124).
PUBLISH_HZ = {"ATTITUDE": 250.0, "LOCAL_POSITION_NED": 125.0}
# Offboard in the events' navigation_mode_t (an EVENT argument; vehicle_status's nav_state
# for it is 14, the bit px4_events.concerns reads).
EVENT_MODE_OFFBOARD = 7
EVENT_CRITICAL = 2  # an EVENT's log level (events::Log::Critical)
OFFBOARD_MIN_RATE_HZ = 2.0

# COM_OBL_RC_ACT → (mode, or an action on the motors)
OBL_ACTIONS = {0: POSCTL, 1: ALTCTL, 2: STABILIZED, 3: LAND, 4: LAND, 5: HOLD}
OBL_TERMINATE, OBL_DISARM = 6, 7

DEFAULT_PARAMS: dict[str, float] = {
    "MAV_SYS_ID": 1.0,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 0.0,
    "COM_RCL_EXCEPT": 0.0,
    "NAV_RCL_ACT": 2.0,
    "COM_DISARM_PRFLT": 10.0,
    "COM_DISARM_LAND": 2.0,
    "THR_MDL_FAC": 0.0,
    "MC_ROLL_P": ANGLE_P[0],
    "MC_PITCH_P": ANGLE_P[1],
    "MC_YAW_P": 2.8,
    **{f"PWM_MAIN_FUNC{n}": float(100 + n if n <= 4 else 0) for n in range(1, 9)},
}
# PX4 1.15's MAV_PARAM_TYPE of the parameters above that are not REAL32 (PARAM_VALUE).
INT32_PARAMS = frozenset(
    {"MAV_SYS_ID", "COM_OBL_RC_ACT", "COM_RCL_EXCEPT", "NAV_RCL_ACT",
     *(f"PWM_MAIN_FUNC{n}" for n in range(1, 9))}
)  # fmt: skip
OUTPUT_RANGE_US = (1000.0, 2000.0)  # PX4's PWM_MAIN_MINn/MAXn defaults, where they exist
DISARMED_US = 900  # PWM_MAIN_DISn's default


@dataclass
class Px4Rules:
    """PX4's commander and land detector as this sim models them (what ``ArduCopterRules`` is
    for ArduCopter): the setpoint stream OFFBOARD needs and its loss, the land detector and
    the auto-disarm, the arming checks that depend on the mode, its own mixer's outputs."""

    params: dict[str, float]
    offboard: SetpointArrivals = field(default_factory=SetpointArrivals)
    landed: bool = True  # its land detector's verdict
    land_timer_s: float = 0.0  # landed this long
    armed_s: float = 0.0  # when it armed (monotonic s)
    took_off: bool = False  # since the arm
    # What its mixer puts on Motor1..4 (µs) while its attitude loop flies; None: it does not.
    mixer_pwm_us: tuple[float, ...] | None = None

    def on_armed(self, now_s: float) -> None:
        self.armed_s, self.took_off, self.landed = now_s, False, True

    def streaming(self, now_s: float) -> bool:
        """OFFBOARD may start: setpoints within COM_OF_LOSS_T, at 2 Hz at least."""
        return self.offboard.streaming(now_s, self.params["COM_OF_LOSS_T"], OFFBOARD_MIN_RATE_HZ)

    def update(
        self, dt: float, now_s: float, armed: bool, mode: int, throttle: float,
        climb_m_s: float, on_ground: bool,
    ) -> tuple[Disarm | int | None, str | None]:  # fmt: skip
        """One step of offboard loss, land detector, auto-disarm: (a disarm, a mode to
        enter, or None; what PX4 says of it, or None)."""
        if not armed:
            self.landed, self.land_timer_s = True, 0.0
            return None, None
        p = self.params
        if mode == OFFBOARD and self.offboard.lost(now_s, p["COM_OF_LOSS_T"]):
            action = int(p["COM_OBL_RC_ACT"])
            said = "Failsafe activated: no offboard signal"
            if action in (OBL_DISARM, OBL_TERMINATE):
                return Disarm("Failsafe: disarming", "OFFBOARD_LOSS"), said
            return OBL_ACTIONS.get(action, LAND), said
        # mc_land_detector, reduced: on the ground (or still) with low thrust.
        low = throttle < 0.15 and abs(climb_m_s) < 0.5
        if self.landed:
            if throttle > 0.3 and not on_ground:
                self.landed = False
        elif low and on_ground:
            self.landed = True
        if self.landed:
            self.land_timer_s += dt
            flown = now_s - self.armed_s
            limit = p["COM_DISARM_LAND"] if self.took_off else p["COM_DISARM_PRFLT"]
            if limit > 0 and (self.land_timer_s >= limit if self.took_off else flown >= limit):
                method = "LAND_DETECTOR" if self.took_off else "PREFLIGHT_TIMEOUT"
                return Disarm(None, method), None
        else:
            self.took_off = True
            self.land_timer_s = 0.0
        return None, None

    def mode_arming_failures(self, mode: int, now_s: float) -> list[str]:
        """The arming checks that depend on the mode (PX4 1.15's words)."""
        failures = []
        if mode == OFFBOARD and not self.streaming(now_s):
            failures.append("No offboard signal")
        if mode == LAND:
            failures.append("Mode not suitable for arming")
        return failures
