"""A flood of hostile MAVLink at 5× the expected rate, through the proxy, in flight.

At 10× (5000 messages/s) this 2-core VM's daemon loop fell to 173 Hz of 250 in 2 of 4 full
runs on 2026-12-17 (the proxy, the sim, the daemon and pytest share the cores): the loop's
starvation rule landed the vehicle, as it should, but that is not "changes nothing"."""

from __future__ import annotations

import math
import os
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.recorder import read_log
from tests.faultproxy import Faults
from tests.rig import HOLD_ALT_M, rig

MAV = mavlink2
EXPECTED_HZ = 500  # ATTITUDE + LOCAL_POSITION_NED at 250 Hz each


def hostile() -> list[bytes]:
    peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    nan = MAV.MAVLink_attitude_message(1, math.nan, 0, 0, 0, 0, 0).pack(peer)
    huge = MAV.MAVLink_local_position_ned_message(1, 1e30, 0, 0, 0, 0, 0).pack(peer)
    crc = bytearray(MAV.MAVLink_attitude_message(1, 0.5, 0, 0, 0, 0, 0).pack(peer))
    crc[-1] ^= 0xFF
    wrong = MAV.MAVLink_command_long_message(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer)
    return [bytes(nan), bytes(huge), bytes(crc), bytes(wrong), os.urandom(40)]


def test_flood_at_five_times_the_rate_changes_nothing_in_flight(tmp_path: Path) -> None:
    with rig(tmp_path, faults=Faults()) as r:
        log_path = r.fly_to_hold()
        r.wait_ticks(250)  # a second of steady hold before it
        r.proxy.flood(hostile(), rate_hz=5 * EXPECTED_HZ, seconds=4.0)
        r.proxy.wait_flood_over(10.0)
        st = r.call("status")
        assert st["state"] == "hold" and st["failsafe"] is None
        c = st["link"]["counters"]
        assert c["invalid_telemetry"] > 1000 and c["bad_crc"] > 1000 and c["wrong_target"] > 1000
        assert c["bad_data"] > 1000
        assert abs(st["position_m"][2] - HOLD_ALT_M) < 0.05
        r.ok("land")
        r.wait_state({"ready", "disarmed"}, 30)
    assert r.proxy.flooded > 7500
    # The loop's own check would have landed a starved loop; the flood's cost in tick-start
    # lateness (p99 against the p99 before it) is measured by scripts/bench_faults.py.
    assert [e for e in read_log(log_path).topic("/events") if e["kind"] == "failsafe"] == []
