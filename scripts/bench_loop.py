#!/usr/bin/env python3
"""Benchmark: the daemon's loop timing in a real hover, at 250 Hz and 500 Hz.

Usage: .venv/bin/python scripts/bench_loop.py [--seconds 60] [--rates 250 500] [--busy]
       [--rt] [--keep DIR]

For each rate: the simulated peer (2 m/s wind, 0.5 m/s turbulence) and the daemon start
as separate processes on loopback UDP; the daemon arms, takes off to 1 m and holds for
--seconds, then lands. Reported from the flight's MCAP (ticks in hold only): tick-start
lateness median and p99, overruns, and the PWM commands' tick-to-tick steps (p99, max,
single-tick spikes per second); from /proc: the daemon's and the log writer's CPU share
over the hold and the daemon's resident memory (max of 1 Hz samples). --busy keeps one
core busy with a spinning process; --keep DIR keeps the flight logs there.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from _bench import REPO, busy_core, cpu_s, hover_flight, rss_mb

from quadctl.recorder import read_log
from quadctl.tools.summary import pwm_steps


def run(rate: float, seconds: float, tmp: Path, rt: bool) -> dict[str, float]:
    cfg = yaml.safe_load((REPO / "config" / "s500.yaml").read_text())
    cfg["loop"]["rate_hz"] = rate
    cfg_path = tmp / f"bench-{rate:g}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    sim_args = ["--turbulence", "0.5", "--wind-speed", "2"]
    with hover_flight(tmp, sim_args, cfg_path, rt) as flight:
        t0_ns = time.time_ns()
        cpu0, wcpu0, w0 = cpu_s(flight.daemon_pid), cpu_s(flight.writer_pid), time.monotonic()
        rss = []
        while time.monotonic() - w0 < seconds:
            rss.append(rss_mb(flight.daemon_pid))
            time.sleep(1.0)
        cpu1, wcpu1, w1 = cpu_s(flight.daemon_pid), cpu_s(flight.writer_pid), time.monotonic()
        t1_ns = time.time_ns()
    log = read_log(flight.log_path)
    timing = [m for t, m in log.messages["/timing"] if t0_ns <= t <= t1_ns]
    pwm = np.array([m["pwm_cmd_us"] for t, m in log.messages["/motors"] if t0_ns <= t <= t1_ns])
    lat = np.array([m["lateness_s"] for m in timing]) * 1e3
    return {
        "rate_hz": rate,
        "ticks": len(timing),
        "lateness_median_ms": float(np.median(lat)),
        "lateness_p99_ms": float(np.percentile(lat, 99)),
        "lateness_max_ms": float(lat.max()),
        "overruns": timing[-1]["overruns"] - timing[0]["overruns"],
        "cpu_pct": 100 * (cpu1 - cpu0) / (w1 - w0),
        "writer_cpu_pct": 100 * (wcpu1 - wcpu0) / (w1 - w0),
        "rss_max_mb": max(rss),
        "log_mb_per_min": flight.log_path.stat().st_size
        / 1e6
        / (len(log.messages["/timing"]) / rate / 60),
        **vars(pwm_steps(pwm, 1.0 / rate)),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0])
    ap.add_argument("--busy", action="store_true", help="keep one core busy meanwhile")
    ap.add_argument("--rt", action="store_true", help="run the daemon SCHED_FIFO 50 (needs root)")
    ap.add_argument("--keep", type=Path, help="keep the flight logs in this directory")
    args = ap.parse_args()
    with busy_core(args.busy), tempfile.TemporaryDirectory() as tmp_s:
        tmp = args.keep or Path(tmp_s)
        tmp.mkdir(parents=True, exist_ok=True)
        for rate in args.rates:
            r = run(rate, args.seconds, tmp, args.rt)
            print(
                f"{r['rate_hz']:.0f} Hz, {r['ticks']} ticks in hold: "
                f"lateness median {r['lateness_median_ms']:.3f} ms, "
                f"p99 {r['lateness_p99_ms']:.3f} ms, max {r['lateness_max_ms']:.2f} ms, "
                f"overruns {r['overruns']}, "
                f"daemon CPU {r['cpu_pct']:.1f} %, writer CPU {r['writer_cpu_pct']:.1f} %, "
                f"RSS max {r['rss_max_mb']:.1f} MB, log {r['log_mb_per_min']:.1f} MB/min; "
                f"PWM step p99 {r['step_p99_us']:.1f} µs, max {r['step_max_us']:.0f} µs, "
                f"spikes {r['spikes_per_s']:.2f}/s"
                + (" [one core busy]" if args.busy else "")
                + (" [SCHED_FIFO]" if args.rt else ""),
                flush=True,
            )


if __name__ == "__main__":
    main()
