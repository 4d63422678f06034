"""The audit: the autopilot's parameters (and its failover script) against what the
passthrough profile needs."""

from __future__ import annotations

import dataclasses
import re

import pytest

from quadctl.autopilot.ardupilot_facts import GCS_SYSID_NAMES
from quadctl.autopilot.audit import (
    ADVICE_PARAMS,
    LINK_FINDING,
    Finding,
    audit,
    first_problem,
    required_params,
)
from quadctl.autopilot.failover import SCRIPT_PATH, SCRIPT_VERSION
from quadctl.autopilot.parm import load_parm
from quadctl.config import frame_preset
from quadctl.core.params import MotorSpec
from quadctl.settings import Config
from quadctl.sim.ardupilot import DEFAULT_PARAMS
from tests.conftest import AUTOPILOT_PARAMS

RUNNING = float(SCRIPT_VERSION)  # what the failover script reports when it runs


def vehicle(config: Config, **changes: float | None) -> dict[str, float | None]:
    """What an ArduCopter with its defaults and the shipped .parm answers, changed."""
    params: dict[str, float | None] = {**DEFAULT_PARAMS, **load_parm(AUTOPILOT_PARAMS)}
    params.update(changes)
    names = [*required_params(config), *GCS_SYSID_NAMES, *ADVICE_PARAMS]
    return {n: params.get(n) for n in names}


def problems(config: Config, script: float | None = RUNNING, **changes: float | None
             ) -> list[Finding]:  # fmt: skip
    return [f for f in audit(config, vehicle(config, **changes), script) if f.required]


def x_frame(config: Config) -> Config:
    """The config's vehicle as a stock Quad-X, motor k on RC 8 + k (ArduPilot's Motor k)."""
    motors = tuple(
        MotorSpec(x, y, spin, 8 + k)
        for k, (x, y, spin) in enumerate(frame_preset("x", config.vehicle.arm_length_m), 1)
    )
    v = dataclasses.replace(config.vehicle, frame="x", motors=motors)
    return dataclasses.replace(config, vehicle=v)


def test_the_script_reports_the_version_the_audit_asks_for() -> None:
    """One source of truth for the version: the shipped Lua file's VERSION."""
    match = re.search(r"^local VERSION = (\d+)$", SCRIPT_PATH.read_text(), re.M)
    assert match is not None and int(match.group(1)) == SCRIPT_VERSION


def test_the_shipped_parameter_file_satisfies_a_quad_x_config(config: Config) -> None:
    """What the .parm sets is what the audit asks for. What is left is advice about the
    board (SITL's, like the firmware's, has no safety switch: 0)."""
    cfg = x_frame(config)
    assert [f.param for f in audit(cfg, vehicle(cfg), RUNNING)] == ["BRD_SAFETY_DEFLT"]
    assert audit(cfg, vehicle(cfg, BRD_SAFETY_DEFLT=1.0), RUNNING) == []


def test_arducopter_defaults_name_scripting_the_ignored_overrides_and_the_guided_reading(
    config: Config,
) -> None:
    findings = audit(config, {n: DEFAULT_PARAMS.get(n) for n in vehicle(config)}, None)
    assert [f.param for f in findings if f.required] == [
        "SCR_ENABLE", "GUID_OPTIONS", "ATC_ANGLE_BOOST", "ATC_INPUT_TC", "MOT_THST_EXPO",
        "RC_OPTIONS",
    ]  # fmt: skip
    assert findings[0].fix.startswith("SCR_ENABLE 1, copy quadctl_failover.lua")


@pytest.mark.parametrize(
    ("changes", "param", "fix"),
    [
        ({"MAV_GCS_SYSID": 254.0}, "MAV_GCS_SYSID", "MAV_GCS_SYSID 255"),
        ({"RC_OPTIONS": 32.0}, "RC_OPTIONS", "RC_OPTIONS 34"),
        ({"RC_OPTIONS": None}, "RC_OPTIONS", "RC_OPTIONS 2"),
        ({"RC_SPEED": 50.0}, "RC_SPEED", "RC_SPEED 490"),
        ({"FRAME_CLASS": 2.0}, "FRAME_CLASS", "FRAME_CLASS 1"),
        ({"GUID_OPTIONS": 0.0}, "GUID_OPTIONS", "GUID_OPTIONS 8"),
        ({"SERVO4_FUNCTION": 0.0}, "SERVO4_FUNCTION", "SERVO4_FUNCTION 36  (on the output wired to motor 4's ESC)"),
        ({"SERVO9_FUNCTION": 59.0}, "SERVO9_FUNCTION", "SERVO9_FUNCTION 0"),
        ({"SERVO2_FUNCTION": 1.0}, "SERVO2_FUNCTION", None),
    ],
)  # fmt: skip
def test_each_mismatch_names_parameter_value_and_fix(
    config: Config, changes: dict[str, float | None], param: str, fix: str | None
) -> None:
    found = problems(x_frame(config), **changes)
    assert param in [f.param for f in found], found
    f = next(f for f in found if f.param == param)
    if fix is not None:
        assert f.fix == fix
    assert f.found == changes.get(param, f.found)


def test_the_old_rcin_passthrough_setup_is_refused_for_its_50_hz_and_its_blindness(
    config: Config,
) -> None:
    """The set-up before the failover: the ESCs on RCIN9..12, Motor1..4 on spare outputs."""
    old = {f"SERVO{n}_FUNCTION": float(50 + 8 + n) for n in range(1, 5)}
    old |= {f"SERVO{n + 4}_FUNCTION": float(32 + n) for n in range(1, 5)}
    found = problems(x_frame(config), **old)
    assert [f.param for f in found] == [f"SERVO{n}_FUNCTION" for n in range(1, 5)]
    assert "50 Hz on a real board" in found[0].why and "failover" in found[0].why


def test_no_failover_script_refuses_and_says_how_to_install_it(config: Config) -> None:
    cfg = x_frame(config)
    (f,) = problems(cfg, script=None)
    assert (f.param, f.found) == ("quadctl_failover.lua", None)
    assert "APM/scripts/" in f.fix and "no report" in f.why
    (old,) = problems(cfg, script=SCRIPT_VERSION - 1.0)
    assert old.found == SCRIPT_VERSION - 1.0
    (off,) = problems(cfg, script=None, SCR_ENABLE=0.0)
    assert off.param == "SCR_ENABLE"


def test_the_companion_must_send_as_the_component_the_script_listens_to(config: Config) -> None:
    cfg = x_frame(config)
    link = dataclasses.replace(cfg.daemon.link, component_id=190)
    cfg = dataclasses.replace(cfg, daemon=dataclasses.replace(cfg.daemon, link=link))
    (f,) = problems(cfg)
    assert (f.param, f.found) == ("daemon.link.component_id", 190.0)


def test_firmware_before_4_7_is_read_by_the_old_gcs_sysid_name(config: Config) -> None:
    cfg = x_frame(config)
    assert problems(cfg, MAV_GCS_SYSID=None, SYSID_MYGCS=255.0) == []
    (f,) = problems(cfg, MAV_GCS_SYSID=None, SYSID_MYGCS=1.0)
    assert (f.param, f.found, f.fix) == ("SYSID_MYGCS", 1.0, "SYSID_MYGCS 255")
    (f,) = problems(cfg, MAV_GCS_SYSID=None, SYSID_MYGCS=None)
    assert (f.param, f.found) == ("MAV_GCS_SYSID", None)
    assert "absent" in f.text()


def test_channels_must_be_rc_9_to_12_which_the_script_reads(config: Config) -> None:
    cfg = x_frame(config)
    motors = tuple(
        dataclasses.replace(m, output_channel=ch)
        for m, ch in zip(cfg.vehicle.motors, (9, 10, 11, 13), strict=True)
    )
    cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, motors=motors))
    assert [f.param for f in problems(cfg)] == ["vehicle.output_channels"]


def test_a_frame_that_is_not_ardupilots_motor_for_motor_is_advice(config: Config) -> None:
    """The paper's '+' (s500.yaml) against FRAME_TYPE 0: its front and back rotors turn the
    other way from ArduPilot's Motor3/4; against the X of the shipped file nothing matches."""
    findings = audit(config, vehicle(config, FRAME_TYPE=0.0, BRD_SAFETY_DEFLT=1.0), RUNNING)
    (f,) = findings
    assert (f.param, f.required) == ("FRAME_TYPE", False)
    assert "motor 1 (RC 9)" in f.why
    cfg = x_frame(config)
    assert audit(cfg, vehicle(cfg, BRD_SAFETY_DEFLT=1.0), RUNNING) == []
    swapped = tuple(
        dataclasses.replace(m, output_channel=ch)
        for m, ch in zip(cfg.vehicle.motors, (10, 9, 11, 12), strict=True)
    )
    bad = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, motors=swapped))
    (g,) = audit(bad, vehicle(bad, BRD_SAFETY_DEFLT=1.0), RUNNING)
    assert "motor 1 (RC 10), motor 2 (RC 9)" in g.why


def test_advice_does_not_stop_arming(config: Config) -> None:
    findings = audit(config, vehicle(config, BRD_SAFETY_DEFLT=0.0), RUNNING)
    assert {f.param for f in findings} == {"FRAME_TYPE", "BRD_SAFETY_DEFLT"}
    assert first_problem(findings) is None


def test_no_profile_no_audit(config: Config) -> None:
    link = dataclasses.replace(config.daemon.link, profile="none")
    cfg = dataclasses.replace(config, daemon=dataclasses.replace(config.daemon, link=link))
    assert required_params(cfg) == [] and audit(cfg, {}) == []


def test_an_autopilot_answering_in_mavlink_1_is_refused_with_its_port_setting(
    config: Config,
) -> None:
    """The wire the audit ran on: MAVLink 2 passes, MAVLink 1 is required to change (named as
    ArduPilot's SERIALn_PROTOCOL), unknown (no heartbeat's frame yet) says nothing."""
    cfg = x_frame(config)
    params = vehicle(cfg)
    assert [f for f in audit(cfg, params, RUNNING, 2) if f.required] == []
    assert [f for f in audit(cfg, params, RUNNING, None) if f.required] == []
    (f,) = [f for f in audit(cfg, params, RUNNING, 1) if f.required]
    assert (f.param, f.found, f.needed) == (LINK_FINDING, 1.0, "MAVLink 2")
    assert f.fix.startswith("SERIALn_PROTOCOL 2") and "sign" in f.why
    assert "SERIAL2_PROTOCOL 2" in AUTOPILOT_PARAMS.read_text()  # the shipped fix
