"""The failover script: the shipped Lua file and what quadctl (its audit, the simulated
ArduPilot) assumes of it are one set of numbers, and the sim's model of it keeps its rules.

The script itself runs on the real firmware in tests/sitl (the daemon killed, frozen and cut
off mid-circle); here its model is pinned in process, step by step."""

from __future__ import annotations

import re

import pytest

from quadctl.autopilot import failover
from quadctl.autopilot.ardupilot_facts import GUIDED_NOGPS as GUIDED_NOGPS_MODE
from quadctl.autopilot.ardupilot_facts import LAND as LAND_MODE
from quadctl.sim.ardupilot import SCRIPT_PWM_RANGE_US, FailoverScript

LUA = failover.SCRIPT_PATH.read_text()
STABILIZE = 0


def lua_constant(name: str) -> int:
    match = re.search(rf"^local {name} = (\d+)", LUA, re.M)
    assert match is not None, name
    return int(match.group(1))


def test_the_lua_file_and_quadctl_agree_on_every_number() -> None:
    assert lua_constant("VERSION") == failover.SCRIPT_VERSION
    assert lua_constant("HOLD_MS") == round(failover.SCRIPT_HOLD_S * 1000)
    assert lua_constant("SILENT_MS") == round(failover.SCRIPT_SILENT_S * 1000)
    assert lua_constant("COMPANION_COMPONENT") == failover.COMPANION_COMPONENT
    assert lua_constant("FIRST_CHANNEL") == failover.SCRIPT_FIRST_CHANNEL
    assert f'"{failover.REPORT_NAME}"' in LUA
    match = re.search(r"^local PWM_MIN_US, PWM_MAX_US = (\d+), (\d+)", LUA, re.M)
    assert match is not None
    assert (int(match.group(1)), int(match.group(2))) == SCRIPT_PWM_RANGE_US
    # It must run at least as often as quadctl's 250 Hz loop sends.
    assert lua_constant("PERIOD_MS") <= 4


def flying(script: FailoverScript, t: float, until: float, pwm: tuple[int, ...] | None,
           mode: int = GUIDED_NOGPS_MODE, dt: float = 0.004) -> list[str]:  # fmt: skip
    """The companion commanding every ``dt`` (``pwm`` None: silent) until ``until``."""
    said = []
    while t < until - 1e-9:
        if pwm is not None:
            script.command(255, 191, t, pwm)
        for k in range(4):  # the script runs every millisecond
            if (text := script.update(t + k * 0.001, True, mode)) is not None:
                said.append(text)
        t += dt
    return said


def test_in_control_the_pulse_widths_reach_the_motors_and_hold_0_1_s() -> None:
    s = FailoverScript(gcs_sysid=255)
    assert flying(s, 0.0, 1.0, (1400, 1410, 1420, 1430)) == []
    assert s.pwm_us == (1400, 1410, 1420, 1430)
    s.update(1.05, True, GUIDED_NOGPS_MODE)
    assert s.pwm_us is not None  # within HOLD_MS of the last one
    s.update(1.11, True, GUIDED_NOGPS_MODE)
    assert s.pwm_us is None  # ArduPilot's own mixer again


def test_silence_of_0_3_s_in_control_lands_once_and_ignores_the_companion_after() -> None:
    s = FailoverScript(gcs_sysid=255)
    flying(s, 0.0, 1.0, (1500,) * 4)
    said = flying(s, 1.0, 1.5, None)
    assert len(said) == 1 and said[0].startswith("quadctl: companion silent")
    assert said[0].endswith("ms: LAND") and s.failed_over
    silent_ms = int(said[0].split()[3])
    assert 300 < silent_ms <= 305  # first run past SILENT_MS
    # The companion wakes up (SIGCONT): nothing of it reaches the motors, no second LAND.
    assert flying(s, 1.5, 2.5, (1600,) * 4) == [] and s.pwm_us is None
    s.update(3.0, False, LAND_MODE)  # ArduPilot landed and disarmed
    assert not s.failed_over
    assert flying(s, 3.0, 3.2, (1100,) * 4) == [] and s.pwm_us == (1100,) * 4


@pytest.mark.parametrize("mode", [LAND_MODE, STABILIZE])
def test_any_other_mode_gives_the_motors_to_arducopter_at_once(mode: int) -> None:
    s = FailoverScript(gcs_sysid=255)
    flying(s, 0.0, 1.0, (1500,) * 4)
    assert flying(s, 1.0, 1.5, (1500,) * 4, mode=mode) == []
    assert s.pwm_us is None and not s.failed_over  # a pilot's switch is no failover


def test_only_the_companions_component_and_real_pulse_widths_count() -> None:
    s = FailoverScript(gcs_sysid=255)
    s.command(255, 190, 0.0, (1500,) * 4)  # a ground station with the same system id
    s.command(254, 191, 0.0, (1500,) * 4)
    s.update(0.001, True, GUIDED_NOGPS_MODE)
    assert s.pwm_us is None
    s.command(255, 191, 0.002, (65535,) * 4)  # "leave alone": not a pulse width
    s.update(0.003, True, GUIDED_NOGPS_MODE)
    assert s.pwm_us is None
    # disarmed: never on the motors, and no failover however long it is silent
    s.command(255, 191, 0.004, (1500,) * 4)
    assert s.update(0.005, False, GUIDED_NOGPS_MODE) is None and s.pwm_us is None
    assert s.update(5.0, False, GUIDED_NOGPS_MODE) is None
