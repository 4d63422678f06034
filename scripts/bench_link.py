#!/usr/bin/env python3
"""Benchmark: MAVLink hot-path costs and telemetry-to-command latency on loopback.

Usage: .venv/bin/python scripts/bench_link.py [--n 5000] [--seconds 10]

1. Per-message costs (median µs over --n): pymavlink parse of ATTITUDE and
   LOCAL_POSITION_NED, our decode into the z-up frame, and packing the passthrough
   RC_CHANNELS_OVERRIDE.
2. Latency: a separate process plays the autopilot. It sends ATTITUDE at 250 Hz over
   loopback UDP and timestamps the RC_CHANNELS_OVERRIDE that comes back. quadctl's
   MavlinkLink receives the ATTITUDE, runs Controller.step on it and sends the
   override from the subscriber callback. Reported: round trip median and p99, with
   and without the controller step.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import socket
import statistics
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.autopilot.profiles import ArduPilotPassthrough
from quadctl.config import load_config
from quadctl.core.control.controller import ndo_controller
from quadctl.core.trajectory import Hover
from quadctl.mavlink.codec import decode_attitude, decode_position, vehicle_state
from quadctl.mavlink.lean import take_telemetry
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.transport import SO_TIMESTAMPNS

MAV = mavlink2
CONFIG = "config/s500.yaml"


def _median_us(fn: Any, n: int) -> float:
    clock = time.perf_counter_ns
    costs = []
    for _ in range(n):
        t0 = clock()
        fn()
        costs.append(clock() - t0)
    return statistics.median(costs) / 1000


def per_message(n: int) -> None:
    peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    att = MAV.MAVLink_attitude_message(1, 0.01, -0.02, 1.0, 0.1, 0.2, 0.3).pack(peer)
    pos = MAV.MAVLink_local_position_ned_message(1, 1.0, 2.0, -1.0, 0.1, 0.2, 0.0).pack(peer)
    rx = MAV.MAVLink(None, srcSystem=255, srcComponent=191)
    rx.robust_parsing = True
    att_msg = rx.parse_buffer(att)[0]
    pos_msg = rx.parse_buffer(pos)[0]
    profile = ArduPilotPassthrough((1, 2, 3, 4), 1000, 2000)
    override = profile.motor_messages((1500.2, 1510.7, 1490.1, 1505.5), 1, 1)[0]
    tx = MAV.MAVLink(None, srcSystem=255, srcComponent=191)
    print(f"parse ATTITUDE            {_median_us(lambda: rx.parse_buffer(att), n):6.1f} us")
    print(f"parse LOCAL_POSITION_NED  {_median_us(lambda: rx.parse_buffer(pos), n):6.1f} us")
    print(f"decode ATTITUDE (z-up)    {_median_us(lambda: decode_attitude(att_msg), n):6.1f} us")
    print(f"decode LOCAL_POSITION_NED {_median_us(lambda: decode_position(pos_msg), n):6.1f} us")
    motors = (1500.2, 1510.7, 1490.1, 1505.5)
    build_pack = _median_us(lambda: profile.motor_messages(motors, 1, 1)[0].pack(tx), n)
    print(f"build+pack RC override    {build_pack:6.1f} us")
    print(f"pack RC override          {_median_us(lambda: override.pack(tx), n):6.1f} us")
    print(f"lean decode ATTITUDE      {_median_us(lambda: take_telemetry(att, 0), n):6.1f} us")
    floors(n, att, pos, override, tx)


def floors(n: int, att: bytes, pos: bytes, override: Any, tx: Any) -> None:
    """The bare operations under the daemon's link and output stages, on real loopback
    sockets, warm: what no daemon reading two streams and sending one override can go
    below (the README's performance table puts each stage beside its floor)."""
    rx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx_sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    rx_sock.bind(("127.0.0.1", 0))
    rx_sock.setblocking(False)
    tx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx_sock.connect(rx_sock.getsockname())
    costs_recv: list[int] = []
    costs_link: list[int] = []
    link = MavlinkLink("udpin:127.0.0.1:0", system_id=255, target_system=1)
    link._on_bytes(MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(MAV.MAVLink(None, 1, 1)))
    peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    clock = time.perf_counter_ns
    for batch in range(max(1, n // 100)):
        for k in range(50):  # two streams' datagrams waiting in the socket, as at a tick
            stamp = batch * 100 + k
            tx_sock.send(
                MAV.MAVLink_attitude_message(stamp, 0.01, -0.02, 1.0, 0.1, 0.2, 0.3).pack(peer)
            )
            tx_sock.send(
                MAV.MAVLink_local_position_ned_message(stamp, 1.0, 2.0, -1.0, 0.1, 0.2, 0.0).pack(
                    peer
                )
            )
        for _ in range(100):
            t0 = clock()
            data, _anc, _, _ = rx_sock.recvmsg(65536, 64)
            t1 = clock()
            link._on_bytes(data)
            t2 = clock()
            costs_recv.append(t1 - t0)
            costs_link.append(t2 - t1)
    send_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    send_sock.bind(("127.0.0.1", 0))
    sink = send_sock.getsockname()
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.setblocking(False)

    def pack_send() -> None:
        out.sendto(override.pack(tx), sink)

    send_us = _median_us(pack_send, n)
    recv_us = statistics.median(costs_recv) / 1000
    link_us = statistics.median(costs_link) / 1000
    print(f"floor: recvmsg of one datagram (loopback, SO_TIMESTAMPNS)  {recv_us:6.1f} us")
    print(f"floor: MavlinkLink takes in one telemetry datagram (lean)  {link_us:6.1f} us")
    print(f"floor: pack + sendto of the RC override (loopback)         {send_us:6.1f} us")
    for s_ in (rx_sock, tx_sock, send_sock, out):
        s_.close()


def _autopilot(port_q: Any, result_q: Any, seconds: float) -> None:
    """The far end: ATTITUDE out at 250 Hz, override back, round trip timed."""
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port_q.put(sock.getsockname()[1])
    data, peer = sock.recvfrom(4096)  # the link's first heartbeat tells us where it is
    sock.settimeout(0.05)
    hb = MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mav)
    sock.sendto(hb, peer)
    pos = MAV.MAVLink_local_position_ned_message(1, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0).pack(mav)
    sock.sendto(pos, peer)
    time.sleep(0.2)
    rtts = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        sock.sendto(
            MAV.MAVLink_attitude_message(
                int(t0 * 1000) & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            ).pack(mav),
            peer,
        )
        try:
            while True:
                data = sock.recv(4096)
                msgs = mav.parse_buffer(data) or []
                if any(m.get_type() == "RC_CHANNELS_OVERRIDE" for m in msgs):
                    rtts.append(time.perf_counter() - t0)
                    break
        except TimeoutError:
            pass
        time.sleep(max(0.0, 0.004 - (time.perf_counter() - t0)))
    result_q.put(rtts)


async def _companion(port: int, seconds: float, with_controller: bool) -> None:
    cfg = load_config(CONFIG)
    v = cfg.vehicle
    profile = ArduPilotPassthrough((1, 2, 3, 4), v.pwm_min_us, v.pwm_max_us)
    ctl = ndo_controller(v, cfg.gains)
    ref = Hover((0.0, 0.0, 1.0)).sample(0.0)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", system_id=255, target_system=1)
    pwm = (1500.0,) * 4

    def on_message(msg: Any) -> None:
        if msg.get_type() != "ATTITUDE":
            return
        out_pwm = pwm
        att, pos = link.latest_attitude(), link.latest_position()
        if with_controller and att is not None and pos is not None:
            out_pwm = ctl.step(vehicle_state(att, pos), ref, 0.004).pwm_us
        for m in profile.motor_messages(out_pwm, 1, 1):
            link.send(m)

    link.subscribe(on_message)
    async with link:
        await asyncio.sleep(seconds + 1.0)


def latency(seconds: float, with_controller: bool) -> list[float]:
    ctx = mp.get_context("spawn")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=_autopilot, args=(port_q, result_q, seconds))
    proc.start()
    port = port_q.get(timeout=10)
    asyncio.run(_companion(port, seconds, with_controller))
    rtts: list[float] = result_q.get(timeout=10)
    proc.join()
    return rtts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    per_message(args.n)
    for with_controller in (False, True):
        rtts = np.array(latency(args.seconds, with_controller)) * 1e6
        label = "with Controller.step" if with_controller else "link only          "
        print(
            f"ATTITUDE -> RC override round trip, {label}: median {np.median(rtts):6.0f} us, "
            f"p99 {np.percentile(rtts, 99):6.0f} us ({len(rtts)} samples)"
        )


if __name__ == "__main__":
    main()
