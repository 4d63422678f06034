#!/usr/bin/env python3
"""Benchmark: CPU per tick of the daemon and its log writer, against a plain pymavlink loop.

Usage: .venv/bin/python scripts/bench_cpu.py [--seconds 20] [--rates 250 1000] [--runs 3]
       [--autopilot ardupilot|ardupilot-guided|px4]

For each rate, on the simulated peer over loopback UDP, at normal scheduling:

- the daemon: armed, taken off to 1 m, holding; its CPU and its writer's over --seconds
  of hold (from /proc), divided by the ticks it made meanwhile (from ``status``), and
  its overruns as a share of those ticks; and where its tick's time goes, by stage (the
  daemon's own ``StageClock``: link, observe, supervise, flight, output, log), with what
  is left of its CPU outside the tick (the event loop, the wake-up, the rest);
- the baseline: what a user's first loop does, in its own process against a sim of its
  own: pymavlink's ``recv_match(blocking=False)`` for ATTITUDE and LOCAL_POSITION_NED
  (asked at the loop rate, at most the sim's maximum, 250 Hz as ArduPilot's practical
  ceiling at its 400 Hz loop; the daemon asks the same), ``decode`` + ``Controller.step``,
  ``rc_channels_override_send`` on RC 9–12, sleep to the next deadline. Its CPU per tick
  is its own ``time.process_time`` over the loop, excluding start-up.

- the floor: the least any loop that steps this controller spends, in a process of its
  own: wake at the rate (``time.sleep`` to the deadline) and ``Controller.step`` on a fixed
  hover state, no link, no log. Any daemon pays at least this; the printed share
  floor / baseline bounds the ratio a daemon could reach on this machine.

Printed per run and as the median over --runs: µs per tick for each, and the ratio
(daemon + writer) / baseline, the baseline being the mean of a plain run just before the
daemon's and one just after (the VM's speed drifts; both sides cancel its trend). Run it
on an idle machine: the overruns are the 1 kHz goal's measure (≤ 0.1 % of ticks).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from _bench import REPO, cpu_s, hover_flight

from quadctl.control_socket import request_sync
from quadctl.sim.peer import MAX_STREAM_HZ
from quadctl.tools.demo import AUTOPILOTS

PLAIN_LOOP = r"""
import json, sys, time
from pymavlink import mavutil
from quadctl.config import load_config
from quadctl.core.control.controller import ndo_controller
from quadctl.core.trajectory import Hover
from quadctl.mavlink.codec import decode_attitude, decode_position, vehicle_state

port, rate_hz, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
max_stream_hz = float(sys.argv[5])
cfg = load_config(sys.argv[4])
ctl = ndo_controller(cfg.vehicle, cfg.gains)
m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
MAV = mavutil.mavlink
m.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
m.wait_heartbeat(timeout=10)
for msg_id in (MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
    m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                            1e6 / min(rate_hz, max_stream_hz), 0, 0, 0, 0, 0)
time.sleep(1.0)
ref = Hover((0.0, 0.0, 1.0), 0.0).sample(0.0)
period = 1.0 / rate_hz
att = pos = None
ticks = steps = 0
cpu0, t0 = time.process_time(), time.monotonic()
deadline = t0 + period
while time.monotonic() - t0 < seconds:
    while (msg := m.recv_match(type=["ATTITUDE", "LOCAL_POSITION_NED"], blocking=False)):
        if msg.get_type() == "ATTITUDE":
            att = decode_attitude(msg)
        else:
            pos = decode_position(msg)
    if att is not None and pos is not None:
        out = ctl.step(vehicle_state(att, pos), ref, period)
        pwm = [int(p) for p in out.pwm_us]
        m.mav.rc_channels_override_send(1, 1, *([65535] * 8), *pwm, *([65535] * 6))
        steps += 1
    ticks += 1
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)
    deadline += period
print(json.dumps({"ticks": ticks, "steps": steps, "cpu_s": time.process_time() - cpu0}))
"""

FLOOR_LOOP = r"""
import json, sys, time
from quadctl.config import load_config
from quadctl.core.control.controller import ndo_controller
from quadctl.core.trajectory import Hover
from quadctl.core.types import VehicleState

rate_hz, seconds = float(sys.argv[1]), float(sys.argv[2])
cfg = load_config(sys.argv[3])
ctl = ndo_controller(cfg.vehicle, cfg.gains)
ref = Hover((0.0, 0.0, 1.0), 0.0).sample(0.0)
state = VehicleState((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
period = 1.0 / rate_hz
ticks = 0
cpu0, t0 = time.process_time(), time.monotonic()
deadline = t0 + period
while time.monotonic() - t0 < seconds:
    ctl.step(state, ref, period)
    ticks += 1
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)
    deadline += period
print(json.dumps({"ticks": ticks, "cpu_s": time.process_time() - cpu0}))
"""


def floor_loop(rate_hz: float, seconds: float, config: Path) -> float:
    """The floor's CPU per tick (µs): a wake-up and a controller step, nothing else."""
    out = subprocess.run(
        [sys.executable, "-c", FLOOR_LOOP, str(rate_hz), str(seconds), str(config)],
        capture_output=True, text=True, check=True, timeout=seconds + 60,
    )  # fmt: skip
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return float(1e6 * r["cpu_s"] / r["ticks"])


def plain_loop(rate_hz: float, seconds: float, config: Path) -> float:
    """The baseline's CPU per tick (µs), against a sim of its own."""
    from tests.simproc import sim_process

    with sim_process() as (port,):
        out = subprocess.run(
            [sys.executable, "-c", PLAIN_LOOP, str(port), str(rate_hz), str(seconds), str(config),
             str(MAX_STREAM_HZ)],
            capture_output=True, text=True, check=True, timeout=seconds + 60,
        )  # fmt: skip
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if r["steps"] < 0.99 * r["ticks"]:  # a baseline without telemetry would flatter itself
        raise RuntimeError(f"the plain loop stepped the controller on {r['steps']} of {r['ticks']}")
    return float(1e6 * r["cpu_s"] / r["ticks"])


def daemon_loop(
    rate_hz: float, seconds: float, tmp: Path, autopilot: str = "ardupilot"
) -> dict[str, float]:
    """The daemon's and its writer's CPU per tick (µs) in hold, and its overruns (%)."""
    personality, params, profile, system_id = AUTOPILOTS[autopilot]  # as `quadctl demo`
    sim_args = ["--autopilot", personality]
    cfg = yaml.safe_load((REPO / "config" / "s500.yaml").read_text())
    cfg["daemon"]["link"]["profile"] = profile
    cfg["daemon"]["link"]["system_id"] = system_id
    cfg["loop"]["rate_hz"] = rate_hz
    cfg["daemon"]["link"]["telemetry_rate_hz"] = min(rate_hz, MAX_STREAM_HZ)
    path = tmp / f"cpu-{rate_hz:g}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with hover_flight(tmp, sim_args, path, params=params) as flight:
        time.sleep(1.0)  # past the take-off's end
        loop0 = request_sync(flight.sock, {"cmd": "status"})["loop"]
        d0, w0 = cpu_s(flight.daemon_pid), cpu_s(flight.writer_pid)
        time.sleep(seconds)
        status = request_sync(flight.sock, {"cmd": "status"})
        if status["state"] != "hold":  # a failsafe ended the hover: its CPU would flatter it
            raise RuntimeError(
                f"{rate_hz:g} Hz: the hover ended ({status['state']}): {status['failsafe']}"
            )
        d1, w1 = cpu_s(flight.daemon_pid), cpu_s(flight.writer_pid)
        loop1 = status["loop"]
    ticks = loop1["ticks"] - loop0["ticks"]
    stages = {
        f"stage_{k}_us": (v - loop0["stages_us"][k]) / ticks for k, v in loop1["stages_us"].items()
    }
    return {
        "daemon_us": 1e6 * (d1 - d0) / ticks,
        "writer_us": 1e6 * (w1 - w0) / ticks,
        "overruns_pct": 100 * (loop1["overruns"] - loop0["overruns"]) / ticks,
        "rate_hz": ticks / seconds,
        **stages,
    }


def _line(rate: float, r: dict[str, float]) -> str:
    both = r["daemon_us"] + r["writer_us"]
    stages = {k[6:-3]: v for k, v in r.items() if k.startswith("stage_")}
    return (
        f"  {rate:4.0f} Hz: daemon {r['daemon_us']:6.0f} µs + writer {r['writer_us']:5.0f} µs"
        f" = {both:6.0f} µs a tick ({r['rate_hz']:.1f} Hz achieved, overruns "
        f"{r['overruns_pct']:.2f} %); plain pymavlink loop {r['plain_us']:5.0f} µs"
        f" ({r['plain_before_us']:.0f} before, {r['plain_after_us']:.0f} after);"
        f" ratio {both / r['plain_us']:.2f}; floor (wake + step) {r['floor_us']:4.0f} µs ="
        f" {r['floor_us'] / r['plain_us']:.2f} of the plain loop"
        "\n        the daemon's tick by stage (wall µs): "
        + ", ".join(f"{k} {v:.0f}" for k, v in stages.items())
        + f"; outside the tick {r['daemon_us'] - sum(stages.values()):.0f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[250.0, 1000.0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument(
        "--autopilot", choices=sorted(AUTOPILOTS), default="ardupilot",
        help="the daemon's output profile against the matching sim (as `quadctl demo`)",
    )  # fmt: skip
    args = ap.parse_args()
    sys.path.insert(0, str(REPO))
    results: dict[float, list[dict[str, float]]] = {rate: [] for rate in args.rates}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for k in range(args.runs):
            print(f"run {k + 1}", flush=True)
            for rate in args.rates:
                # The plain loop runs before and after the daemon, and the ratio takes their
                # mean: this VM's speed drifts by tens of % over minutes, and a baseline
                # measured on one side only would carry that drift into the ratio.
                plain_before = plain_loop(rate, args.seconds, REPO / "config" / "s500.yaml")
                try:
                    r = daemon_loop(rate, args.seconds, tmp, args.autopilot)
                except RuntimeError as exc:
                    print(f"  {exc}", flush=True)
                    continue
                plain_after = plain_loop(rate, args.seconds, REPO / "config" / "s500.yaml")
                r["plain_before_us"], r["plain_after_us"] = plain_before, plain_after
                r["plain_us"] = 0.5 * (plain_before + plain_after)
                r["floor_us"] = floor_loop(rate, args.seconds, REPO / "config" / "s500.yaml")
                results[rate].append(r)
                print(_line(rate, r), flush=True)
    print(f"median of the runs that held their hover ({args.runs} tried)")
    for rate, runs in results.items():
        if not runs:
            continue
        print(_line(rate, {key: statistics.median(r[key] for r in runs) for key in runs[0]}))


if __name__ == "__main__":
    main()
