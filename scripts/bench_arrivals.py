#!/usr/bin/env python3
"""When ArduCopter SITL's telemetry arrives, as a bare reader sees it: whether a fixed-rate
tick could be in phase with it (issue 23's tick on arrival).

    scripts/bench_arrivals.py [--rates 250,200] [--seconds 6]

ArduCopter SITL is started fresh (``quadctl.sim.sitl.start``, in its own ``unshare -n``
namespace) with a second MAVLink port on UDP (``--serial2 udpclient:127.0.0.1:14560``)
beside its TCP SERIAL0. On each link in turn, ATTITUDE is asked at each rate
(SET_MESSAGE_INTERVAL) and read for ``--seconds`` with nothing else running: a pymavlink
loop that only heartbeats and receives. Reported per link and rate: the rate granted, the
steps of the firmware's own stamps (``time_boot_ms``), the intervals between arrivals on
our clock, and, for a fixed clock at the asked rate, the share of its periods that would
see no new sample (a tick there can only reuse the last one, a period old). Real time:
about 70 s.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink import mavutil  # noqa: E402

from quadctl.sim import sitl  # noqa: E402

MAV = mavutil.mavlink
UDP_PORT = 14560  # SERIAL2 as a UDP client: the firmware sends here
SETTLE_S = 3.0  # after the rate is asked, before counting (the old rate's backlog drains)


def read_arrivals(url: str, interval_us: int, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """(arrival monotonic s, time_boot_ms) of every ATTITUDE over ``seconds``."""
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=191)
    try:
        deadline = time.monotonic() + 60.0
        while conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0) is None:
            conn.mav.heartbeat_send(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID,
                                    0, 0, 0)  # fmt: skip
            if time.monotonic() > deadline:
                raise RuntimeError(f"{url}: no heartbeat within 60 s")
        attitude = MAV.MAVLINK_MSG_ID_ATTITUDE
        conn.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, attitude,
                                   interval_us, 0, 0, 0, 0, 0)  # fmt: skip
        settle = time.monotonic() + SETTLE_S
        while time.monotonic() < settle:
            conn.recv_match(blocking=True, timeout=0.05)
        arrivals, stamps = [], []
        last_beat = 0.0
        end = time.monotonic() + seconds
        while (now := time.monotonic()) < end:
            if now - last_beat > 0.25:  # the GCS failsafe wants a companion's heartbeat
                conn.mav.heartbeat_send(MAV.MAV_TYPE_ONBOARD_CONTROLLER,
                                        MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # fmt: skip
                last_beat = now
            msg = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
            if msg is not None:
                arrivals.append(time.monotonic())
                stamps.append(msg.time_boot_ms)
        return np.array(arrivals), np.array(stamps)
    finally:
        conn.close()


def report(url: str, rate_hz: float, seconds: float, t: np.ndarray, boot_ms: np.ndarray) -> None:
    if len(t) < 10:
        print(f"{url} at {rate_hz:g} Hz: {len(t)} samples, nothing to judge")
        return
    gaps_ms = np.diff(t) * 1e3
    steps = collections.Counter(np.diff(boot_ms).tolist()).most_common(5)
    period = 1.0 / rate_hz
    clock = np.arange(t[0], t[-1], period)
    new_per_tick = np.diff(np.searchsorted(t, clock))
    gaps = " / ".join(f"{x:.2f}" for x in np.percentile(gaps_ms, [1, 10, 50, 90, 99]))
    print(f"{url}, asked {rate_hz:g} Hz: {len(t) / seconds:.1f} Hz granted; stamp steps "
          f"(ms: count) {steps}; arrival gaps p1/10/50/90/99 {gaps} ms, "
          f"{np.mean(gaps_ms < 1.0) * 100:.0f} % under 1 ms; a fixed {rate_hz:g} Hz clock: "
          f"{np.mean(new_per_tick == 0) * 100:.1f} % of periods without a new sample, "
          f"{np.mean(new_per_tick >= 2) * 100:.1f} % with two or more")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", default="250,200", help="Hz, comma-separated")
    parser.add_argument("--seconds", type=float, default=6.0, help="counted per link and rate")
    args = parser.parse_args()
    if sitl.binary_for("ardupilot") is None:
        print(f"bench_arrivals: {sitl.missing_reason('ardupilot')}", file=sys.stderr)
        return 2
    if not sitl.in_private_netns():  # every SITL in its own loopback-only namespace
        return subprocess.call(sitl.netns_command([sys.executable, *sys.argv]))
    work = Path(tempfile.mkdtemp(prefix="quadctl-bench-arrivals-"))
    firmware = sitl.start(
        "ardupilot", work, extra_args=("--serial2", f"udpclient:127.0.0.1:{UDP_PORT}")
    )
    try:
        for url in (firmware.daemon_url, f"udpin:127.0.0.1:{UDP_PORT}"):
            for rate in (float(r) for r in args.rates.split(",")):
                t, boot_ms = read_arrivals(url, round(1e6 / rate), args.seconds)
                report(url, rate, args.seconds, t, boot_ms)
    finally:
        firmware.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
