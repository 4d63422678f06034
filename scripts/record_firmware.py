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
* the HEARTBEAT's autopilot and type fields.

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

from quadctl import sitl  # noqa: E402
from quadctl.audit import _guided_params, _px4_params, required_params  # noqa: E402
from quadctl.config import load_config  # noqa: E402
from quadctl.mavlink.params import decode_param, encodes_bytewise  # noqa: E402

OUT = REPO / "tests" / "data" / "firmware"
INTERVALS = (("HEARTBEAT", 4.0), ("ATTITUDE", 250.0), ("LOCAL_POSITION_NED", 250.0))


def audited_names(autopilot: str) -> list[str]:
    """What the audit reads of this autopilot, for every profile it flies."""
    if autopilot == "px4":
        return [*_px4_params(), *(f"PWM_MAIN_{k}{n}" for n in range(1, 5) for k in ("MIN", "MAX"))]
    config = load_config(REPO / "config" / "s500.yaml")
    names = required_params(config) + _guided_params()
    return list(dict.fromkeys([*names, "MAV_GCS_SYSID", "SYSID_MYGCS", "BRD_SAFETY_DEFLT"]))


def record(autopilot: str, url: str, names: list[str]) -> dict[str, Any]:
    """On ``url`` (the companion's link to a running firmware or sim): what it answers."""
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
            for _ in range(10):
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
        acks: dict[str, int | None] = {}
        for name, hz in INTERVALS:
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
        return {"heartbeat": {"autopilot": int(hb.autopilot), "type": int(hb.type)},
                "params": params, "set_message_interval": acks}  # fmt: skip
    finally:
        conn.close()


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
