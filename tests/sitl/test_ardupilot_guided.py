"""ardupilot-guided on ArduCopter SITL (4.7.0-dev), GUIDED_NOGPS with SET_ATTITUDE_TARGET, set
up from the shipped quadctl-guided.parm plus the one line preflight asks of this vehicle
(MOT_PWM_MAX 1950: SITL's motors are at full thrust there): preflight clean, the first arm
accepted, then a disarm on the ground.

The circle itself is not flown by the tier yet (tests/sitl/session.py FLYING_GROUPS): with
ATC_INPUT_TC 0 it flew at 1.76-1.77 cm RMS twice and tipped over once as the landing began.
Before ATC_INPUT_TC 0 joined the file it tipped over (tilt 61 deg, cut) 1.5 s into the
circle, here as in the issue's report: ArduPilot's input shaping lagged the target, which
the built-in sim's inner loop does not model."""

from __future__ import annotations

from typing import Any

import pytest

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


def test_the_arm_is_undone_by_a_disarm_on_the_ground(report: dict[str, Any]) -> None:
    flight = report["flight"]
    assert flight["armed_status"]["state"] == "armed"
    assert flight["disarm"]["rc"] == 0, flight["disarm"]
    assert flight["end"]["state"] in ("disarmed", "ready")
    assert report["daemon_exit"] == 0
