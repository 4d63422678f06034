"""The simulated autopilots' attitude-target rules over real UDP (pymavlink's mavutil as the
companion), and the daemon flying px4-offboard end to end."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from quadctl.autopilot.ardupilot_facts import MOTOR_START_S as ARDUCOPTER_MOTOR_START_S
from quadctl.autopilot.px4_facts import OFFBOARD
from quadctl.mavlink import px4_events
from quadctl.recorder import read_log
from quadctl.sim import px4
from tests.conftest import AUTOPILOT_PARAMS, PX4_PARAMS
from tests.rig import rig, write_config
from tests.simproc import sim_process

MAV = mavutil.mavlink
GUIDED_PARM = AUTOPILOT_PARAMS.parent / "quadctl-guided.parm"
LEVEL_EAST = [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]  # NED q of level, facing east


def connect(port: int, sysid: int) -> Any:
    m = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=191
    )
    m.mav.heartbeat_send(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert m.wait_heartbeat(timeout=5) is not None
    return m


def wait_for(m: Any, mtype: str, cond=lambda msg: True, timeout: float = 5.0, keep=None) -> Any:  # type: ignore[no-untyped-def]
    """The first ``mtype`` message meeting ``cond``; ``keep()`` runs between reads (a stream)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if keep is not None:
            keep()
        msg = m.recv_match(type=mtype, blocking=True, timeout=0.02)
        if msg is not None and cond(msg):
            return msg
    return None


def setpoint(m: Any, thrust: float, target_system: int = 1) -> None:
    m.mav.set_attitude_target_send(0, target_system, 1, 0, LEVEL_EAST, 0.0, 0.0, 0.0, thrust)


def ack(m: Any, command: int, keep=None) -> int:  # type: ignore[no-untyped-def]
    msg = wait_for(m, "COMMAND_ACK", lambda a: a.command == command, keep=keep)
    assert msg is not None, f"no COMMAND_ACK for {command}"
    return int(msg.result)


def arm(m: Any, keep=None) -> int:  # type: ignore[no-untyped-def]
    """Arm, retrying while the sim's EKF settles (1 s)."""
    deadline = time.monotonic() + 10
    while True:
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        result = ack(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM, keep)
        if result == MAV.MAV_RESULT_ACCEPTED or time.monotonic() > deadline:
            return result
        wait_for(m, "HEARTBEAT", timeout=0.5, keep=keep)


@pytest.fixture
def px4_sim() -> Iterator[int]:
    with sim_process("--autopilot", "px4") as (port,):
        yield port


def test_px4_heartbeat_says_px4_in_hold_as_px4_sih_boots_without_rc(px4_sim: int) -> None:
    m = connect(px4_sim, 1)
    hb = wait_for(m, "HEARTBEAT", lambda h: h.get_srcSystem() == 1)
    assert hb.autopilot == MAV.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == px4.HOLD == 4 << 16 | 3 << 24


def test_px4_streams_its_land_detector_on_the_ground_at_5_hz(px4_sim: int) -> None:
    """EXTENDED_SYS_STATE, as PX4 sends an onboard link: on the ground while disarmed."""
    m = connect(px4_sim, 1)
    first = wait_for(m, "EXTENDED_SYS_STATE")
    assert first is not None and first.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND
    t0, count = time.monotonic(), 0
    while time.monotonic() - t0 < 2.0:
        count += wait_for(m, "EXTENDED_SYS_STATE", timeout=0.5) is not None
    assert 5 <= count <= 15, count  # a 5 Hz stream over 2 s: not silence, not a flood


def _event_texts(m: Any, timeout: float = 1.0, keep=None) -> list[str]:  # type: ignore[no-untyped-def]
    """The PX4 EVENTs (pymavlink's UNKNOWN_410) that come within ``timeout``, as text."""
    texts = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = wait_for(m, "UNKNOWN_410", timeout=deadline - time.monotonic(), keep=keep)
        event = None if msg is None else px4_events.parse_frame(bytes(msg.data))
        if event is not None:
            texts.append(px4_events.describe(event))
    return texts


def test_offboard_without_a_stream_is_granted_disarmed_and_the_arm_refused_as_px4_does(
    px4_sim: int,
) -> None:
    """PX4 1.15 (tests/data/firmware/px4.json): disarmed, OFFBOARD is granted with no
    setpoint stream; the arm is then refused TEMPORARILY_REJECTED, with PX4's EVENT
    and no STATUSTEXT. Setpoints for another vehicle are not this one's stream; a stream
    of our own is, and the arm goes."""
    m = connect(px4_sim, 1)
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    assert ack(m, MAV.MAV_CMD_DO_SET_MODE) == MAV.MAV_RESULT_ACCEPTED
    assert wait_for(m, "HEARTBEAT", lambda h: h.custom_mode == OFFBOARD)
    other = lambda: setpoint(m, 0.0, target_system=7)  # noqa: E731
    wait_for(m, "HEARTBEAT", timeout=1.2, keep=other)  # past the sim's EKF settling (1 s)
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM, keep=other) == (
        MAV.MAV_RESULT_TEMPORARILY_REJECTED
    )
    assert "Arming denied: Resolve system health failures first" in _event_texts(m, keep=other)
    assert wait_for(m, "STATUSTEXT", timeout=0.3) is None
    # A stream of our own (every read, ~50 Hz) for 0.4 s: the arm is accepted.
    stream = lambda: setpoint(m, 0.0)  # noqa: E731
    wait_for(m, "HEARTBEAT", timeout=0.4, keep=stream)
    assert arm(m, keep=stream) == MAV.MAV_RESULT_ACCEPTED


def test_armed_offboard_needs_the_stream(px4_sim: int) -> None:
    """Armed (in POSCTL), OFFBOARD without a stream is refused with PX4's EVENT."""
    m = connect(px4_sim, 1)
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)
    assert ack(m, MAV.MAV_CMD_DO_SET_MODE) == MAV.MAV_RESULT_ACCEPTED
    assert arm(m) == MAV.MAV_RESULT_ACCEPTED
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    assert ack(m, MAV.MAV_CMD_DO_SET_MODE) == MAV.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Switching to mode 'Offboard' is currently not possible" in _event_texts(m)
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
    assert ack(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM) == MAV.MAV_RESULT_ACCEPTED


def test_setpoint_loss_in_offboard_starts_px4s_own_failsafe(px4_sim: int) -> None:
    m = connect(px4_sim, 1)
    stream = lambda: setpoint(m, 0.0)  # noqa: E731
    wait_for(m, "HEARTBEAT", timeout=0.4, keep=stream)
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    assert ack(m, MAV.MAV_CMD_DO_SET_MODE, keep=stream) == MAV.MAV_RESULT_ACCEPTED
    assert arm(m, keep=stream) == MAV.MAV_RESULT_ACCEPTED
    t_stop = time.monotonic()  # the companion goes silent
    text = wait_for(m, "STATUSTEXT", lambda t: "Failsafe" in t.text, timeout=5.0)
    assert text is not None
    hb = wait_for(m, "HEARTBEAT", lambda h: h.custom_mode != OFFBOARD, timeout=3.0)
    # COM_OBL_RC_ACT 0: Position mode, still armed; not before COM_OF_LOSS_T (1 s).
    assert hb.custom_mode == px4.POSCTL
    assert hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    assert time.monotonic() - t_stop >= 1.0


def test_ardupilot_takes_attitude_targets_only_in_guided_and_thrust_as_climb_rate_by_default() -> (
    None
):
    with sim_process() as (port,):
        m = connect(port, 255)
        m.mav.request_data_stream_send(1, 1, 0, 10, 1)
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000, 0, 0, 0, 0, 0)  # fmt: skip
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 20, 0, 0, 0, 0, 0)
        assert ack(m, MAV.MAV_CMD_DO_SET_MODE) == MAV.MAV_RESULT_ACCEPTED
        climb = lambda: setpoint(m, 0.7)  # noqa: E731  (without GUID_OPTIONS bit 3: +1 m/s)
        assert arm(m, keep=climb) == MAV.MAV_RESULT_ACCEPTED
        up = wait_for(m, "LOCAL_POSITION_NED", lambda p: p.vz < -0.8, keep=climb, timeout=5.0)
        assert up is not None, "thrust 0.7 should climb at (0.7 - 0.5) * 2 * 2.5 m/s"
        hold = lambda: setpoint(m, 0.5)  # noqa: E731  (0.5: climb rate 0)
        assert wait_for(m, "LOCAL_POSITION_NED", lambda p: abs(p.vz) < 0.1 and p.z < -0.3,
                        keep=hold, timeout=5.0) is not None  # fmt: skip


def test_guided_timeout_levels_and_holds_altitude() -> None:
    """ArduPilot's own rule, without the failover script (which lands long before)."""
    with sim_process("--params", str(GUIDED_PARM), "--no-failover-script") as (port,):
        m = connect(port, 255)
        m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 0.5, MAV.MAV_PARAM_TYPE_REAL32)
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000, 0, 0, 0, 0, 0)  # fmt: skip
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 20, 0, 0, 0, 0, 0)
        assert ack(m, MAV.MAV_CMD_DO_SET_MODE) == MAV.MAV_RESULT_ACCEPTED
        lift = lambda: setpoint(m, 0.75)  # noqa: E731  (thrust as thrust: above hover, ~0.6)
        assert arm(m, keep=lift) == MAV.MAV_RESULT_ACCEPTED
        assert wait_for(m, "LOCAL_POSITION_NED", lambda p: p.z < -1.0, keep=lift, timeout=6.0)
        # Silence: after GUID_TIMEOUT (0.5 s) ArduPilot levels and holds its altitude by
        # itself (climb rate 0); the vehicle, climbing then, comes back to it and stays.
        t_silent = time.monotonic()
        samples = []
        while time.monotonic() - t_silent < 7.0:
            msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
            if msg is not None:
                samples.append((time.monotonic() - t_silent, msg.z, msg.vz))
        tail = [(z, vz) for t, z, vz in samples if t > 5.5]
        assert len(tail) > 10
        # Settled: still in the air, vertical speed under 0.15 m/s, altitude within 10 cm.
        assert all(z < -0.5 and abs(vz) < 0.15 for z, vz in tail), tail
        assert max(z for z, _ in tail) - min(z for z, _ in tail) < 0.1, tail


def test_with_the_failover_script_a_silent_companion_is_landed_and_disarmed() -> None:
    """The same silence with quadctl_failover.lua on the SD card (the shipped set-up): LAND
    0.3 s after the last setpoint, a descent at LAND_SPEED, a disarm on the ground."""
    with sim_process("--params", str(GUIDED_PARM)) as (port,):
        m = connect(port, 255)
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000, 0, 0, 0, 0, 0)  # fmt: skip
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 1, 20, 0, 0, 0, 0, 0)
        assert ack(m, MAV.MAV_CMD_DO_SET_MODE) == MAV.MAV_RESULT_ACCEPTED
        lift = lambda: setpoint(m, 0.75)  # noqa: E731
        assert arm(m, keep=lift) == MAV.MAV_RESULT_ACCEPTED
        assert wait_for(m, "LOCAL_POSITION_NED", lambda p: p.z < -1.0, keep=lift, timeout=6.0)
        t_silent = time.monotonic()
        said = wait_for(m, "STATUSTEXT", lambda t: "companion silent" in t.text, timeout=2.0)
        assert said is not None and said.text.endswith("ms: LAND")
        assert 0.25 < time.monotonic() - t_silent < 0.6
        land = wait_for(m, "HEARTBEAT", lambda h: h.get_srcSystem() == 1, timeout=2.0)
        assert land.custom_mode == 9 and land.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
        near_ground = []  # down speed within 0.3 m of the ground (NED: z down, 0 at start)
        disarmed = None
        while time.monotonic() - t_silent < 12.0 and disarmed is None:
            msg = m.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "LOCAL_POSITION_NED":
                if msg.z > -0.3:
                    near_ground.append(msg.vz)
            elif not msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED:
                disarmed = time.monotonic() - t_silent
        assert disarmed is not None, "not disarmed 12 s after the companion went silent"
        # LAND_SPEED 0.5 m/s: the stand-in for ArduPilot's descent has settled on it by the
        # ground after taking over a climbing vehicle (it overshoots to ~1.1 m/s up high).
        assert near_ground and max(near_ground) < 0.7, near_ground


@pytest.mark.parametrize(
    ("profile", "system_id", "sim_args", "params", "mode"),
    [
        ("px4-offboard", 1, ("--autopilot", "px4"), PX4_PARAMS, "Offboard (0x60000)"),
        ("ardupilot-guided", 255, (), GUIDED_PARM, "GUIDED_NOGPS (20)"),
    ],
)
def test_daemon_flies_an_attitude_target_profile_end_to_end(  # type: ignore[no-untyped-def]
    tmp_path: Path, profile, system_id, sim_args, params, mode
) -> None:
    """Mode entry (PX4: the stream first, then OFFBOARD), arm, take off, hold, land,
    disarm; the log says what went out and with which gains."""
    cfg = write_config(tmp_path, link__profile=profile, link__system_id=system_id)
    with rig(tmp_path, *sim_args, config=cfg, params=params) as r:
        log = str(r.arm()["log"])
        takeoff = r.ok("takeoff", alt_m=0.5)
        r.wait_state({"hold"}, 15.0)
        if profile == "ardupilot-guided":
            # ArduCopter (and the sim as it) starts its motors 2.5 s after the arm: a take-off
            # asked at once waits for them, so the climb is not wound up against the ground.
            assert 1.0 < takeoff["waited_s"] <= ARDUCOPTER_MOTOR_START_S, takeoff
        else:
            assert takeoff["waited_s"] == 0.0, takeoff
        status = r.call("status")
        assert status["state"] == "hold"
        assert abs(status["position_m"][2] - 0.5) < 0.1, status
        r.ok("land")
        r.wait_state({"disarmed", "ready", "connected"}, 20.0)
    flight = read_log(log)
    texts = [str(e.get("message", "")) for e in flight.topic("/events")]
    assert any(f"autopilot in {mode}" in t for t in texts), texts
    assert not [e for e in flight.topic("/events") if e.get("kind") == "failsafe"]
    assert flight.metadata["quadctl"]["profile"] == profile
    # The gains flown are the profile's (attitude_target_gains), and the log says so.
    k2 = [8.0, 8.0, 12.0] if profile == "px4-offboard" else [6.0, 6.0, 12.0]
    assert json.loads(flight.metadata["gains"]["k2"]) == k2


def test_daemon_refuses_to_arm_guided_on_an_autopilot_not_set_up_for_it(tmp_path: Path) -> None:
    """ArduCopter's defaults read the target's thrust as a climb rate: the audit says so."""
    cfg = write_config(tmp_path, link__profile="ardupilot-guided")
    no_thrust = GUIDED_PARM.read_text().replace("GUID_OPTIONS 8", "GUID_OPTIONS 0")
    (tmp_path / "no-thrust.parm").write_text(no_thrust)
    with rig(tmp_path, config=cfg, params=tmp_path / "no-thrust.parm") as r:
        r.wait_state({"ready"}, 20.0)
        reply = r.call("arm")
        assert not reply["ok"]
        assert "GUID_OPTIONS" in reply["error"] and "climb rate" in reply["error"], reply
        assert not r.sim_armed()


def test_a_px4_refusal_reaches_the_operator_in_px4s_own_words(tmp_path: Path) -> None:
    """PX4 says why it will not arm in an EVENT, not a STATUSTEXT (px4_events): the daemon
    decodes it, and `arm`'s refusal carries it (here the battery below PX4's arming
    voltage, which the sim's PX4 checks)."""
    cfg = write_config(tmp_path, link__profile="px4-offboard", link__system_id=1)
    with rig(tmp_path, "--autopilot", "px4", "--battery", "0.01", config=cfg,
             params=PX4_PARAMS) as r:  # fmt: skip
        r.wait_state({"ready"}, 20.0)
        time.sleep(1.0)  # past the sim's EKF settling: the battery is then the one reason
        reply = r.call("arm")
        assert not reply["ok"]
        assert reply["error"] == (
            "autopilot refused to arm (MAV_RESULT 1): "
            "Arming denied: Resolve system health failures first"
        ), reply
        status = r.call("status")
        assert status["state"] == "ready" and status["link"]["counters"]["unknown"] == 0, status
