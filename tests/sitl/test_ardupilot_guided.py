"""ardupilot-guided on ArduCopter SITL (4.7.0-dev), GUIDED_NOGPS with SET_ATTITUDE_TARGET, set
up from the shipped quadctl-guided.parm plus the one line preflight asks of this vehicle
(MOT_PWM_MAX 1950: SITL's motors are at full thrust there): preflight clean, the first arm
accepted, the paper's circle end to end.

Before ATC_INPUT_TC 0 joined the file, this flight tipped over (tilt 61 deg, cut) 1.5 s into
the circle: ArduPilot's input shaping lagged the target, which the built-in sim's inner loop
does not model."""

from __future__ import annotations

from typing import Any

import pytest

from quadctl.recorder import read_log
from quadctl.summary import summarize
from tests.conftest import A_WHOLE_FLIGHT

GROUP = "ardupilot-guided"


@pytest.fixture(scope="module")
def report(session_report: Any) -> dict[str, Any]:
    return dict(session_report(GROUP))


def test_preflight_passes_and_the_first_arm_enters_guided_nogps(report: dict[str, Any]) -> None:
    flight = report["flight"]
    assert report["param_load"]["confirmed"]["ATC_INPUT_TC"] == 0
    assert flight["preflight"]["rc"] == 0, flight["preflight"]
    assert flight["preflight"]["stdout"].startswith("preflight: ardupilot-guided for ")
    assert flight["arm"]["rc"] == 0, flight["arm"]


def test_the_circle_flies_end_to_end_within_3_cm_without_a_failsafe(report: dict[str, Any]) -> None:
    # The bound for the attitude-target profiles: 3 cm RMS in calm air. Measured here
    # 1.77 cm (20 s circle, the first 10 s skipped, from the autopilot's own estimate).
    s = summarize(read_log(report["flight"]["log"]))
    seen = [(t["from"], t["to"]) for t in s.transitions]
    assert [t for t in seen if t in A_WHOLE_FLIGHT] == A_WHOLE_FLIGHT, seen
    assert s.failsafes == []
    assert s.tracking_s > 15.0
    assert s.rms_err_m <= 0.03, s.rms_err_m
    assert report["daemon_exit"] == 0
