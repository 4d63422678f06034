"""PX4's numbers, as its source defines them: one place for each, read by the output
profiles, the audit, the motor test and the simulated PX4 (``sim``) alike."""

from __future__ import annotations

# px4_custom_mode.h: a HEARTBEAT's custom_mode is main mode << 16 | sub mode << 24.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1, 2, 3, 4, 5, 6, 7,
)  # fmt: skip
SUB_AUTO_LOITER, SUB_AUTO_LAND = 3, 6
MAIN_MODES = {MAIN_MANUAL: "Manual", MAIN_ALTCTL: "Altitude", MAIN_POSCTL: "Position",
              MAIN_AUTO: "Auto", MAIN_ACRO: "Acro", MAIN_OFFBOARD: "Offboard",
              MAIN_STABILIZED: "Stabilized"}  # fmt: skip
AUTO_MODES = {1: "Ready", 2: "Takeoff", SUB_AUTO_LOITER: "Hold", 4: "Mission", 5: "Return",
              SUB_AUTO_LAND: "Land", 8: "Follow", 9: "Precision land"}  # fmt: skip


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


OFFBOARD = custom_mode(MAIN_OFFBOARD)

# PX4 maps thrust 0..1 onto the whole output range.
SPIN = (0.0, 1.0)
# MC_ROLL_P / MC_PITCH_P defaults: with an attitude it drops the roll/pitch rate
# feed-forward, so the attitude is sent ahead by Θ̇_r / P (core.attitude_target).
ANGLE_P = (6.5, 6.5)
RCL_EXCEPT_OFFBOARD = 1 << 2  # COM_RCL_EXCEPT bit 2
OF_LOSS_T_DEFAULT_S = 1.0  # COM_OF_LOSS_T
# PX4 ≥ 1.13 assigns outputs by function: PWM_MAIN_FUNCn = 101..108 is Motor1..8
# (src/lib/mixer_module/output_functions.yaml).
MOTOR1_FUNCTION = 101
MAIN_OUTPUTS = 8
ACTUATOR_TEST_MAX_S = 3.0  # its commander caps an actuator test's timeout here
