"""ArduCopter's rules as the simulated peer keeps them (quadctl.sim.ardupilot), in process.

Each test names the ArduPilot source it pins; the setups are the rows of the table in
the issue "Fly a real ArduPilot as documented", as a real ArduCopter 4.7 SITL answered them.
"""

from __future__ import annotations

import math

import pytest

from quadctl.autopilot.parm import ParmError, load_parm, parse_parm
from quadctl.core.frames import quat_from_euler
from quadctl.sim.ardupilot import (
    DEFAULT_PARAMS,
    RECEIVER_PARAMS,
    ArduCopterRules,
    Disarm,
    angle_in,
    pilot_throttle,
    throttle_in,
)
from tests.conftest import AUTOPILOT_PARAMS

LEVEL = quat_from_euler((0.0, 0.0, 0.0))
STILL = (0.0, 0.0, 0.0)
STABILIZE = 0
DT = 0.0025  # ArduCopter's 400 Hz main loop


def rules(**params: float) -> ArduCopterRules:
    return ArduCopterRules({**DEFAULT_PARAMS, **RECEIVER_PARAMS, **params})


def shipped() -> dict[str, float]:
    return load_parm(AUTOPILOT_PARAMS)


def override(r: ArduCopterRules, values: dict[int, int]) -> None:
    for ch, us in values.items():
        r.overrides[ch] = (us, 0.0)
    r.had_override = True


def run(r: ArduCopterRules, seconds: float, armed: bool = True) -> Disarm | int | None:
    """Step the detectors for ``seconds`` at rest on the ground; the first verdict or None."""
    for _ in range(round(seconds / DT)):
        verdict = r.update(DT, armed, STABILIZE, STILL, LEVEL)
        if verdict is not None:
            return verdict
    return None


def test_stick_inputs_follow_rc_channel_dead_zones() -> None:
    """RC_Channel::pwm_to_angle_dz / pwm_to_range_dz over 1100..1900 µs, dead zones 20/30 µs."""
    assert angle_in(1500) == angle_in(1519) == angle_in(1481) == 0
    assert angle_in(1900) == 4500 and angle_in(2000) == 4500  # clamped to RCn_MAX
    assert angle_in(1100) == -4500 and angle_in(1000) == -4500
    assert angle_in(1710) == round(4500 * (1710 - 1520) / 380)
    assert throttle_in(1000) == throttle_in(1130) == 0
    assert throttle_in(1900) == 1000
    assert throttle_in(1515) == round(1000 * 385 / 770)
    # Mode::get_pilot_desired_throttle: mid stick is MOT_THST_HOVER, its ends 0 and 1.
    assert pilot_throttle(500, 0.35) == pytest.approx(0.35, abs=1e-12)
    assert pilot_throttle(0, 0.35) == 0 and pilot_throttle(1000, 0.35) == pytest.approx(1.0)


def test_defaults_put_the_motors_on_outputs_1_to_4_and_overrides_of_rc9_reach_nothing() -> None:
    r = rules()
    override(r, {9: 1700, 10: 1700, 11: 1700, 12: 1700})
    out = r.servo_outputs(armed=False)
    assert out[:4] == [1000] * 4  # Motor1..4: MOT_PWM_MIN while disarmed
    assert r.servo_outputs(armed=True)[:4] == [1100] * 4  # MOT_SPIN_ARM at ground idle


def test_readme_setup_rcin1_to_4_is_refused_for_want_of_motor_outputs() -> None:
    """Row 1: SERVO1..4_FUNCTION = 51..54 — "PreArm: Motors: no SERVOx_FUNCTION set to Motor1"."""
    r = rules(**{f"SERVO{n}_FUNCTION": 50.0 + n for n in range(1, 5)})
    override(r, {1: 1000, 2: 1000, 3: 1000, 4: 1000})
    assert r.prearm_failures() == ["PreArm: Motors: no SERVOx_FUNCTION set to Motor1"]
    assert r.servo_outputs(armed=False)[:4] == [1000] * 4  # passthrough of the overrides


def test_overridden_sticks_fail_the_neutral_checks() -> None:
    """Row 2: + Motor1..4 on outputs 5..8; RC 1..4 held at 1000 µs by quadctl — ArduPilot
    reports roll, pitch and yaw (AP_Arming::rc_arm_checks); throttle at 1000 is zero."""
    r = rules(**{f"SERVO{n}_FUNCTION": 50.0 + n for n in range(1, 5)},
              **{f"SERVO{n}_FUNCTION": 28.0 + n for n in range(5, 9)})  # fmt: skip
    override(r, {1: 1000, 2: 1000, 3: 1000, 4: 1000})
    assert r.prearm_failures() == []
    assert r.arm_failures(STABILIZE, 0.0) == [
        "Arm: Roll (RC1) is not neutral",
        "Arm: Pitch (RC2) is not neutral",
        "Arm: Yaw (RC4) is not neutral",
    ]
    override(r, {3: 1300})  # a raised throttle in STABILIZE (manual throttle)
    assert r.arm_failures(STABILIZE, 0.0) == ["Arm: Throttle too high"]


def test_shipped_parameters_arm_with_the_receiver_at_rest() -> None:
    r = rules(**shipped())
    override(r, {9: 1000, 10: 1000, 11: 1000, 12: 1000})
    assert r.prearm_failures() == [] and r.arm_failures(STABILIZE, 0.0) == []
    assert r.arm_failures(9, 0.0) == ["Arm: LAND mode not armable"]
    assert r.arm_failures(STABILIZE, math.radians(31)) == ["Arm: Leaning"]  # ANGLE_MAX 30°


def test_no_receiver_and_no_override_is_rc_not_found() -> None:
    """AP_Arming_Copter::rc_throttle_failsafe_checks with FS_THR_ENABLE at its default 1."""
    r = rules(**shipped(), SIM_RC_CHANCOUNT=0.0)
    assert r.prearm_failures() == ["PreArm: RC not found"]
    override(r, {9: 1000})
    assert r.prearm_failures() == ["PreArm: Throttle below failsafe"]  # RC3 has no signal


def test_disarm_delay_disarms_in_the_air_with_the_throttle_input_at_rest() -> None:
    """Row 3: motors.cpp auto_disarm_check. The land detector never leaves "landed" while
    ArduPilot's throttle input is at zero, so it disarms DISARM_DELAY s after arming — the
    vehicle's height does not enter (timed within one 400 Hz step)."""
    r = rules(**{**shipped(), "DISARM_DELAY": 10.0})
    r.on_armed()
    t = 0.0
    while (verdict := r.update(DT, True, STABILIZE, (0.3, 0.0, 0.5), LEVEL)) is None:
        t += DT
        assert t < 11.0
    assert verdict == Disarm(None, "DISARMDELAY")
    assert t == pytest.approx(10.0, abs=2 * DT)
    assert r.land_complete  # what ArduPilot believed all along


def test_disarm_delay_zero_never_disarms() -> None:
    """Row 4: DISARM_DELAY 0."""
    r = rules(**shipped(), DISARM_DELAY=0.0)
    r.on_armed()
    assert run(r, 30.0) is None


def test_gcs_disarm_is_accepted_while_the_land_detector_says_landed() -> None:
    """AP_Arming_Copter::disarm: a MAVLink disarm needs land_complete — which with the
    throttle input at rest ArduPilot believes through the whole flight (in STABILIZE: the
    stick's throttle; ArduCopter's defaults, which take overrides as the sticks)."""
    r = rules()
    r.on_armed()
    run(r, 1.0)
    assert r.gcs_disarm_allowed()
    override(r, {3: 1700})  # a pilot's throttle stick above hover: flying in ArduPilot's eyes
    run(r, 0.1)
    assert not r.land_complete and not r.gcs_disarm_allowed()


def test_crash_check_runs_only_while_the_land_detector_says_flying() -> None:
    """crash_check.cpp: lean 40° from a level stick target, not accelerating, for 2 s; skipped
    while landed, which with the throttle input at rest is the whole flight."""
    tilted = quat_from_euler((math.radians(40), 0.0, 0.0))
    r = rules(FS_CRASH_CHECK=1.0)
    r.on_armed()
    for _ in range(round(3.0 / DT)):  # throttle at rest: landed, skipped
        assert r.update(DT, True, STABILIZE, STILL, tilted) is None
    override(r, {3: 1700})  # a pilot's throttle stick held up: flying in ArduPilot's eyes
    t = 0.0
    while (verdict := r.update(DT, True, STABILIZE, STILL, tilted)) is None:
        t += DT
        assert t < 2.5
    assert verdict == Disarm("Crash: Disarming", "CRASH")
    assert t == pytest.approx(2.0, abs=2 * DT)
    r = rules(FS_CRASH_CHECK=0.0)
    r.on_armed()
    override(r, {3: 1700})
    for _ in range(round(3.0 / DT)):
        assert r.update(DT, True, STABILIZE, STILL, tilted) is None


def test_land_detector_lands_again_a_second_after_the_throttle_returns_to_rest() -> None:
    """land_detector.cpp: throttle at its lower limit, still and slow for 1 s."""
    r = rules()
    r.on_armed()
    override(r, {3: 1700})
    r.update(DT, True, STABILIZE, STILL, LEVEL)
    assert not r.land_complete
    override(r, {3: 1000})
    t = 0.0
    while not r.land_complete:
        r.update(DT, True, STABILIZE, STILL, LEVEL)
        t += DT
        assert t < 1.5
    assert t == pytest.approx(1.0, abs=2 * DT)


def test_receiver_loss_disarms_a_vehicle_armed_with_the_throttle_at_zero() -> None:
    """events.cpp failsafe_radio_on_event: should_disarm_on_failsafe in STABILIZE."""
    r = rules(**shipped())
    r.on_armed()
    r.params["SIM_RC_FAIL"] = 1.0
    assert r.update(DT, True, STABILIZE, STILL, LEVEL) == Disarm(
        "Radio Failsafe - Disarming", "RADIOFAILSAFE"
    )


def test_passthrough_only_from_rcin1_to_16_and_expiry_falls_back_to_the_receiver() -> None:
    """SRV_Channel::output_ch: RCINn (the ESCs of the set-up before the failover script) and
    RCPassThru copy their input, armed or not; an override expires to the receiver."""
    rcin = {f"SERVO{n}_FUNCTION": float(58 + n) for n in range(1, 5)}  # RCIN9..12
    r = rules(**rcin, SERVO9_FUNCTION=1.0, RC_OVERRIDE_TIME=1.0)  # RCPassThru on output 9
    override(r, {9: 1400, 10: 1410, 11: 1420, 12: 1430, 17: 1500})
    out = r.servo_outputs(armed=False)
    assert out[:4] == [1400, 1410, 1420, 1430]
    assert out[8] == 1400  # output 9 copies input 9
    r.overrides = {ch: (us, 0.0) for ch, (us, _) in r.overrides.items()}
    assert r.expire_overrides(now=0.5) == []  # RC_OVERRIDE_TIME 1
    assert sorted(r.expire_overrides(now=1.5)) == [9, 10, 11, 12, 17]
    assert r.servo_outputs(armed=False)[:4] == [0] * 4  # RC 9..12: no receiver signal


def test_parm_files_read_as_mavproxy_and_mission_planner_write_them() -> None:
    assert parse_parm("A_B 1\n# note\nC,2.5  # why\n\n", "x.parm") == {"A_B": 1.0, "C": 2.5}
    with pytest.raises(ParmError, match=r"x\.parm:2: expected NAME VALUE, got 'DISARM_DELAY'"):
        parse_parm("A 1\nDISARM_DELAY\n", "x.parm")
    with pytest.raises(ParmError, match=r"x\.parm:1: A: not a number: 'ten'"):
        parse_parm("A ten\n", "x.parm")
    with pytest.raises(ParmError, match=r"x\.parm:1: A: must be finite, got 'nan'"):
        parse_parm("A nan\n", "x.parm")
