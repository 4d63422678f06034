"""The built-in sim's ArduPilot and PX4 personalities against what the real firmware
answered (tests/data/firmware/*.json, recorded by scripts/record_firmware.py from
ArduCopter 4.7.0-dev SITL and PX4 1.15.4 SITL + SIH with fresh defaults): the same
questions over a real UDP link, the same answers. Where they differ, the sim has a bug."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from scripts.record_firmware import audited_names, record
from tests.conftest import DEFAULT_CONFIG
from tests.simproc import sim_process

FIXTURES = Path(__file__).parent / "data" / "firmware"


def _fixture(autopilot: str) -> dict[str, Any]:
    return dict(json.loads((FIXTURES / f"{autopilot}.json").read_text()))


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def answers(request: pytest.FixtureRequest) -> tuple[str, dict[str, Any], dict[str, Any]]:
    autopilot = request.param
    with sim_process("--config", str(DEFAULT_CONFIG), "--autopilot", autopilot,
                     *(["--sysid", "1"] if autopilot == "px4" else [])) as (port,):  # fmt: skip
        sim = record(autopilot, f"udpout:127.0.0.1:{port}", audited_names(autopilot))
    return autopilot, _fixture(autopilot), sim


def test_the_sim_identifies_itself_as_the_firmware_does(answers: Any) -> None:
    _, firmware, sim = answers
    assert sim["heartbeat"] == firmware["heartbeat"]


def test_the_sim_has_the_audited_parameters_the_firmware_has_and_lacks_the_others(
    answers: Any,
) -> None:
    _, firmware, sim = answers
    present = {k for k, v in firmware["params"].items() if v is not None}
    assert {k for k, v in sim["params"].items() if v is not None} == present


def test_each_audited_parameter_has_the_firmwares_type_and_default(answers: Any) -> None:
    autopilot, firmware, sim = answers
    wrong = {}
    for name, want in firmware["params"].items():
        got = sim["params"][name]
        if want is None or got is None:
            continue
        same_value = math.isclose(got["value"], want["value"], rel_tol=1e-6, abs_tol=1e-9)
        # PX4 encodes by type (bytewise INT32), so its type is part of the answer; ArduPilot
        # casts every type to float, so only its value is.
        same_type = autopilot != "px4" or got["type"] == want["type"]
        if not (same_value and same_type):
            wrong[name] = {"firmware": want, "sim": got}
    assert wrong == {}


def test_stream_interval_requests_are_answered_as_the_firmware_answers(answers: Any) -> None:
    _, firmware, sim = answers
    assert sim["set_message_interval"] == firmware["set_message_interval"]
