"""px4-offboard on PX4 1.15.4 SITL with the SIH quadrotor, set up from the shipped
config/px4/quadctl-offboard.params: the parameters read as PX4 encodes them (INT32
bytewise), preflight clean, the setup mistakes named and refused, OFFBOARD entered and the
first arm accepted, then the paper's circle end to end.

The vehicle's estimator is set up as in a motion-capture lab (quadctl.sim.sitl.MocapBridge:
SIH's ground truth back to PX4 as ODOMETRY, EKF2 on external vision): on SIH's own GPS
and baro, PX4's estimate wandered by a metre and 0.2-0.4 m/s at rest, so no touchdown was
ever seen and the landing timed out."""

from __future__ import annotations

from typing import Any

import pytest

from quadctl.recorder import read_log
from quadctl.tools.summary import touchdown_speed_m_s
from tests.sitl.checks import (
    assert_flew_end_to_end,
    assert_flew_in,
    assert_mistake_named_and_refused,
    assert_streams_granted,
    assert_the_autopilot_landed,
    assert_the_daemon_left_the_landing_to_the_autopilot,
    assert_the_motor_test_spun_one_motor_at_a_time,
    assert_tracks_within,
    link_records_in_flight,
)
from tests.sitl.session import FAULTS, PX4_MISTAKES

GROUP = "px4-offboard"
OFFBOARD = 6 << 16  # HEARTBEAT custom_mode of PX4's OFFBOARD (main mode 6)
LAND = 4 << 16 | 6 << 24  # custom_mode of PX4 Auto.Land (px4_custom_mode.h)


@pytest.fixture(scope="module")
def report(session_report: Any) -> dict[str, Any]:
    return dict(session_report(GROUP))


@pytest.fixture(scope="module")
def flight(report: dict[str, Any]) -> Any:
    return read_log(report["flight"]["log"])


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


def test_the_paper_circle_flies_end_to_end_without_a_failsafe(
    report: dict[str, Any], flight: Any
) -> None:
    assert report["mocap_sent"] > 1000  # the estimator had its motion capture throughout
    assert_flew_end_to_end(report, flight)


def test_tracking_from_the_autopilot_estimate_is_within_3_cm_rms(flight: Any) -> None:
    # The issue's bound for the attitude-target profiles. PX4 1.15's SIH puts (0.5, 1.7, 1.4)
    # m/s² of noise on each IMU sample in flight, and LOCAL_POSITION_NED is EKF2's state
    # carried on that IMU from its delayed horizon: with EKF2's defaults the loop flew after a
    # north velocity 7.8 cm/s off the truth and tracked at 4-5 cm (8 cm PX4's own position
    # controller). With the horizon and the output filter set for motion capture
    # (sitl.PX4_MOCAP_PARAMS, docs/pages/firmware.md): 1.5 cm on 40 s circles (two flights).
    assert_tracks_within(flight, 0.03)


def test_touchdown_is_seen_and_gentle(flight: Any) -> None:
    # Before the motion capture the estimate sank at 0.2 m/s on the ground: no touchdown.
    assert touchdown_speed_m_s(flight) <= 0.5


def test_the_whole_flight_flies_in_offboard(report: dict[str, Any]) -> None:
    assert_flew_in(report, OFFBOARD)


def test_px4_keeps_the_granted_stream_rates_all_flight(flight: Any) -> None:
    # Asked: ATTITUDE and LOCAL_POSITION_NED at 250 Hz. PX4 grants ATTITUDE at 234-247 Hz
    # and LOCAL_POSITION_NED at EKF2's 124-125 Hz (every second of a flight); bounds a fifth
    # under, a little over.
    assert_streams_granted(
        flight,
        min_hz={"ATTITUDE": 190, "LOCAL_POSITION_NED": 100},
        max_hz={"ATTITUDE": 260, "LOCAL_POSITION_NED": 140},
    )


def test_px4_keeps_its_heartbeat_at_1_hz_and_the_daemon_does_not_call_that_a_loss(
    flight: Any,
) -> None:
    # PX4 answers MAV_RESULT_FAILED to a faster HEARTBEAT: every second of the flight the
    # link counted at most 2 (1 measured), none older than 1.5 s (0.49 s measured, /link
    # reads it once a second); the daemon's heartbeat timeout (5 s) is 4 lost beats at that
    # rate, and the flight had no failsafe (assert_flew_end_to_end).
    assert_streams_granted(flight, min_hz={"HEARTBEAT": 0}, max_hz={"HEARTBEAT": 2})
    ages = [r["heartbeat_age_s"] for r in link_records_in_flight(flight)]
    assert max(ages) < 1.5, max(ages)


@pytest.mark.parametrize("fault", FAULTS)
def test_when_the_daemon_fails_mid_circle_px4_lands_the_vehicle_and_disarms(
    report: dict[str, Any], fault: str
) -> None:
    assert_the_autopilot_landed(report, fault, LAND)


@pytest.mark.parametrize("fault", FAULTS)
def test_after_the_fault_the_daemon_commands_nothing_while_px4_lands(
    report: dict[str, Any], fault: str
) -> None:
    """Killed (and restarted, as systemd would), frozen 2 s, or cut off: the daemon then sends
    nothing that reaches the motors, no arm, disarm or mode, until PX4 has disarmed."""
    assert_the_daemon_left_the_landing_to_the_autopilot(report, fault)


def test_the_motor_test_spins_each_motor_alone_in_turn(report: dict[str, Any]) -> None:
    """PX4's actuator test (ACTUATOR_TEST: DO_MOTOR_TEST is UNSUPPORTED in 1.15): disarmed at PWM_MAIN_DIS 900 µs, 10 % of 1000..2000 µs is 1100."""
    assert_the_motor_test_spun_one_motor_at_a_time(report, idle_us=900, test_us=1100)
