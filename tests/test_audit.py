"""The audit: the autopilot's parameters against what the passthrough profile needs."""

from __future__ import annotations

import dataclasses

import pytest

from quadctl.autopilot.audit import (
    ADVICE_PARAMS,
    GCS_SYSID_NAMES,
    Finding,
    audit,
    first_problem,
    full_audit,
    receiver_findings,
    required_params,
)
from quadctl.autopilot.parm import load_parm
from quadctl.core.params import Config
from quadctl.sim.ardupilot import DEFAULT_PARAMS
from tests.conftest import AUTOPILOT_PARAMS


def vehicle(config: Config, **changes: float | None) -> dict[str, float | None]:
    """What an ArduCopter with its defaults and the shipped .parm answers, changed."""
    params: dict[str, float | None] = {**DEFAULT_PARAMS, **load_parm(AUTOPILOT_PARAMS)}
    params.update(changes)
    names = [*required_params(config), *GCS_SYSID_NAMES, *ADVICE_PARAMS]
    return {n: params.get(n) for n in names}


def problems(config: Config, **changes: float | None) -> list[Finding]:
    return [f for f in audit(config, vehicle(config, **changes)) if f.required]


def test_the_shipped_parameter_file_satisfies_the_shipped_config(config: Config) -> None:
    """One source of truth: what the .parm sets is what the audit asks for. What is left
    is advice about the board (SITL's, like the firmware's, has no safety switch: 0)."""
    assert [f.param for f in audit(config, vehicle(config))] == ["BRD_SAFETY_DEFLT"]
    assert audit(config, vehicle(config, BRD_SAFETY_DEFLT=1.0)) == []


def test_arducopter_defaults_fail_on_passthrough_and_disarm_delay(config: Config) -> None:
    findings = audit(config, {n: DEFAULT_PARAMS.get(n) for n in vehicle(config)})
    assert [f.param for f in findings if f.required] == [
        "SERVO1_FUNCTION", "SERVO2_FUNCTION", "SERVO3_FUNCTION", "SERVO4_FUNCTION", "DISARM_DELAY",
    ]  # fmt: skip
    assert [f.fix for f in findings][:1] == [
        "SERVO1_FUNCTION 59  (on the output wired to motor 1's ESC)"
    ]
    assert [f.param for f in findings if not f.required] == ["FS_CRASH_CHECK", "BRD_SAFETY_DEFLT"]


@pytest.mark.parametrize(
    ("changes", "param", "fix"),
    [
        ({"DISARM_DELAY": 10.0}, "DISARM_DELAY", "DISARM_DELAY 0"),
        ({"MAV_GCS_SYSID": 254.0}, "MAV_GCS_SYSID", "MAV_GCS_SYSID 255"),
        ({"RC_OVERRIDE_TIME": 0.0}, "RC_OVERRIDE_TIME", "RC_OVERRIDE_TIME 1"),
        ({"RC_OVERRIDE_TIME": -1.0}, "RC_OVERRIDE_TIME", "RC_OVERRIDE_TIME 1"),
        ({"RC_OVERRIDE_TIME": 10.0}, "RC_OVERRIDE_TIME", "RC_OVERRIDE_TIME 1"),
        ({"RC_OPTIONS": 34.0}, "RC_OPTIONS", "RC_OPTIONS 32"),
        ({"FLTMODE_CH": 9.0}, "FLTMODE_CH", "FLTMODE_CH 5"),
        ({"RC11_OPTION": 153.0}, "RC11_OPTION", "RC11_OPTION 0"),
        ({"RCMAP_YAW": 12.0}, "RCMAP_YAW", None),
        ({"FRAME_CLASS": 2.0}, "FRAME_CLASS", "FRAME_CLASS 1"),
        ({"SERVO6_FUNCTION": 0.0}, "SERVO6_FUNCTION", "SERVO6_FUNCTION 34  (an output with nothing plugged in)"),
        ({"SERVO3_FUNCTION": 33.0}, "SERVO3_FUNCTION", "SERVO3_FUNCTION 61  (on the output wired to motor 3's ESC)"),
        ({"DISARM_DELAY": None}, "DISARM_DELAY", "DISARM_DELAY 0"),
    ],
)  # fmt: skip
def test_each_mismatch_names_parameter_value_and_fix(
    config: Config, changes: dict[str, float | None], param: str, fix: str | None
) -> None:
    found = problems(config, **changes)
    assert [f.param for f in found] == [param], found
    if fix is not None:
        assert found[0].fix == fix
    assert found[0].found == changes.get(param, found[0].found)


def test_firmware_before_4_7_is_read_by_the_old_gcs_sysid_name(config: Config) -> None:
    assert problems(config, MAV_GCS_SYSID=None, SYSID_MYGCS=255.0) == []
    (f,) = problems(config, MAV_GCS_SYSID=None, SYSID_MYGCS=1.0)
    assert (f.param, f.found, f.fix) == ("SYSID_MYGCS", 1.0, "SYSID_MYGCS 255")
    (f,) = problems(config, MAV_GCS_SYSID=None, SYSID_MYGCS=None)
    assert (f.param, f.found) == ("MAV_GCS_SYSID", None)
    assert "absent" in f.text()


def test_channels_beyond_rcin16_cannot_be_passed_through(config: Config) -> None:
    motors = tuple(
        dataclasses.replace(m, output_channel=ch)
        for m, ch in zip(config.vehicle.motors, (9, 10, 11, 17), strict=True)
    )
    cfg = dataclasses.replace(config, vehicle=dataclasses.replace(config.vehicle, motors=motors))
    found = problems(cfg)
    assert [f.param for f in found] == ["vehicle.output_channels"]
    assert "passthrough (RCIN1..16) reaches only RC 1..16" in found[0].why


def test_advice_does_not_stop_arming(config: Config) -> None:
    findings = audit(config, vehicle(config, FS_CRASH_CHECK=1.0, BRD_SAFETY_DEFLT=0.0))
    assert {f.param for f in findings} == {"FS_CRASH_CHECK", "BRD_SAFETY_DEFLT"}
    assert first_problem(findings) is None


def test_no_profile_no_audit(config: Config) -> None:
    link = dataclasses.replace(config.daemon.link, profile="none")
    cfg = dataclasses.replace(config, daemon=dataclasses.replace(config.daemon, link=link))
    assert required_params(cfg) == [] and audit(cfg, {}) == []


def test_receiver_on_the_motor_channels_must_be_silent_or_a_stop(config: Config) -> None:
    quiet = {ch: 0 for ch in range(1, 19)} | {1: 1500, 2: 1500, 3: 1000, 4: 1500}
    assert receiver_findings(config, quiet) == []
    assert receiver_findings(config, quiet | {9: 1000, 10: 990}) == []  # a stop is fine
    (f,) = receiver_findings(config, quiet | {11: 1500})
    assert (f.param, f.found, f.required) == ("RC11 input", 1500.0, True)
    assert "motor 3's ESC gets the receiver's RC 11: 1500 us would spin it" in f.why
    (unread,) = receiver_findings(config, None)
    assert unread.param == "RC_CHANNELS" and not unread.required
    both = full_audit(config, vehicle(config, FS_CRASH_CHECK=1.0), quiet | {12: 1600})
    assert [g.param for g in both] == ["RC12 input", "FS_CRASH_CHECK", "BRD_SAFETY_DEFLT"]
