"""ardupilot-passthrough on ArduCopter SITL (4.7.0-dev), set up from the shipped .parm only:
the README's set-up mistakes named before arming, then the paper's circle end to end.

One firmware start for the whole file (``session_report``): the mistakes are set on the
running firmware one at a time and put back, then the vehicle flies."""

from __future__ import annotations

from typing import Any

import pytest

from quadctl.recorder import read_log
from quadctl.tools.summary import touchdown_speed_m_s
from tests.sitl.checks import (
    assert_flew_end_to_end,
    assert_mistake_named_and_refused,
    assert_tracks_within,
)
from tests.sitl.session import ARDUPILOT_MISTAKES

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
    assert load["confirmed"]["SERVO1_FUNCTION"] == 59
    assert load["confirmed"]["DISARM_DELAY"] == 0


@pytest.mark.parametrize("name,finding", [(n, f) for n, _, f in ARDUPILOT_MISTAKES])
def test_each_setup_mistake_is_named_by_preflight_and_refused_before_arming(
    report: dict[str, Any], name: str, finding: str
) -> None:
    assert_mistake_named_and_refused(report, name, finding)


def test_a_mode_switch_on_a_motor_channel_really_switches_the_firmware_out_of_its_mode(
    report: dict[str, Any],
) -> None:
    # What the audit's FLTMODE_CH rule says would happen: with the mode channel on RC 10, the
    # stop pulse width the daemon sends there (1000 us) selected another mode on the firmware.
    case = next(c for c in report["mistakes"] if c["name"] == "mode-switch-on-motor-channel")
    assert case["mode_after"] not in (0, -1), case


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


def test_touchdown_is_gentle(flight: Any) -> None:
    # The landing reference descends at 0.4 m/s at its peak and slows to the ground; 0.5 m/s
    # in the last half second before the landing ends leaves room for the estimate's noise.
    assert touchdown_speed_m_s(flight) <= 0.5
