"""px4-offboard on PX4 1.15.4 SITL with the SIH quadrotor, set up from the shipped
config/px4/quadctl-offboard.params: the parameters read as PX4 encodes them (INT32
bytewise), preflight clean, the setup mistakes named and refused, OFFBOARD entered and the
first arm accepted, then a disarm on the ground (the flight itself is not yet right on this
firmware: tests/sitl/session.py FLYING_GROUPS)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.sitl.checks import assert_mistake_named_and_refused
from tests.sitl.session import PX4_MISTAKES

GROUP = "px4-offboard"
OFFBOARD = 6 << 16  # HEARTBEAT custom_mode of PX4's OFFBOARD (main mode 6)


@pytest.fixture(scope="module")
def report(session_report: Any) -> dict[str, Any]:
    return dict(session_report(GROUP))


def test_the_shipped_params_load_onto_the_firmware_defaults_by_type(report: dict[str, Any]) -> None:
    load = report["param_load"]
    assert load["unconfirmed"] == []
    # MAV_SYS_ID is INT32: sent and read back bytewise, it is 1 (not 1.4e-45).
    assert load["confirmed"]["MAV_SYS_ID"] == 1
    assert load["confirmed"]["THR_MDL_FAC"] == 0


def test_preflight_on_px4_defaults_finds_no_mismatch_and_names_what_it_checked(
    report: dict[str, Any],
) -> None:
    pre = report["flight"]["preflight"]
    assert pre["rc"] == 0, pre
    assert "all required settings hold" in pre["stdout"]
    # Before 0.8 PX4's INT32 parameters were read as floats (MAV_SYS_ID 1.4e-45) and the
    # PWM_MAIN_MIN/MAX that px4_sitl lacks were required: 9 false findings.
    assert "MAV_SYS_ID" not in pre["stdout"] and "PWM_MAIN_MIN" not in pre["stdout"]
    # The header names what the daemon checked (its profile and config), not the CLI's default.
    header = pre["stdout"].splitlines()[0]
    assert header.startswith("preflight: px4-offboard for ") and "config.yaml" in header, header


@pytest.mark.parametrize("name,finding", [(n, f) for n, _, f in PX4_MISTAKES])
def test_each_px4_setup_mistake_is_named_by_preflight_and_refused_before_arming(
    report: dict[str, Any], name: str, finding: str
) -> None:
    assert_mistake_named_and_refused(report, name, finding)


def test_the_first_arm_enters_offboard_and_is_accepted(report: dict[str, Any]) -> None:
    flight = report["flight"]
    assert flight["arm"]["rc"] == 0, flight["arm"]
    assert flight["armed_status"]["state"] == "armed"
    assert flight["disarm"]["rc"] == 0, flight["disarm"]
    assert flight["end"]["state"] in ("disarmed", "ready")
    assert report["daemon_exit"] == 0


def test_px4_keeps_its_heartbeat_at_1_hz_and_the_daemon_does_not_call_that_a_loss(
    report: dict[str, Any],
) -> None:
    # PX4 answers MAV_RESULT_FAILED to a faster HEARTBEAT; 1 Hz is what the link sees. The
    # daemon's heartbeat timeout (5 s) is 4 lost beats at that rate: no failsafe while armed.
    status = report["flight"]["armed_status"]
    assert status["failsafe"] is None
