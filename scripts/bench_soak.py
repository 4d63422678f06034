#!/usr/bin/env python3
"""Soak benchmark: a long hover at 250 Hz in turbulence; memory growth, overruns, log size.

Usage: .venv/bin/python scripts/bench_soak.py [--minutes 30] [--busy] [--keep DIR]

The simulated peer (3 m/s wind, 1 m/s turbulence) and the daemon run as processes on
loopback UDP; the daemon arms, takes off and holds for --minutes. Every 10 s the daemon's
resident memory is sampled and its state checked (leaving hold ends the run with an
error). Reported: RSS at the start of the hold, at its end and the growth; overruns and
lateness median/p99 over the hold (from the flight's MCAP); log size per minute.
--busy keeps one core busy with a spinning process throughout; --keep DIR keeps the
flight log there. A run that leaves hold reports the reason, the statistics up to then
and the ticks before its failsafe (whose side stalled), and exits with status 1.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _bench import busy_core, hover_flight, rss_mb
from mcap.reader import make_reader

from quadctl.control_socket import request_sync


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--busy", action="store_true")
    ap.add_argument("--keep", type=Path, help="keep the flight log in this directory")
    args = ap.parse_args()
    left_hold = ""
    failsafe: dict[str, Any] | None = None
    with busy_core(args.busy), tempfile.TemporaryDirectory() as tmp_s:
        tmp = args.keep or Path(tmp_s)
        tmp.mkdir(parents=True, exist_ok=True)
        sim_args = ["--wind-speed", "3", "--turbulence", "1.0", "--seed", "7"]
        with hover_flight(tmp, sim_args) as flight:
            t0_ns = time.time_ns()
            rss = [rss_mb(flight.daemon_pid)]
            end = time.monotonic() + 60 * args.minutes
            while time.monotonic() < end and not left_hold:
                time.sleep(10)
                rss.append(rss_mb(flight.daemon_pid))
                st = request_sync(flight.sock, {"cmd": "status"})
                if st["state"] != "hold":
                    left_hold = f"left hold: {st['state']} ({st['reason']})"
                    failsafe = st["failsafe"]
            t1_ns = time.time_ns()
        # Only /timing is needed: read that channel alone (the whole log is ~350 MB).
        with flight.log_path.open("rb") as f:
            all_timing = [
                (m.log_time, json.loads(m.data))
                for _, _, m in make_reader(f).iter_messages(topics=["/timing"])
            ]
        size_mb = flight.log_path.stat().st_size / 1e6
    timing = [m for t, m in all_timing if t0_ns <= t <= t1_ns]
    lat = np.array([m["lateness_s"] for m in timing]) * 1e3
    flight_min = len(all_timing) / 250 / 60
    held_min = (t1_ns - t0_ns) / 60e9
    print(
        f"{held_min:.1f} min hold at 250 Hz{' [one core busy]' if args.busy else ''}: "
        f"{len(timing)} ticks, overruns {timing[-1]['overruns'] - timing[0]['overruns']:.0f}, "
        f"lateness median {np.median(lat):.3f} ms p99 {np.percentile(lat, 99):.3f} ms "
        f"max {lat.max():.1f} ms; RSS {rss[0]:.1f} -> {rss[-1]:.1f} MB "
        f"(growth {rss[-1] - rss[0]:+.2f} MB, max {max(rss):.1f}); "
        f"log {size_mb / flight_min:.1f} MB/min",
        flush=True,
    )
    if left_hold:
        print(left_hold, f"(log: {flight.log_path})" if args.keep else "", flush=True)
        if failsafe is not None:
            _print_before(all_timing, t_s=failsafe["t_s"])
        raise SystemExit(1)


def _print_before(all_timing: list[tuple[int, dict[str, float]]], t_s: float) -> None:
    """The ticks up to the daemon's failsafe at ``t_s`` (the flight clock of /timing):
    lateness and the previous tick's compute time say whether the daemon's loop stalled;
    the raw telemetry ages growing on time, that telemetry stopped. The daemon's own
    verdict leaves its pauses out of the ages (``PausedTime``); these columns do not."""
    i = next((k for k, (_, m) in enumerate(all_timing) if m["t_s"] > t_s), len(all_timing))
    print("t_s       lateness_ms  compute_ms  att_age_ms  pos_age_ms")
    for _, m in all_timing[max(0, i - 30) : i + 2]:
        print(
            f"{m['t_s']:9.3f} {m['lateness_s'] * 1e3:10.2f} {m['compute_s'] * 1e3:11.2f} "
            f"{m['att_age_s'] * 1e3:11.1f} {m['pos_age_s'] * 1e3:11.1f}"
        )


if __name__ == "__main__":
    main()
