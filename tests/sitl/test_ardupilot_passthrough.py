"""ardupilot-passthrough on ArduCopter SITL (4.7.0-dev), set up from the shipped .parm and
failover script only: the set-up mistakes named before arming, the paper's circle end to
end, then the circle again three times with the daemon killed (and restarted, as systemd
does), frozen, and cut off from the autopilot mid-circle: each time ArduPilot lands the
vehicle by itself, seen from its other link.

One firmware start for the whole file (``session_report``): the mistakes are set on the
running firmware one at a time and put back, then the vehicle flies."""

from __future__ import annotations

from typing import Any

import pytest

from quadctl.recorder import read_log
from quadctl.tools.summary import touchdown_speed_m_s
from tests.sitl.checks import (
    ARDUCOPTER_STREAMS_HZ,
    assert_flew_end_to_end,
    assert_flew_in,
    assert_mistake_named_and_refused,
    assert_streams_granted,
    assert_the_autopilot_landed,
    assert_the_daemon_left_the_landing_to_the_autopilot,
    assert_the_motor_test_spun_one_motor_at_a_time,
    assert_tracks_within,
)
from tests.sitl.session import ARDUPILOT_MISTAKES, FAULTS

LAND = 9  # ArduCopter/mode.h
GUIDED_NOGPS = 20  # the mode both ArduPilot profiles fly in

GROUP = "ardupilot-passthrough"


@pytest.fixture(scope="module")
def report(session_report: Any) -> dict[str, Any]:
    return dict(session_report(GROUP))


@pytest.fixture(scope="module")
def flight(report: dict[str, Any]) -> Any:
    return read_log(report["flight"]["log"])


def test_the_shipped_parm_loads_onto_the_firmware_defaults(report: dict[str, Any]) -> None:
    load = report["param_load"]
    assert load["unconfirmed"] == []
    assert load["confirmed"]["SERVO1_FUNCTION"] == 33  # Motor1: the ESCs are ArduPilot's
    assert load["confirmed"]["SCR_ENABLE"] == 1
    assert load["confirmed"]["RC_OPTIONS"] == 34


@pytest.mark.parametrize("name,finding", [(n, f) for n, _, f in ARDUPILOT_MISTAKES])
def test_each_setup_mistake_is_named_by_preflight_and_refused_before_arming(
    report: dict[str, Any], name: str, finding: str
) -> None:
    assert_mistake_named_and_refused(report, name, finding)


def test_the_failover_script_runs_and_reports_itself(report: dict[str, Any]) -> None:
    assert report["flight"]["armed_status"]["failover_script"] == 1


def test_preflight_passes_and_the_first_arm_is_accepted(report: dict[str, Any]) -> None:
    f = report["flight"]
    assert f["preflight"]["rc"] == 0, f["preflight"]
    assert "all required settings hold" in f["preflight"]["stdout"]
    assert f["arm"]["rc"] == 0, f["arm"]


def test_the_paper_circle_flies_end_to_end_without_a_failsafe(
    report: dict[str, Any], flight: Any
) -> None:
    assert_flew_end_to_end(report, flight)


def test_tracking_from_the_autopilot_estimate_is_within_2_cm_rms(flight: Any) -> None:
    # The bound: 2 cm RMS in calm air. Measured here 1.7-1.8 cm (20 s circle, the
    # first 10 s of tracking skipped, from the autopilot's own LOCAL_POSITION_NED).
    assert_tracks_within(flight, 0.02)


def test_the_whole_flight_flies_in_guided_nogps(report: dict[str, Any]) -> None:
    assert_flew_in(report, GUIDED_NOGPS)


def test_arducopter_keeps_the_granted_stream_rates_all_flight(flight: Any) -> None:
    assert_streams_granted(flight, *ARDUCOPTER_STREAMS_HZ)


def test_touchdown_is_gentle(flight: Any) -> None:
    # The landing reference descends at 0.4 m/s at its peak and slows to the ground; 0.5 m/s
    # in the last half second before the landing ends leaves room for the estimate's noise.
    assert touchdown_speed_m_s(flight) <= 0.5


@pytest.mark.parametrize("fault", FAULTS)
def test_when_the_daemon_fails_mid_circle_arducopter_lands_the_vehicle_and_disarms(
    report: dict[str, Any], fault: str
) -> None:
    assert_the_autopilot_landed(report, fault, LAND)


@pytest.mark.parametrize("fault", FAULTS)
def test_after_the_fault_the_daemon_commands_nothing_while_arducopter_lands(
    report: dict[str, Any], fault: str
) -> None:
    """Killed (and restarted, as systemd would), frozen 2 s, or cut off: the daemon then sends
    nothing that reaches the motors, no arm, disarm or mode, until ArduCopter has disarmed."""
    assert_the_daemon_left_the_landing_to_the_autopilot(report, fault)


def test_the_motor_test_spins_each_motor_alone_in_turn(report: dict[str, Any]) -> None:
    """ArduPilot's DO_MOTOR_TEST in its clockwise test order: MOT_PWM_MIN 1000, 10 % of 1000..1950 µs (MOT_PWM_MAX 1950) is 1095."""
    assert_the_motor_test_spun_one_motor_at_a_time(report, idle_us=1000, test_us=1095)


def test_a_ground_station_beside_the_daemon_watches_every_flight_and_changes_nothing(
    report: dict[str, Any],
) -> None:
    """MAVProxy with its defaults (system 255, as quadctl; its own port, as a second radio)
    connected from before the first flight to the session's end: it saw the vehicle armed,
    in GUIDED_NOGPS and in the failovers' LAND, and stayed up. The flights' own tests in
    this file (tracking, touchdown, every fault's landing) hold with it there."""
    seen = report["mavproxy"]
    assert seen["alive_at_end"], seen["log"][-2000:]
    log = seen["log"]
    for what in ("Detected vehicle", "ARMED", "GUIDED_NOGPS", "LAND"):
        assert what in log, (what, log[-2000:])
