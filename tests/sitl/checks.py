"""What the tier's groups check alike, on a session's report."""

from __future__ import annotations

from typing import Any

from quadctl.tools.client import EXIT_MISMATCH, EXIT_REFUSED
from quadctl.tools.summary import summarize
from tests.conftest import A_WHOLE_FLIGHT
from tests.sitl.observer import judge
from tests.sitl.session import FREEZE_S


def assert_mistake_named_and_refused(report: dict[str, Any], name: str, finding: str) -> None:
    """The set-up mistake ``name``: `quadctl preflight` exits 7 naming ``finding``, and
    `quadctl arm` is refused (exit 5) with it as the reason."""
    case = next(c for c in report["mistakes"] if c["name"] == name)
    assert case["preflight"]["rc"] == EXIT_MISMATCH, case["preflight"]
    assert f"{finding}: found" in case["preflight"]["stdout"], case["preflight"]["stdout"]
    assert case["arm"]["rc"] == EXIT_REFUSED, case["arm"]
    assert finding in case["arm"]["stderr"], case["arm"]


def assert_the_motor_test_spun_one_motor_at_a_time(
    report: dict[str, Any], idle_us: int, test_us: int
) -> None:
    """`quadctl motor-test --props-off` exited 0 having spun Motor 1..4 in turn, and the
    firmware's own outputs 1..4 showed it: never two above ``idle_us`` at once, each at
    ``test_us`` (10 %) in the order 1, 2, 3, 4, and all at idle at the end."""
    mt = report["motor_test"]
    assert mt["cli"]["rc"] == 0, mt["cli"]
    assert "NOT this motor" not in mt["cli"]["stdout"], mt["cli"]["stdout"]
    moving = [
        tuple(i + 1 for i, us in enumerate(row[1:5]) if us > idle_us) for row in mt["outputs"]
    ]
    assert moving and all(len(m) <= 1 for m in moving), moving
    assert {us for row in mt["outputs"] for us in row[1:5] if us > idle_us} == {test_us}
    order = [m[0] for i, m in enumerate(moving) if m and (i == 0 or moving[i - 1] != m)]
    assert order == [1, 2, 3, 4], order
    assert moving[-1] == ()


def assert_flew_end_to_end(report: dict[str, Any], flight: Any) -> None:
    """Take-off, the circle, landing and disarm in that order, no failsafe, a complete log
    and a daemon that exited cleanly."""
    s = summarize(flight)
    assert flight.complete
    seen = [(t["from"], t["to"]) for t in s.transitions]
    assert [t for t in seen if t in A_WHOLE_FLIGHT] == A_WHOLE_FLIGHT, seen
    assert s.failsafes == []
    assert report["flight"]["end"]["state"] in ("disarmed", "ready")
    assert report["daemon_exit"] == 0


def assert_tracks_within(flight: Any, rms_max_m: float) -> None:
    """The circle was tracked (over 15 s of it) within ``rms_max_m`` RMS, from the
    autopilot's own estimate, the first 10 s of tracking skipped (``summarize``)."""
    s = summarize(flight)
    assert s.tracking_s > 15.0
    assert s.rms_err_m <= rms_max_m, s.rms_err_m


FLYING = ("takeoff", "hold", "tracking", "landing")


def assert_flew_in(report: dict[str, Any], custom_mode: int) -> None:
    """Every heartbeat of the autopilot from the first armed one to the disarm showed the
    profile's mode (``custom_mode``), as a ground station on its other link saw it."""
    armed = [h for h in report["flight"]["track"]["hb"] if h[1]]
    assert len(armed) >= 10, armed  # 30 s armed, heartbeats at 1-4 Hz
    assert {h[2] for h in armed} == {custom_mode}, sorted({h[2] for h in armed})


# ArduCopter SITL, both profiles: asked ATTITUDE and LOCAL_POSITION_NED at 250 Hz, HEARTBEAT
# at 4 Hz (daemon.link); measured 248-252 Hz and 4 Hz in every second of three flights. The
# bounds: ArduPilot's 250 Hz less a fifth (the 50 Hz failsafe is far below), a second's count
# a little over. (min_hz, max_hz) for assert_streams_granted.
ARDUCOPTER_STREAMS_HZ = (
    {"ATTITUDE": 200, "LOCAL_POSITION_NED": 200, "HEARTBEAT": 3},
    {"ATTITUDE": 260, "LOCAL_POSITION_NED": 260, "HEARTBEAT": 5},
)


def link_records_in_flight(flight: Any) -> list[dict[str, Any]]:
    """The daemon's own link record (/link, 1 Hz: each stream's arrivals over the last
    second, the heartbeat's age) from a second after the take-off began to the touchdown."""
    names = flight.state_names
    flying = [t for t, m in flight.messages["/timing"] if names[m["state"]] in FLYING]
    assert flying, "no tick in flight"
    records = [m for t, m in flight.messages["/link"] if flying[0] + 1e9 <= t <= flying[-1]]
    assert len(records) >= 20, len(records)  # the 20 s circle at least
    return records


def assert_streams_granted(flight: Any, min_hz: dict[str, float], max_hz: dict[str, float]) -> None:
    """The firmware kept the streams at the rates it granted all through the flight: every
    second of it (link_records_in_flight) within [min_hz, max_hz] per stream."""
    records = link_records_in_flight(flight)
    for stream, low in min_hz.items():
        rates = [r["streams"][stream]["rate_hz"] for r in records]
        assert low <= min(rates) and max(rates) <= max_hz[stream], (stream, rates)


# ---- the fault flights (session.FAULTS) -------------------------------------------------
# The bounds, judged from the autopilot's other link (observer.judge).
FAULT_TILT_MAX_DEG = 30.0
FAULT_TOUCHDOWN_WITHIN_S = 15.0
FAULT_TOUCHDOWN_SPEED_MAX_M_S = 1.0
FAULT_HORIZONTAL_MAX_M = 1.5  # in calm air
FAULT_DISARM_WITHIN_S = 10.0
# What reaches the motors (or asks the autopilot to arm, disarm or change mode).
COMMANDS = ("RC_CHANNELS_OVERRIDE", "SET_ATTITUDE_TARGET")
ARM_DISARM = 400  # MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = 176  # MAV_CMD_DO_SET_MODE


def fault_record(report: dict[str, Any], fault: str) -> dict[str, Any]:
    return next(r for r in report["faults"] if r["fault"] == fault)


def assert_the_autopilot_landed(report: dict[str, Any], fault: str, land_mode: int) -> None:
    """After ``fault`` the autopilot switched to its landing mode and landed: upright,
    slowly, near where the fault found the vehicle, then disarmed and stayed so."""
    rec = fault_record(report, fault)
    j = judge(rec["track"], rec["t_fault"], rec["ground_down_m"])
    assert land_mode in j["modes"], j
    assert j["tilt_max_deg"] is not None and j["tilt_max_deg"] <= FAULT_TILT_MAX_DEG, j
    assert j["touchdown_s"] is not None and j["touchdown_s"] <= FAULT_TOUCHDOWN_WITHIN_S, j
    assert j["touchdown_speed_m_s"] <= FAULT_TOUCHDOWN_SPEED_MAX_M_S, j
    assert j["horizontal_max_m"] <= FAULT_HORIZONTAL_MAX_M, j
    assert j["disarm_after_touchdown_s"] is not None, j
    assert j["disarm_after_touchdown_s"] <= FAULT_DISARM_WITHIN_S, j
    assert j["armed_again"] is False, j


def armed_span_after_fault(rec: dict[str, Any]) -> float:
    """Seconds from the fault to the autopilot's last heartbeat that showed it armed, before
    its first disarmed one: the span it was surely armed. The heartbeats of both links count:
    the observer's (dated when the session drains that link, late by whatever it did
    meanwhile, e.g. a CLI call) and those towards the daemon (dated as they pass,
    cutlink.CutLink). (The daemon sees the disarm on its own link and streams again, as it
    does to any disarmed autopilot.)"""
    t_fault = rec["t_fault"]
    both = [*rec["track"]["hb"], *rec.get("link_hb", [])]
    hb = sorted((t, armed) for t, armed, _ in both if t >= t_fault)
    disarmed = next(t for t, armed in hb if not armed)
    return max(t for t, armed in hb if armed and t < disarmed) - t_fault


def assert_the_daemon_stood_by(report: dict[str, Any], fault: str, since_s: float) -> None:
    """The daemon (after a kill: the one systemd restarted) sent nothing that reaches the
    motors, no arm or disarm and no mode change from ``since_s`` after the fault until the
    autopilot disarmed, and ended ready: it left the vehicle to the autopilot's landing."""
    rec = fault_record(report, fault)
    until = armed_span_after_fault(rec)
    sent = [m for m in rec["daemon_sent"] if since_s <= m[0] < until]
    assert [m for m in sent if m[1] in COMMANDS] == [], sent[:5]
    assert [m for m in sent if m[2] in (ARM_DISARM, SET_MODE)] == [], sent
    assert rec["states"][-1][1] in ("ready", "disarmed"), rec["states"]


def assert_the_restarted_daemon_waited(rec: dict[str, Any]) -> None:
    """A daemon started against the vehicle in the autopilot's failover: while it flew, the
    daemon was connecting or connected, saying the autopilot is armed without it."""
    flying = [s for s in rec["states"] if s[0] <= armed_span_after_fault(rec)]
    assert flying and {s[1] for s in flying} <= {"disconnected", "connected"}, flying
    assert any(s[1] == "connected" and "not by this daemon" in s[2] for s in flying), flying


# From when after each fault the daemon must send nothing: a killed one at once (the one
# systemd restarts starts later); a frozen one once it wakes; a cut-off one after its
# telemetry timeout (the shipped 0.1 s, which the tier flies), until which it flies on, into
# the cut link: its last command went 0.097-0.103 s after the cut; bound 1.5 times that.
STANDS_BY_FROM_S = {"kill": 0.0, "stop": FREEZE_S, "cut": 0.15}


def assert_the_daemon_left_the_landing_to_the_autopilot(report: dict[str, Any], fault: str) -> None:
    """After ``fault`` the daemon commanded nothing while the autopilot landed: a restarted
    one waited, saying the autopilot is armed without it; a woken or cut-off one handed over
    (its failsafe record, which outlives the state ``autopilot``: status, polled once a
    second, can miss that state when the landing is quick, as after a 2 s freeze)."""
    rec = fault_record(report, fault)
    assert_the_daemon_stood_by(report, fault, since_s=STANDS_BY_FROM_S[fault])
    if fault == "kill":
        assert_the_restarted_daemon_waited(rec)
        return
    fs = rec["last_failsafe"]
    assert fs != rec["failsafe_before"] and fs["action"] == "handover", (fs, rec["failsafe_before"])
