"""Record what the real firmware answers, as fixtures the simulated peer is held against.

    .venv/bin/python scripts/record_firmware.py [--autopilot ardupilot|px4] [--out DIR]

For each autopilot (its SITL from QUADCTL_ARDUCOPTER_SITL / QUADCTL_PX4_SITL), in a
loopback-only network namespace of its own: the firmware starts with fresh defaults (the
shipped parameter files are *not* loaded: the defaults are what the sim must know), and on
the companion's link it records

* every parameter the audit reads for each profile of that autopilot: its MAV_PARAM_TYPE,
  the raw float of PARAM_VALUE and the value decoded by the autopilot's encoding (None:
  the firmware does not have it);
* the COMMAND_ACK results of SET_MESSAGE_INTERVAL for HEARTBEAT (4 Hz), ATTITUDE and
  LOCAL_POSITION_NED (250 Hz), as the daemon asks them;
* the HEARTBEAT's autopilot and type fields, and the rates HEARTBEAT, ATTITUDE and
  LOCAL_POSITION_NED then come at;
* once its pre-arm checks pass (SYS_STATUS), the mode it shows, and the COMMAND_ACK result,
  STATUSTEXTs, PX4 EVENTs and resulting mode of the refusals the daemon can meet: a mode
  the autopilot does not have, an arm in a mode that may not arm, and for PX4 OFFBOARD and
  an arm without a setpoint stream.

``tests/test_firmware_fixtures.py`` asks the built-in sim the same and compares.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from quadctl.autopilot.audit import _guided_params, _px4_params, required_params  # noqa: E402
from quadctl.config import load_config  # noqa: E402
from quadctl.mavlink import px4_events  # noqa: E402
from quadctl.mavlink.link import REREQUEST_FRACTION  # noqa: E402
from quadctl.mavlink.param_protocol import decode_param, encodes_bytewise  # noqa: E402
from quadctl.sim import sitl  # noqa: E402

OUT = REPO / "tests" / "data" / "firmware"
INTERVALS = (("HEARTBEAT", 4.0), ("ATTITUDE", 250.0), ("LOCAL_POSITION_NED", 250.0))


def audited_names(autopilot: str) -> list[str]:
    """What the audit reads of this autopilot, for every profile it flies."""
    if autopilot == "px4":
        return [*_px4_params(), *(f"PWM_MAIN_{k}{n}" for n in range(1, 5) for k in ("MIN", "MAX"))]
    config = load_config(REPO / "config" / "s500.yaml")
    names = required_params(config) + _guided_params()
    return list(dict.fromkeys([*names, "MAV_GCS_SYSID", "SYSID_MYGCS", "BRD_SAFETY_DEFLT"]))


def record(
    autopilot: str,
    url: str,
    names: list[str],
    read_tries: int = 10,
    settle_s: float | None = None,
) -> dict[str, Any]:
    """On ``url`` (the companion's link to a running firmware or sim): what it answers.

    ``read_tries`` reads of a parameter before it counts as absent, and up to ``settle_s``
    (RATE_SETTLE_S) for the streams to reach their rates: a firmware still booting needs
    both; the built-in sim answers a read within milliseconds and streams at its rate from
    the first request, so its test asks with fewer."""
    from pymavlink import mavutil

    sysid = 1 if autopilot == "px4" else 255
    conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=191,
                                      dialect="ardupilotmega")  # fmt: skip
    try:
        # A companion's heartbeat first: a UDP peer learns where to send from it.
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # fmt: skip
        hb = conn.wait_heartbeat(timeout=60)
        if hb is None:
            raise RuntimeError(f"no heartbeat on {url}")
        bytewise = encodes_bytewise(int(hb.autopilot))
        params: dict[str, Any] = {}
        for name in names:
            got = None
            for _ in range(read_tries):
                conn.mav.param_request_read_send(conn.target_system, 1, name.encode(), -1)
                msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.3)
                while msg is not None and str(msg.param_id).rstrip("\x00") != name:
                    msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.3)
                if msg is not None:
                    ptype = int(msg.param_type)
                    value = decode_param(msg.param_value, ptype, bytewise)
                    got = {"type": ptype, "raw": float(msg.param_value), "value": value}
                    break
            params[name] = got
        acks = ask_intervals(conn)
        settle = RATE_SETTLE_S if settle_s is None else settle_s
        return {"heartbeat": {"autopilot": int(hb.autopilot), "type": int(hb.type)},
                "params": params, "set_message_interval": acks,
                "refusals": refusals(conn, autopilot), "rates_hz": rates(conn, settle)}  # fmt: skip
    finally:
        conn.close()


RATE_WINDOW_S = 4.0
RATE_SETTLE_S = 20.0
REFUSAL_WAIT_S = 1.5  # both autopilots answer a command within a few ms; texts follow it


def ask_intervals(conn: Any, only: list[str] | None = None) -> dict[str, int | None]:
    """SET_MESSAGE_INTERVAL for each of the daemon's streams, as it asks: the ACK results."""
    from pymavlink import mavutil

    acks: dict[str, int | None] = {}
    for name, hz in INTERVALS:
        if only is not None and name not in only:
            continue
        msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}")
        result = None
        for _ in range(5):
            conn.mav.command_long_send(conn.target_system, 1,
                                       mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       msg_id, 1e6 / hz, 0, 0, 0, 0, 0)  # fmt: skip
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
            if ack is not None and ack.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                result = int(ack.result)
                break
        acks[name] = result
    return acks


def _count(conn: Any, seconds: float) -> dict[str, float]:
    """Each stream's rate over ``seconds`` of reading (every message read as it comes: a
    pause in reading would count the socket's backlog as rate)."""
    names = [name for name, _ in INTERVALS]
    counts = dict.fromkeys(names, 0)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = conn.recv_match(type=names, blocking=True, timeout=0.05)
        if msg is not None and msg.get_srcComponent() == 1:
            counts[msg.get_type()] += 1
    return {name: n / seconds for name, n in counts.items()}


def rates(conn: Any, settle_s: float) -> dict[str, float]:
    """How often each of the daemon's streams comes once the estimator is up, asked as the
    daemon asks: every second, a stream under REREQUEST_FRACTION of its rate is asked again
    (ArduCopter has no LOCAL_POSITION_NED before its EKF origin is set). Up to
    ``settle_s`` of that, then RATE_WINDOW_S counted."""
    wanted = dict(INTERVALS)
    end = time.monotonic() + settle_s
    while time.monotonic() < end:
        short = [n for n, hz in _count(conn, 1.0).items() if hz < REREQUEST_FRACTION * wanted[n]]
        if not [n for n in short if n != "HEARTBEAT"]:  # PX4's stays at 1 Hz, asked or not
            break
        ask_intervals(conn, short)
    return {name: round(hz, 1) for name, hz in _count(conn, RATE_WINDOW_S).items()}


def _answer(conn: Any, command: int, *params: float) -> dict[str, Any]:
    """One COMMAND_LONG: its ACK result, the STATUSTEXTs and PX4 EVENTs that came with it
    (each EVENT as its metadata words it, its raw frame kept for the decoder's test) and
    the mode the heartbeat then shows."""
    while conn.recv_match(blocking=False) is not None:
        pass  # what came before is not this command's answer
    conn.mav.command_long_send(conn.target_system, 1, command, 0,
                               *params, *([0.0] * (7 - len(params))))  # fmt: skip
    result, texts, events, mode = None, [], [], None
    end = time.monotonic() + REFUSAL_WAIT_S
    while time.monotonic() < end:
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        mtype = msg.get_type()
        if mtype == "STATUSTEXT" and msg.get_srcComponent() == 1:
            texts.append(str(msg.text).rstrip("\x00"))
        elif mtype == "COMMAND_ACK" and msg.command == command and result is None:
            result = int(msg.result)
        elif mtype == "HEARTBEAT" and result is not None and msg.get_srcComponent() == 1:
            mode = int(msg.custom_mode)
        elif mtype == f"UNKNOWN_{px4_events.EVENT_MSG_ID}":
            event = px4_events.parse_frame(bytes(msg.data))
            if event is not None and event.component_id == 1:
                events.append({"text": px4_events.describe(event), "level": event.level,
                               "frame": bytes(msg.data).hex()})  # fmt: skip
    return {"ack": result, "texts": texts, "events": events, "mode_after": mode}


def _mode(conn: Any) -> int | None:
    """The custom mode the autopilot's next heartbeat shows."""
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None and msg.get_srcComponent() == 1:
            return int(msg.custom_mode)
    return None


def _wait_prearm(conn: Any, timeout_s: float = 90.0) -> None:
    from pymavlink import mavutil

    mav = mavutil.mavlink
    bit = mav.MAV_SYS_STATUS_PREARM_CHECK
    conn.mav.command_long_send(conn.target_system, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                               mav.MAVLINK_MSG_ID_SYS_STATUS, 5e5, 0, 0, 0, 0, 0)  # fmt: skip
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=1.0)
        if msg is not None and msg.onboard_control_sensors_health & bit:
            return
    raise RuntimeError(f"the pre-arm checks did not pass within {timeout_s:.0f} s")


def refusals(conn: Any, autopilot: str) -> dict[str, dict[str, Any]]:
    """The refusals the daemon meets, disarmed, once the pre-arm checks pass; then back to
    the pilot's everyday mode (Position, STABILIZE), whose ACK is ``mode_change``."""
    from pymavlink import mavutil

    from quadctl.autopilot import ardupilot_facts, px4_facts
    from quadctl.sim import px4

    mav = mavutil.mavlink
    custom = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def set_mode(mode: int) -> dict[str, Any]:
        if autopilot == "px4":  # DO_SET_MODE(base, main, sub), as the daemon sends it
            return _answer(conn, mav.MAV_CMD_DO_SET_MODE, custom, (mode >> 16) & 0xFF, mode >> 24)
        return _answer(conn, mav.MAV_CMD_DO_SET_MODE, custom, mode)

    def arm() -> dict[str, Any]:
        return _answer(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    _wait_prearm(conn)
    out: dict[str, dict[str, Any]] = {"ready": {"mode_after": _mode(conn)}}
    if autopilot == "px4":
        everyday = px4.POSCTL
        out["mode_unknown"] = set_mode(px4_facts.custom_mode(15))
        out["offboard_without_a_stream"] = set_mode(px4_facts.OFFBOARD)
        out["arm_in_offboard_without_a_stream"] = arm()
        set_mode(px4.LAND)
        out["arm_in_land"] = arm()
    else:
        everyday = 0  # STABILIZE
        out["mode_unknown"] = set_mode(99)
        set_mode(ardupilot_facts.LAND)
        out["arm_in_land"] = arm()
    if any(c["ack"] == mav.MAV_RESULT_ACCEPTED for k, c in out.items() if k.startswith("arm")):
        _answer(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # not a refusal after all
    out["arm_in_land"]["mode_change"] = set_mode(everyday)["ack"]
    return out


def inside(autopilot: str, out: Path) -> None:
    firmware = sitl.start(autopilot)
    try:
        url = firmware.daemon_url  # the companion's link (ArduCopter starts on its first client)
        time.sleep(5.0)  # the parameters are there from the start; let the link settle
        data = record(autopilot, url, audited_names(autopilot))
        data["firmware"] = str(sitl.binary_for(autopilot))
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{autopilot}.json"
        path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        print(f"{autopilot}: {path}")
    finally:
        firmware.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--autopilot", choices=sitl.AUTOPILOTS, action="append")
    parser.add_argument("--out", default=str(OUT), help="default tests/data/firmware")
    parser.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    which = args.autopilot or list(sitl.AUTOPILOTS)
    if args.inside:
        for autopilot in which:
            inside(autopilot, Path(args.out))
        return 0
    code = 0
    for autopilot in which:
        if sitl.binary_for(autopilot) is None:
            print(sitl.missing_reason(autopilot), file=sys.stderr)
            code = 2
            continue
        argv = sitl.netns_command([sys.executable, __file__, "--inside", "--autopilot",
                                   autopilot, "--out", args.out])  # fmt: skip
        code = max(code, subprocess.call(argv, env=dict(os.environ)))
    return code


if __name__ == "__main__":
    sys.exit(main())
