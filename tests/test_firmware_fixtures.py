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

from quadctl.daemon.daemon import EVENT_LEVELS_KEPT
from quadctl.mavlink import px4_events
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
        # The same questions as of the firmware, with less patience: the sim answers a read
        # within milliseconds on loopback (two tries, not ten of 0.3 s, for each parameter
        # it rightly lacks) and its streams need no boot to settle (3 s, not 20).
        sim = record(autopilot, f"udpout:127.0.0.1:{port}", audited_names(autopilot),
                     read_tries=2, settle_s=3.0)  # fmt: skip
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


def _kept(events: list[dict[str, Any]]) -> list[str]:
    """The EVENTs the daemon reports (PX4's warning-or-worse ones, not its summaries)."""
    return [e["text"] for e in events if e["level"] in EVENT_LEVELS_KEPT]


def test_each_refusal_has_the_firmwares_result_words_and_mode(answers: Any) -> None:
    """Mode changes and arms the firmware refuses (or, PX4, grants disarmed): the same
    COMMAND_ACK result, STATUSTEXTs, reported EVENTs and mode after, case by case."""
    _, firmware, sim = answers
    assert sorted(sim["refusals"]) == sorted(firmware["refusals"])
    wrong = {}
    for name, want in firmware["refusals"].items():
        got = sim["refusals"][name]
        fields = ("ack", "texts", "mode_after", "mode_change")  # absent (None) in both: same
        same = all(got.get(k) == want.get(k) for k in fields)
        if not (same and _kept(got.get("events", [])) == _kept(want.get("events", []))):
            wrong[name] = {"firmware": want, "sim": got}
    assert wrong == {}


def test_the_recorded_event_frames_decode_with_their_crc_checked() -> None:
    """PX4's own EVENT bytes, as recorded: the CRC holds (CRC_EXTRA from the message's
    definition) and the text is PX4's; one flipped bit and the frame is refused."""
    frames = [bytes.fromhex(e["frame"]) for case in _fixture("px4")["refusals"].values()
              for e in case.get("events", [])]  # fmt: skip
    assert frames, "the PX4 fixture has no EVENT frames"
    texts = []
    for frame in frames:
        event = px4_events.parse_frame(frame)
        assert event is not None and event.system_id == 1 and event.component_id == 1
        texts.append(px4_events.describe(event))
        assert px4_events.parse_frame(frame[:12] + bytes([frame[12] ^ 1]) + frame[13:]) is None
    assert "Arming denied: Resolve system health failures first" in texts


def test_the_sim_streams_at_the_rates_the_firmware_gives(answers: Any) -> None:
    """HEARTBEAT, ATTITUDE and LOCAL_POSITION_NED as the daemon asks them (4, 250, 250 Hz).
    Tolerance 15 %: the firmware's own rates moved by up to 10 % between recordings
    (PX4 ATTITUDE 219-260 Hz, LOCAL_POSITION_NED 122-136 Hz); a heartbeat's, 0.3 Hz (a
    4 s window counts PX4's 1 Hz as 4 or 5 beats)."""
    _, firmware, sim = answers
    wrong = {}
    for name, want_hz in firmware["rates_hz"].items():
        got_hz = sim["rates_hz"][name]
        if not math.isclose(got_hz, want_hz, rel_tol=0.15, abs_tol=0.3):
            wrong[name] = {"firmware": want_hz, "sim": got_hz}
    assert wrong == {}
