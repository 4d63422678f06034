"""The simulated ArduPilot peer, driven by pymavlink's own mavutil client over real UDP.

None of quadctl's link code is used here: these tests pin the peer's behaviour to what a
standard MAVLink client sees from ArduPilot.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from quadctl.autopilot.failover import REPORT_NAME, SCRIPT_VERSION
from tests.conftest import AUTOPILOT_PARAMS
from tests.simproc import sim_process

MAV = mavutil.mavlink
# ArduPilot's RC override rules are pinned on RC passthrough of RC 9..12 on outputs 1..4.
RC_PASSTHROUGH = ("--params", str(Path(__file__).parent / "data" / "rcin-passthrough.parm"))
SHIPPED = ("--params", str(AUTOPILOT_PARAMS))


def connect(port: int, sysid: int = 255) -> Any:
    m = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190
    )
    m.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert m.wait_heartbeat(timeout=5) is not None
    return m


def wait_for(m: Any, mtype: str, cond=lambda msg: True, timeout: float = 3.0) -> Any:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = m.recv_match(type=mtype, blocking=True, timeout=0.2)
        if msg is not None and cond(msg):
            return msg
    return None


def command(m: Any, cmd: int, *params: float) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait_for(m, "COMMAND_ACK", lambda a: a.command == cmd)


def servo_outputs(m: Any) -> list[int]:
    msg = wait_for(m, "SERVO_OUTPUT_RAW")
    assert msg is not None
    return [msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw]


_TOKENS = itertools.count(1_000_001)


def outputs_now(m: Any) -> list[int]:
    """SERVO1..4 once the peer has handled everything ``m`` sent before: a TIMESYNC it
    answers in turn (one socket, read in order), then its next SERVO_OUTPUT_RAW, made
    after that (the peer computes its outputs as it reports them)."""
    token = next(_TOKENS)
    m.mav.timesync_send(0, token)
    assert wait_for(m, "TIMESYNC", lambda t: t.ts1 == token) is not None
    return servo_outputs(m)


def override(m: Any, values: list[int], first: int = 9) -> None:
    """Override RC ``first``.. (quadctl's motor channels 9..12 by default)."""
    chans = [65535] * 18
    chans[first - 1 : first - 1 + len(values)] = values
    m.mav.rc_channels_override_send(1, 1, *chans)


@pytest.fixture(scope="module")
def sim() -> Iterator[int]:
    with sim_process("--ekf-settle", "0", *RC_PASSTHROUGH) as ports:
        yield ports[0]


def test_heartbeat_is_an_ardupilot_quadrotor(sim: int) -> None:
    m = connect(sim)
    hb = wait_for(m, "HEARTBEAT")
    assert hb.type == MAV.MAV_TYPE_QUADROTOR
    assert hb.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.get_srcSystem() == 1


def test_arm_mode_and_disarm_are_acked(sim: int) -> None:
    m = connect(sim)
    ack = command(m, MAV.MAV_CMD_DO_SET_MODE, 1, 4)  # GUIDED
    assert ack.result == MAV.MAV_RESULT_ACCEPTED and ack.target_system == 255
    assert wait_for(m, "HEARTBEAT", lambda h: h.custom_mode == 4) is not None
    assert (
        command(m, MAV.MAV_CMD_DO_SET_MODE, 1, 77).result == MAV.MAV_RESULT_FAILED
    )  # no such mode
    m.mav.set_mode_send(1, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)  # STABILIZE by SET_MODE
    ack = wait_for(m, "COMMAND_ACK", lambda a: a.command == MAV.MAVLINK_MSG_ID_SET_MODE)
    assert ack is not None and ack.result == MAV.MAV_RESULT_ACCEPTED
    assert command(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == MAV.MAV_RESULT_ACCEPTED
    assert (
        wait_for(m, "HEARTBEAT", lambda h: h.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    )
    assert command(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == MAV.MAV_RESULT_ACCEPTED
    assert (
        wait_for(m, "HEARTBEAT", lambda h: not h.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        is not None
    )
    assert command(m, 31999).result == MAV.MAV_RESULT_UNSUPPORTED


def test_requested_250hz_attitude_stream_arrives_within_10_percent(sim: int) -> None:
    m = connect(sim)
    assert (
        command(m, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 4000).result == 0
    )
    wait_for(m, "ATTITUDE")
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 3.0:
        if m.recv_match(type="ATTITUDE", blocking=True, timeout=0.5) is not None:
            n += 1
    rate = n / (time.monotonic() - t0)
    assert 225 <= rate <= 275, rate
    # faster than the autopilot's loop allows is refused, like ArduPilot
    assert command(
        m, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 1000
    ).result == (MAV.MAV_RESULT_DENIED)
    command(m, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 0)


def test_overrides_from_a_wrong_system_id_are_ignored(sim: int) -> None:
    stranger = connect(sim, sysid=200)
    before = outputs_now(stranger)
    override(stranger, [1300, 1300, 1300, 1300])
    assert outputs_now(stranger) == before != [1300] * 4
    gcs = connect(sim)
    # The shipped RC_OVERRIDE_TIME (1 s) would expire channels 9, 11, 12 while a busy
    # machine delays the reads below: this test is about who may override, not expiry.
    # (The sim is shared by this module's tests: the shipped value is put back after.)
    gcs.mav.param_set_send(1, 1, b"RC_OVERRIDE_TIME", 30.0, MAV.MAV_PARAM_TYPE_REAL32)
    assert wait_for(gcs, "PARAM_VALUE", lambda p: p.param_id == "RC_OVERRIDE_TIME") is not None
    try:
        override(gcs, [1100, 1110, 1120, 1130])
        assert outputs_now(gcs) == [1100, 1110, 1120, 1130]
        override(gcs, [65535, 1200, 65535, 65535])  # UINT16_MAX leaves a channel alone
        assert outputs_now(gcs) == [1100, 1200, 1120, 1130]
        override(gcs, [1000, 1000, 1000, 1000])
    finally:
        gcs.mav.param_set_send(1, 1, b"RC_OVERRIDE_TIME", 1.0, MAV.MAV_PARAM_TYPE_REAL32)
        assert wait_for(gcs, "PARAM_VALUE", lambda p: p.param_id == "RC_OVERRIDE_TIME")


def test_passthrough_follows_overrides_while_disarmed(sim: int) -> None:
    """As on real ArduPilot: RCINn outputs ignore the arming state (autopilot-facts.md)."""
    gcs = connect(sim)
    assert not wait_for(gcs, "HEARTBEAT").base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    override(gcs, [1150, 1150, 1150, 1150])
    assert outputs_now(gcs) == [1150] * 4
    override(gcs, [1000, 1000, 1000, 1000])


def test_parameters_are_listed_and_set(sim: int) -> None:
    m = connect(sim)
    m.mav.param_request_list_send(1, 1)
    seen: dict[str, float] = {}
    count = None
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and (count is None or len(seen) < count):
        msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if msg is not None:
            seen[msg.param_id] = msg.param_value
            count = msg.param_count
    assert count is not None and len(seen) == count
    # ArduCopter 4.7's names and defaults, with the RC passthrough file loaded over them
    assert seen["MAV_GCS_SYSID"] == 255 and seen["DISARM_DELAY"] == 0
    assert seen["RC_OVERRIDE_TIME"] == 1 and seen["FS_THR_ENABLE"] == 1
    assert [seen[f"SERVO{i}_FUNCTION"] for i in range(1, 9)] == [59, 60, 61, 62, 33, 34, 35, 36]
    m.mav.param_set_send(1, 1, b"SIM_WIND_SPD", 2.5, MAV.MAV_PARAM_TYPE_REAL32)
    echo = wait_for(m, "PARAM_VALUE", lambda p: p.param_id == "SIM_WIND_SPD")
    assert echo is not None and echo.param_value == 2.5
    m.mav.param_request_read_send(1, 1, b"SIM_WIND_SPD", -1)
    assert wait_for(m, "PARAM_VALUE", lambda p: p.param_id == "SIM_WIND_SPD").param_value == 2.5
    m.mav.param_set_send(1, 1, b"SIM_WIND_SPD", 0.0, MAV.MAV_PARAM_TYPE_REAL32)


def test_changed_gcs_sysid_takes_effect_at_once(sim: int) -> None:
    gcs = connect(sim)
    gcs.mav.param_set_send(1, 1, b"MAV_GCS_SYSID", 200, MAV.MAV_PARAM_TYPE_REAL32)
    assert wait_for(gcs, "PARAM_VALUE", lambda p: p.param_id == "MAV_GCS_SYSID").param_value == 200
    try:
        override(gcs, [1250] * 4)  # from 255: now ignored
        assert outputs_now(gcs) != [1250] * 4
        other = connect(sim, sysid=200)
        override(other, [1260] * 4)
        assert outputs_now(other) == [1260] * 4
        override(other, [1000] * 4)
    finally:
        gcs.mav.param_set_send(1, 1, b"MAV_GCS_SYSID", 255, MAV.MAV_PARAM_TYPE_REAL32)
        wait_for(
            gcs, "PARAM_VALUE", lambda p: p.param_id == "MAV_GCS_SYSID" and p.param_value == 255
        )


def test_with_the_shipped_parm_the_script_reports_and_arducopter_ignores_overrides() -> None:
    """The shipped set-up: the ESCs are Motor1..4, ArduPilot ignores RC overrides
    (RC_OPTIONS 34), and the failover script (SCR_ENABLE 1 at boot) reports itself; a
    disarmed vehicle's motors never follow an override, the companion's or anyone's."""
    with sim_process("--ekf-settle", "0", *SHIPPED) as (port,):
        m = connect(port)
        report = wait_for(m, "NAMED_VALUE_FLOAT", lambda v: v.name == REPORT_NAME)
        assert report is not None and report.value == SCRIPT_VERSION
        companion = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=191
        )
        companion.mav.heartbeat_send(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID,
                                     0, 0, 0)  # fmt: skip
        override(companion, [1300] * 4)
        override(m, [1300] * 4)
        outputs_now(companion)  # both overrides handled
        assert outputs_now(m) == [1000] * 4  # MOT_PWM_MIN: disarmed
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0,
                                MAV.MAVLINK_MSG_ID_RC_CHANNELS, 0, 0, 0, 0, 0, 0)  # fmt: skip
        rc = wait_for(m, "RC_CHANNELS")
        assert rc is not None and rc.chan9_raw == 0  # no override recorded: the receiver's


def test_timesync_is_answered(sim: int) -> None:
    m = connect(sim)
    m.mav.timesync_send(0, 123456789)
    reply = wait_for(m, "TIMESYNC", lambda t: t.ts1 == 123456789)
    assert reply is not None and reply.tc1 != 0


def test_override_timeout_falls_back_to_the_receiver_and_is_logged(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """ArduPilot says nothing over MAVLink when overrides expire: the outputs take the
    receiver's channels again (RC 9..12: no signal on an 8-channel receiver, 0 µs)."""
    log = tmp_path / "sim.log"
    with sim_process("--ekf-settle", "0", *RC_PASSTHROUGH, log=log) as (port,):
        m = connect(port)
        m.mav.param_set_send(1, 1, b"RC_OVERRIDE_TIME", 0.5, MAV.MAV_PARAM_TYPE_REAL32)
        assert wait_for(m, "PARAM_VALUE", lambda p: p.param_id == "RC_OVERRIDE_TIME") is not None
        override(m, [1400] * 4)
        assert outputs_now(m) == [1400] * 4
        deadline = time.monotonic() + 3
        while servo_outputs(m) != [0] * 4:
            assert time.monotonic() < deadline
    text = log.read_text()
    assert "RC override timeout (0.5 s) on RC 9, 10, 11, 12: back to the receiver" in text
    assert "RC9 0 us" in text


def test_prearm_failure_is_refused_with_reason_and_force_arms() -> None:
    with sim_process("--ekf-settle", "600") as (port,):
        m = connect(port)
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        text = wait_for(m, "STATUSTEXT", lambda s: s.text.startswith("PreArm"))
        assert text is not None and text.text == "PreArm: EKF attitude is bad"
        ack = wait_for(m, "COMMAND_ACK", lambda a: a.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == MAV.MAV_RESULT_FAILED
        assert (
            command(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196).result == MAV.MAV_RESULT_ACCEPTED
        )


def test_low_battery_refuses_arming() -> None:
    with sim_process("--ekf-settle", "0", "--battery", "0.05") as (port,):
        m = connect(port)
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert wait_for(m, "STATUSTEXT", lambda s: "Battery below minimum" in s.text) is not None


def test_refuse_disarmed_motors_setting_holds_minimum() -> None:
    with sim_process("--ekf-settle", "0", "--refuse-disarmed-motors", *RC_PASSTHROUGH) as (port,):
        m = connect(port)
        override(m, [1300] * 4)
        assert outputs_now(m) == [1000] * 4
        assert command(m, MAV.MAV_CMD_DO_SET_MODE, 1, 9).result == MAV.MAV_RESULT_ACCEPTED  # LAND
        m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert wait_for(m, "STATUSTEXT", lambda s: s.text == "Arm: LAND mode not armable")
        command(m, MAV.MAV_CMD_DO_SET_MODE, 1, 0)
        assert command(m, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == MAV.MAV_RESULT_ACCEPTED
        override(m, [1300] * 4)
        assert outputs_now(m) == [1300] * 4
        override(m, [1000] * 4)


def test_two_endpoints_have_their_own_stream_rates() -> None:
    with sim_process("--ekf-settle", "0", ports=2) as (a, b):
        ma, mb = connect(a), connect(b)
        assert (
            command(ma, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 10000).result
            == 0
        )
        for m in (ma, mb):
            wait_for(m, "ATTITUDE")
        counts = []
        for m in (ma, mb):
            t0, n = time.monotonic(), 0
            while time.monotonic() - t0 < 1.0:
                if m.recv_match(type="ATTITUDE", blocking=True, timeout=0.3) is not None:
                    n += 1
            counts.append(n)
        assert counts[0] >= 80  # 100 Hz asked on endpoint A
        assert counts[1] <= 10  # endpoint B keeps its default 4 Hz (queued ones included)


def test_ground_truth_mcap_and_fixed_latency(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """--truth-mcap writes the true state at 100 Hz; --latency delays every reply."""
    from quadctl.recorder import read_log

    truth = tmp_path / "truth.mcap"
    with sim_process("--ekf-settle", "0", "--latency", "0.05", "--truth-mcap", str(truth)) as (
        port,
    ):
        m = connect(port)
        t0 = time.monotonic()
        m.mav.timesync_send(0, 42)
        assert wait_for(m, "TIMESYNC", lambda t: t.ts1 == 42) is not None
        rtt = time.monotonic() - t0
        # a second of the peer's own clock past this point: 100 truth rows at least
        since_boot_us = wait_for(m, "SERVO_OUTPUT_RAW").time_usec
        assert wait_for(m, "SERVO_OUTPUT_RAW", lambda o: o.time_usec >= since_boot_us + 1_000_000,
                        timeout=10.0) is not None  # fmt: skip
    assert 0.05 <= rtt < 0.2, rtt
    log = read_log(truth)  # the sim finished the file on SIGTERM
    rows = log.topic("/sim/truth")
    assert len(rows) >= 100
    assert rows[-1]["on_ground"] is True and rows[-1]["pos_m"] == [0.0, 0.0, 0.0]
