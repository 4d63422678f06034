"""A flood of hostile MAVLink at 10× the expected rate, through the proxy, in flight."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.recorder import read_log
from tests.faultproxy import Faults
from tests.rig import rig

MAV = mavlink2
EXPECTED_HZ = 500  # ATTITUDE + LOCAL_POSITION_NED at 250 Hz each


def _hostile() -> list[bytes]:
    peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    nan = MAV.MAVLink_attitude_message(1, math.nan, 0, 0, 0, 0, 0).pack(peer)
    huge = MAV.MAVLink_local_position_ned_message(1, 1e30, 0, 0, 0, 0, 0).pack(peer)
    crc = bytearray(MAV.MAVLink_attitude_message(1, 0.5, 0, 0, 0, 0, 0).pack(peer))
    crc[-1] ^= 0xFF
    wrong = MAV.MAVLink_command_long_message(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer)
    return [bytes(nan), bytes(huge), bytes(crc), bytes(wrong), os.urandom(40)]


def test_flood_at_ten_times_the_rate_changes_nothing_in_flight(tmp_path: Path) -> None:
    with rig(tmp_path, faults=Faults()) as r:
        log_path = r.fly_to_hold()
        time.sleep(3.0)
        t_flood = time.time_ns()
        r.proxy.flood(_hostile(), rate_hz=10 * EXPECTED_HZ, seconds=4.0)
        time.sleep(4.0)
        t_end = time.time_ns()
        st = r.call("status")
        assert st["state"] == "hold" and st["failsafe"] is None
        c = st["link"]["counters"]
        assert c["invalid_telemetry"] > 1000 and c["bad_crc"] > 1000 and c["wrong_target"] > 1000
        assert c["bad_data"] > 1000
        assert abs(st["position_m"][2] - 1.0) < 0.05
        r.ok("land")
        r.wait_state({"ready", "disarmed"}, 30)
    assert r.proxy.flooded > 15000
    timing = read_log(log_path).messages["/timing"]
    lat = np.array([(t, m["lateness_s"]) for t, m in timing])
    normal = lat[(lat[:, 0] > t_flood - 2.5e9) & (lat[:, 0] < t_flood), 1]
    flood = lat[(lat[:, 0] > t_flood + 0.5e9) & (lat[:, 0] < t_end), 1]
    p99_normal, p99_flood = np.percentile(normal, 99), np.percentile(flood, 99)
    # Within 2× of normal; 0.2 ms of absolute slack for this VM's own scheduling noise.
    assert p99_flood <= 2 * p99_normal + 0.0002, (p99_normal, p99_flood)
