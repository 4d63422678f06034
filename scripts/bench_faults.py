#!/usr/bin/env python3
"""Benchmark: the loop's achieved rate and tick-start lateness under the link faults and
the flood that the test suite injects (where the tests assert behaviour, not speed).

Usage: .venv/bin/python scripts/bench_faults.py [--seconds 10] [--runs 3] [--rt] [--busy]

One hover of the real daemon against the simulated peer, through the suite's fault proxy
(tests/faultproxy.py) on loopback UDP; phases of --seconds each: a clean link; 10 % loss;
30 % loss (both with 0–3 ms jitter, 5 % duplicated, 5 % reordered, both ways); clean
again; a hostile flood at 10× the telemetry rate (NaN, 1e30, bad CRC, wrong target,
random bytes). Per phase, from the flight's MCAP (its first 0.5 s left out): achieved
rate (ticks per second of log time), overruns, and lateness median/p99, with the flood's
p99 as a ratio of the clean phase before it. --runs repeats the whole flight and prints
each run, then the median of each number. --rt runs the daemon SCHED_FIFO 50 (as the
systemd unit); --busy keeps one core spinning meanwhile.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _bench import REPO, busy_core, hover_flight

sys.path.insert(0, str(REPO))

from quadctl.recorder import read_log
from tests.faultproxy import FaultProxy, Faults
from tests.test_flood import EXPECTED_HZ, hostile

LOSSY = {"jitter_s": 0.003, "duplicate": 0.05, "reorder": 0.05}
PHASES = ["clean", "loss 10 %", "loss 30 %", "clean again", "flood 10×"]


def one_run(seconds: float, tmp: Path, rt: bool) -> dict[str, dict[str, float]]:
    proxies: list[FaultProxy] = []

    def through_proxy(sim_port: int) -> int:
        proxies.append(FaultProxy(sim_port, Faults(), seed=1))
        return proxies[0].port

    spans: list[tuple[str, int, int]] = []
    with hover_flight(tmp, [], None, rt, link_port=through_proxy) as flight:
        proxy = proxies[0]
        for name in PHASES:
            if name.startswith("loss"):
                proxy.faults = Faults(loss=float(name.split()[1]) / 100, **LOSSY)  # type: ignore[arg-type]
            else:
                proxy.faults = Faults()
            if name.startswith("flood"):
                proxy.flood(hostile(), rate_hz=10 * EXPECTED_HZ, seconds=seconds + 1.0)
            t0 = time.time_ns()
            time.sleep(seconds)
            spans.append((name, t0 + 500_000_000, time.time_ns()))
        proxy.faults = Faults()  # the landing on a clean link
    proxies[0].close()
    timing = read_log(flight.log_path).messages["/timing"]
    out: dict[str, dict[str, float]] = {}
    for name, a, b in spans:
        rows = [m for t, m in timing if a <= t <= b]
        lat = np.array([m["lateness_s"] for m in rows]) * 1e3
        span_s = rows[-1]["t_s"] - rows[0]["t_s"]
        out[name] = {
            "rate_hz": (len(rows) - 1) / span_s,
            "overruns": rows[-1]["overruns"] - rows[0]["overruns"],
            "lateness_median_ms": float(np.median(lat)),
            "lateness_p99_ms": float(np.percentile(lat, 99)),
        }
    out["flood 10×"]["p99_vs_clean"] = (
        out["flood 10×"]["lateness_p99_ms"] / out["clean again"]["lateness_p99_ms"]
    )
    return out


def _line(name: str, r: dict[str, float]) -> str:
    text = (
        f"  {name:12s} {r['rate_hz']:6.1f} Hz, overruns {r['overruns']:4.0f}, lateness median "
        f"{r['lateness_median_ms']:.3f} ms, p99 {r['lateness_p99_ms']:.3f} ms"
    )
    if "p99_vs_clean" in r:
        text += f" ({r['p99_vs_clean']:.2f}× the clean p99 before it)"
    return text


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each phase")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rt", action="store_true", help="run the daemon SCHED_FIFO 50 (root)")
    ap.add_argument("--busy", action="store_true", help="keep one core busy meanwhile")
    args = ap.parse_args()
    runs = []
    with busy_core(args.busy), tempfile.TemporaryDirectory() as tmp_s:
        for k in range(args.runs):
            run = one_run(args.seconds, Path(tmp_s) / f"run{k}", args.rt)
            runs.append(run)
            print(
                f"run {k + 1}"
                + (" [SCHED_FIFO]" if args.rt else "")
                + (" [busy]" if args.busy else "")
            )
            for name in PHASES:
                print(_line(name, run[name]), flush=True)
    print(f"median of {len(runs)} runs")
    for name in PHASES:
        keys = runs[0][name].keys()
        print(_line(name, {k: statistics.median(r[name][k] for r in runs) for k in keys}))


if __name__ == "__main__":
    main()
