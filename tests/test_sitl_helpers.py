"""The real-firmware runner's own arithmetic, without a firmware: the motion-capture
bridge's local frame (quadctl.sim.sitl.MocapBridge) and the namespace wrapper."""

from __future__ import annotations

import math

import pytest

from quadctl.sim import sitl


def test_the_mocap_frame_is_north_east_down_from_the_first_truth_sample() -> None:
    bridge = sitl.MocapBridge()
    lat0, lon0, alt0 = 473_977_420, 85_455_940, 488_000  # 1e-7 deg, 1e-7 deg, mm
    assert bridge.ned_m(lat0, lon0, alt0) == (0.0, 0.0, 0.0)
    # 1e-5 deg of latitude is 1.113 m north on the WGS-84 equatorial radius; of longitude,
    # cos(47.4 deg) as much east; 1 m up is -1 m down.
    north, east, down = bridge.ned_m(lat0 + 100, lon0 + 100, alt0 + 1000)
    metre_per_1e5_deg = math.radians(1e-5) * sitl.EARTH_RADIUS_M
    assert north == pytest.approx(metre_per_1e5_deg, rel=1e-9)
    assert east == pytest.approx(metre_per_1e5_deg * math.cos(math.radians(47.397742)), rel=1e-9)
    assert down == pytest.approx(-1.0, abs=1e-9)


def test_the_px4_mocap_parameters_fuse_vision_only() -> None:
    p = {k: v for k, (v, _) in sitl.PX4_MOCAP_PARAMS.items()}
    assert int(p["EKF2_EV_CTRL"]) == 0b1111  # position, height, velocity and yaw from vision
    assert p["EKF2_HGT_REF"] == 3 and p["EKF2_GPS_CTRL"] == 0 and p["EKF2_BARO_CTRL"] == 0
    assert p["EKF2_MAG_TYPE"] == 5
    # SIH 1.15 adds (0.5, 1.7, 1.4) m/s² of noise to each accelerometer sample in flight:
    # at EKF2's default 0.35 the north velocity ran 7-8 cm/s off the truth (ulog).
    assert p["EKF2_ACC_NOISE"] >= 1.0
    assert p["EKF2_EVV_NOISE"] <= 0.01  # the bridge's velocity is the truth to 0.6 cm/s
    # LOCAL_POSITION_NED is EKF2's state carried from its delayed horizon on SIH's noisy IMU:
    # a short horizon, which PX4 raises to the largest EKF2_*_DELAY, and a tight pull to the
    # estimate (at the defaults, 200 ms and 0.25 s, the output ran 7.8 cm/s off the truth).
    assert p["EKF2_DELAY_MAX"] <= 20
    delays = {k: v for k, v in p.items() if k.endswith("_DELAY")}
    assert max(delays.values()) <= p["EKF2_DELAY_MAX"], delays
    assert p["EKF2_TAU_VEL"] <= 0.05 and p["EKF2_TAU_POS"] <= 0.1
    # INT32 parameters go out as PX4 types them (it refuses a PARAM_SET of another type)
    ints = {k for k, (_, t) in sitl.PX4_MOCAP_PARAMS.items() if t == sitl.MAV.MAV_PARAM_TYPE_INT32}
    assert ints == {"EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_GPS_CTRL", "EKF2_BARO_CTRL",
                    "EKF2_MAG_TYPE", "EKF2_EV_NOISE_MD"}  # fmt: skip


def test_a_sitl_never_starts_in_the_machines_own_network_namespace() -> None:
    if sitl.in_private_netns():
        pytest.skip("this test process already runs in a private namespace")
    with pytest.raises(sitl.SitlError, match="unshare -n"):
        sitl.start("ardupilot")
