#!/usr/bin/env python3
"""The yardstick for `px4-offboard`'s tracking: PX4's own position controller flying the
paper's circle on the same firmware and the same motion capture as the tier.

    scripts/bench_px4_own.py [--runs 1] [--duration 40] [--set EKF2_ACC_NOISE=0.35]

PX4 1.15.4 SIH is started fresh (``quadctl.sim.sitl``, in its own ``unshare -n`` namespace)
with the tier's estimator set-up (``PX4_MOCAP_PARAMS`` and ``MocapBridge``; ``--set``
changes one of them before the boot). A companion's link then streams OFFBOARD position
setpoints with their velocity and acceleration (SET_POSITION_TARGET_LOCAL_NED, 50 Hz) for
eq. 84's circle ``[0.5 sin(2πt/40), 0.5 cos(2πt/40), 1]`` (x east, y north, z up) about the
point where the vehicle rested, nose east as the daemon flies it: PX4's multicopter position
and attitude loops do the rest. Reported: tracking RMS per axis from PX4's own estimate
(LOCAL_POSITION_NED), the first 10 s of the circle skipped, as the tier and
``scripts/bench_sitl.py`` report the daemon's. Real time: about 90 s a run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink import mavutil  # noqa: E402

from quadctl.sim import sitl  # noqa: E402

MAV = mavutil.mavlink
RADIUS_M, PERIOD_S, ALT_M = 0.5, 40.0, 1.0
SKIP_TRACKING_S = 10.0  # as the tier and bench_sitl.py: the transfer and the first seconds
SETPOINT_PERIOD_S = 0.02  # 50 Hz (PX4 wants > 2 Hz in OFFBOARD)
YAW_NED_RAD = math.pi / 2  # nose east: the trajectory's yaw 0 in the daemon's ENU
OFFBOARD = 6  # PX4 main mode (custom_mode >> 16)
# Setpoint = (north, east, down, vn, ve, vd, an, ae, ad), metres from the rest point.
Setpoint = tuple[float, float, float, float, float, float, float, float, float]


def circle(t: float) -> Setpoint:
    w = 2 * math.pi / PERIOD_S
    s, c = math.sin(w * t), math.cos(w * t)
    return (RADIUS_M * c, RADIUS_M * s, -ALT_M,
            -RADIUS_M * w * s, RADIUS_M * w * c, 0.0,
            -RADIUS_M * w * w * c, -RADIUS_M * w * w * s, 0.0)  # fmt: skip


def still(north: float, east: float, down: float) -> Setpoint:
    return (north, east, down, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class OwnFlight:
    """One PX4 flight of the circle on PX4's own position controller, over ``link``."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.rest: tuple[float, float, float] = (0.0, 0.0, 0.0)
        # (monotonic s, estimate n, e, d, setpoint n, e, d), relative to the rest point
        self.samples: list[tuple[float, ...]] = []
        self.armed = False

    def send(self, sp: Setpoint) -> None:
        n, e, d = (sp[i] + self.rest[i] for i in range(3))
        self.conn.mav.set_position_target_local_ned_send(
            0, self.conn.target_system, self.conn.target_component, MAV.MAV_FRAME_LOCAL_NED,
            0b0000_1000_0000_0000,  # position, velocity, acceleration and yaw; no yaw rate
            n, e, d, *sp[3:], YAW_NED_RAD, 0.0,
        )  # fmt: skip

    def fly(self, duration_s: float, setpoint: Callable[[float], Setpoint]) -> None:
        start = time.monotonic()
        while (t := time.monotonic() - start) < duration_s:
            sp = setpoint(t)
            self.send(sp)
            kinds = ["LOCAL_POSITION_NED", "HEARTBEAT"]
            while (msg := self.conn.recv_match(type=kinds, blocking=False)) is not None:
                if msg.get_type() == "HEARTBEAT":
                    if msg.get_srcComponent() == 1:  # the autopilot's, not a camera's
                        self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                    continue
                est = (msg.x - self.rest[0], msg.y - self.rest[1], msg.z - self.rest[2])
                self.samples.append((time.monotonic(), *est, *sp[:3]))
            time.sleep(SETPOINT_PERIOD_S)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(
            self.conn.target_system, self.conn.target_component, cmd, 0, *p
        )


def one_run(
    workdir: Path, preset: dict[str, tuple[float, int]], duration_s: float
) -> dict[str, Any]:
    mocap = sitl.MocapBridge()
    mocap.start()
    firmware = sitl.start("px4", workdir / "firmware", preset)
    try:
        conn = mavutil.mavlink_connection(
            firmware.daemon_url, source_system=1, source_component=191, dialect="ardupilotmega"
        )
        if conn.wait_heartbeat(timeout=60) is None:
            raise sitl.SitlError("no heartbeat from PX4")
        flight = OwnFlight(conn)
        flight.command(
            MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 4000
        )
        deadline = time.monotonic() + sitl.READY_TIMEOUT_S
        firmware.wait_px4_ready(sitl.READY_TIMEOUT_S, lambda: conn.recv_match(timeout=0.5))
        # The rest point once the estimate is still for 2 s: before EKF2's first vision fix
        # its position wanders by metres (seen: 90 m), and "ready" can come before that.
        still_since, msg = time.monotonic(), None
        while time.monotonic() - still_since < 2.0:
            if time.monotonic() > deadline:
                raise sitl.SitlError("PX4's estimate never came to rest")
            msg = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
            if msg is None or math.hypot(msg.vx, msg.vy, msg.vz) > 0.15:  # at rest: 3-9 cm/s
                still_since = time.monotonic()
        assert msg is not None
        flight.rest = (msg.x, msg.y, msg.z)
        start = still(RADIUS_M, 0.0, 0.1)  # below ground: the motors stay at their idle
        flight.fly(1.0, lambda t: start)  # PX4 enters OFFBOARD only with a stream
        flight.command(MAV.MAV_CMD_DO_SET_MODE, 1, OFFBOARD)
        flight.fly(1.0, lambda t: start)
        for _ in range(8):  # TEMPORARILY_REJECTED until the mode's checks have run
            flight.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            flight.fly(0.25, lambda t: start)
            if flight.armed:
                break
        if not flight.armed:
            raise sitl.SitlError(f"PX4 did not arm:\n{firmware.log_text()[-1500:]}")
        climb_s = ALT_M / 0.5
        flight.fly(climb_s + 0.5, lambda t: still(RADIUS_M, 0.0, -min(ALT_M, 0.5 * t)))
        flight.fly(3.0, lambda t: still(RADIUS_M, 0.0, -ALT_M))
        up_m = -flight.samples[-1][3] if flight.samples else 0.0
        if abs(up_m - ALT_M) > 0.3:  # seen: PX4 took off, then sat at the rest point's height
            raise sitl.SitlError(f"PX4 is at {up_m:.2f} m after the climb to {ALT_M} m")
        t_circle = time.monotonic()
        flight.fly(duration_s, circle)
        t_end = time.monotonic()
        flight.fly(2.0, lambda t: still(*circle(duration_s)[:3]))
        flight.command(MAV.MAV_CMD_NAV_LAND)
        time.sleep(8.0)
    finally:
        mocap.stop()
        firmware.stop()
    window = [s for s in flight.samples if t_circle + SKIP_TRACKING_S < s[0] < t_end]
    if not window:
        raise RuntimeError("no estimate during the circle")
    err = [[s[1 + i] - s[4 + i] for s in window] for i in range(3)]
    rms = [math.sqrt(sum(e * e for e in axis) / len(axis)) for axis in err]
    # report in the daemon's axes: x east, y north, z up
    return {
        "rms_err_m": math.sqrt(sum(r * r for r in rms)),
        "rms_err_axis_m": [rms[1], rms[0], rms[2]],
        "max_err_m": max(math.hypot(*e) for e in zip(*err, strict=True)),
        "samples": len(window),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--duration", type=float, default=PERIOD_S, help="seconds of circle")
    parser.add_argument("--keep", metavar="DIR", help="keep each run's firmware files here")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="an estimator parameter in place of PX4_MOCAP_PARAMS's")  # fmt: skip
    args = parser.parse_args()
    if sitl.binary_for("px4") is None:
        print(sitl.missing_reason("px4"), file=sys.stderr)
        return 2
    if not sitl.in_private_netns():
        import subprocess

        return subprocess.call(sitl.netns_command([sys.executable, *sys.argv]))
    preset = dict(sitl.PX4_MOCAP_PARAMS)
    for item in args.set:
        name, _, value = item.partition("=")
        kind = preset.get(name, (0.0, sitl.PARAM_TYPE_REAL32))[1]
        preset[name] = (float(value), kind)
    failed = 0
    for run in range(args.runs):
        try:
            if args.keep:
                result = one_run(Path(args.keep) / f"run{run + 1}", preset, args.duration)
            else:
                with tempfile.TemporaryDirectory(prefix="quadctl-px4-own-") as tmp:
                    result = one_run(Path(tmp), preset, args.duration)
        except (sitl.SitlError, RuntimeError) as exc:  # one run's failure, said; the next runs
            failed += 1
            print(f"run {run + 1}: failed: {exc}")
            continue
        axis = ", ".join(f"{100 * a:.2f}" for a in result["rms_err_axis_m"])
        print(f"run {run + 1}: PX4's own position control: tracking RMS "
              f"{100 * result['rms_err_m']:.2f} cm (x, y, z: {axis}), max "
              f"{100 * result['max_err_m']:.1f} cm, {result['samples']} samples")  # fmt: skip
        print(json.dumps({"run": run + 1, "set": args.set, **result}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
