"""ArduPilot's numbers, as ArduCopter's source defines them: one place for each, read by
the output profiles, the audit, the motor test and the simulated ArduCopter (``sim``) alike.
"""

from __future__ import annotations

# SERVOn_FUNCTION (libraries/SRV_Channel/SRV_Channel.h)
RC_PASSTHRU = 1  # output n copies RC input n
MOTOR1 = 33  # Motor1..4 = 33..36 on a quad
RCIN1 = 51  # RCINn = 50 + n, n = 1..16
RC_CHANNELS = 16  # RCIN1..16: what SERVOn_FUNCTION 51..66 can pass through
SERVO_OUTPUTS = 16
QUAD_MOTORS = 4
FRAME_CLASS_QUAD = 1
FRAME_TYPES = {0: "plus", 1: "x"}  # FRAME_TYPE → quadctl's vehicle.frame
# RC_OPTIONS bits (libraries/RC_Channel/RC_Channel.h)
RC_OPTION_IGNORE_OVERRIDES = 1 << 1
RC_OPTION_ARMING_CHECK_THROTTLE = 1 << 5
GUIDED_THRUST_AS_THRUST = 1 << 3  # GUID_OPTIONS: SetAttitudeTarget_ThrustAsThrust
# ArduPilot 4.7 renamed the GCS system id; older firmware has the old name.
GCS_SYSID_NAMES = ("MAV_GCS_SYSID", "SYSID_MYGCS")

# ArduCopter/mode.h Mode::Number, for what a pilot reads in the log and the status.
MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE",
}  # fmt: skip
STABILIZE = 0
LAND = 9
GUIDED_NOGPS = 20

# MOT_SPIN_MIN / MOT_SPIN_MAX defaults (AP_MotorsMulticopter): thrust 0..1 maps onto them.
SPIN = (0.15, 0.95)
# ArduCopter keeps its motors at MOT_SPIN_ARM for ARMING_DELAY_SEC (2 s, ArduCopter/config.h;
# Copter::motors_output holds the interlock off), then spools up over MOT_SPOOL_TIME
# (0.5 s default) before a guided thrust reaches them (ModeGuided::angle_control_run). Seen
# on ArduCopter SITL: a take-off sent 0.7 s after the arm got no thrust for 1.7 s, the
# position loop wound U1 up to 125 N on a 3 kg vehicle and it leapt off the ground.
ARMING_DELAY_S = 2.0
SPOOL_TIME_S = 0.5
MOTOR_START_S = ARMING_DELAY_S + SPOOL_TIME_S
