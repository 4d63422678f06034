"""ardupilot-guided on ArduCopter SITL (4.7.0-dev), GUIDED_NOGPS with SET_ATTITUDE_TARGET, set
up from the shipped quadctl-guided.parm plus the one line preflight asks of this vehicle
(MOT_PWM_MAX 1950: SITL's motors are at full thrust there): preflight clean, the first arm
accepted, the paper's circle end to end.

What the firmware taught this profile (each was a tip-over or a leap on SITL first):
ATC_INPUT_TC 0 in the shipped file (ArduPilot's input shaping lagged the target); the
position loop's k2 at 6 for this vehicle (at 12 it oscillated against ArduPilot's attitude
loop at 2 Hz); and a take-off that waits for ArduCopter's motors, which start 2 s after the
arm plus a 0.5 s spool-up (before, U1 wound up to 125-150 N on the ground)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from quadctl.config import load_config
from quadctl.core.allocation import PwmMap
from quadctl.recorder import read_log
from quadctl.tools.summary import touchdown_speed_m_s
from tests.sitl.checks import (
    ARDUCOPTER_STREAMS_HZ,
    assert_flew_end_to_end,
    assert_flew_in,
    assert_streams_granted,
    assert_the_autopilot_landed,
    assert_the_daemon_left_the_landing_to_the_autopilot,
    assert_the_motor_test_spun_one_motor_at_a_time,
    assert_tracks_within,
)
from tests.sitl.session import FAULTS, GROUPS

GROUP = "ardupilot-guided"
CONFIG = GROUPS[GROUP][1]

LAND = 9  # ArduCopter/mode.h
GUIDED_NOGPS = 20  # the mode both ArduPilot profiles fly in


@pytest.fixture(scope="module")
def report(session_report: Any) -> dict[str, Any]:
    return dict(session_report(GROUP))


@pytest.fixture(scope="module")
def flight(report: dict[str, Any]) -> Any:
    return read_log(report["flight"]["log"])


def test_preflight_passes_and_the_first_arm_enters_guided_nogps(report: dict[str, Any]) -> None:
    flight = report["flight"]
    assert report["param_load"]["confirmed"]["ATC_INPUT_TC"] == 0
    assert flight["preflight"]["rc"] == 0, flight["preflight"]
    assert flight["preflight"]["stdout"].startswith("preflight: ardupilot-guided for ")
    assert flight["arm"]["rc"] == 0, flight["arm"]


def test_the_paper_circle_flies_end_to_end_without_a_failsafe(
    report: dict[str, Any], flight: Any
) -> None:
    assert_flew_end_to_end(report, flight)


def test_tracking_from_the_autopilot_estimate_is_within_3_cm_rms(flight: Any) -> None:
    # The bound for the attitude-target profiles: 3 cm RMS in calm air. Measured
    # 1.93 cm (k2 6; 1.8-2.0 cm for k2 5-10; 20 s circle, the first 10 s skipped,
    # ArduPilot's own estimate).
    assert_tracks_within(flight, 0.03)


def test_the_take_off_waits_for_the_motors_and_does_not_wind_up(
    report: dict[str, Any], flight: Any
) -> None:
    # `quadctl takeoff` returned after the daemon waited out ArduCopter's motor start.
    takeoff = report["flight"]["takeoff"]
    assert takeoff["rc"] == 0, takeoff
    # Without the wait the thrust command sat at 125-150 N on the ground (a 3 kg vehicle,
    # 75 N of motors); with it, it peaked at 36 N while climbing. Bound: the motors' full
    # thrust (4 x 18.86 N), i.e. no tick of the take-off asked for more than they have.
    vehicle = load_config(CONFIG).vehicle
    full_n = 4.0 * PwmMap(vehicle.pwm).pwm_to_thrust_n(vehicle.pwm_max_us)
    wrench, timing = flight.topic("/wrench"), flight.topic("/timing")
    takeoff = flight.state_index("takeoff")
    takeoff_u1 = [w["thrust_cmd_n"] for w, t in zip(wrench, timing, strict=False)
                  if t["state"] == takeoff and np.isfinite(w["thrust_cmd_n"])]  # fmt: skip
    assert takeoff_u1, "no take-off ticks"
    assert max(takeoff_u1) < full_n, (max(takeoff_u1), full_n)


def test_the_whole_flight_flies_in_guided_nogps(report: dict[str, Any]) -> None:
    assert_flew_in(report, GUIDED_NOGPS)


def test_arducopter_keeps_the_granted_stream_rates_all_flight(flight: Any) -> None:
    assert_streams_granted(flight, *ARDUCOPTER_STREAMS_HZ)


def test_touchdown_is_gentle(flight: Any) -> None:
    # As the passthrough flight's bound: the landing reference peaks at 0.4 m/s.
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
    """as for passthrough: the same firmware, motors and MOT_PWM_MIN/MAX."""
    assert_the_motor_test_spun_one_motor_at_a_time(report, idle_us=1000, test_us=1095)
