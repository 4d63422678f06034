#!/usr/bin/env python3
"""Benchmark: per-tick cost of Controller.step and the plant's real-time factor.

Usage: .venv/bin/python scripts/bench_controller.py [--ticks 20000] [--repeats 5]

Controller: states and references recorded from the paper scenario (so the branches
and magnitudes are the real ones) are fed to a fresh controller; each call is timed
with perf_counter_ns, twice: "in step" (no sample times, as in-process flights) and
"timed" (sample times 0–2 ms before the tick and a tick without a new position sample
every fifth, as the daemon runs it: observer intervals, d̂ extrapolation, prediction).
Plant: RK4 steps at the config's rate under the paper's gust.
Each figure is reported per repeat and as the median over repeats, since this is a
shared 2-core machine.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from quadctl.config import load_config
from quadctl.core.control.controller import ndo_controller
from quadctl.core.trajectory import paper_circle
from quadctl.core.types import SampleTimes, VehicleState
from quadctl.sim.disturbance import PaperGust
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import paper_scenario

CONFIG = Path(__file__).resolve().parent.parent / "config" / "s500.yaml"


def bench_controller(ticks: int, timed: bool) -> tuple[float, float]:
    cfg = load_config(CONFIG)
    rate = cfg.loop.rate_hz
    rec = paper_scenario(cfg, "ndo", duration_s=ticks / rate)
    traj = paper_circle()
    rates = np.gradient(rec.euler_rad, 1 / rate, axis=0)
    states = [
        VehicleState(tuple(p), (0.0, 0.0, 0.0), tuple(e), tuple(r))  # type: ignore[arg-type]
        for p, e, r in zip(rec.pos_m.tolist(), rec.euler_rad.tolist(), rates.tolist(), strict=True)
    ]
    refs = [traj.sample(t) for t in rec.t_s.tolist()]
    ctl = ndo_controller(cfg.vehicle, cfg.gains)
    ctl.reset(states[0])
    dt = 1 / rate
    clock = time.perf_counter_ns
    costs = []
    pos_s = 0.0
    for k, (s, r) in enumerate(zip(states, refs, strict=True)):
        times = None
        if timed:  # as the daemon runs it: samples 0–2 ms old, every 5th tick no new position
            tick_s = k * dt
            pos_s = pos_s if k % 5 == 4 else tick_s - 0.001 * (k % 2)
            times = SampleTimes(tick_s, pos_s, tick_s - 0.001 * (k % 3))
        t0 = clock()
        ctl.step(s, r, dt, times)
        costs.append(clock() - t0)
    us = np.array(costs) / 1000
    return float(np.median(us)), float(np.percentile(us, 99))


def bench_plant(seconds: float) -> float:
    cfg = load_config(CONFIG)
    plant = Plant(cfg.vehicle, cfg.sim, PaperGust())
    plant.reset(pos_m=(0.0, 0.5, 1.0), hover=True)
    t0 = time.perf_counter()
    plant.advance(seconds)
    return seconds / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}")
    runs: dict[str, list[tuple[float, float]]] = {"in step": [], "timed": []}
    rtfs = []
    for i in range(args.repeats):
        for name in runs:
            runs[name].append(bench_controller(args.ticks, timed=name == "timed"))
        rtfs.append(bench_plant(10.0))
        print(
            f"run {i + 1}: Controller.step median / p99 "
            + ", ".join(f"{n} {v[-1][0]:.1f} / {v[-1][1]:.1f} us" for n, v in runs.items())
            + f" ({args.ticks} ticks); plant {rtfs[-1]:.1f}x real time at {cfg.sim.rate_hz:g} Hz"
        )
    print(
        f"median of {args.repeats} runs: step median / p99 "
        + ", ".join(
            f"{n} {statistics.median(m for m, _ in v):.1f} / "
            f"{statistics.median(p for _, p in v):.1f} us"
            for n, v in runs.items()
        )
        + f"; plant {statistics.median(rtfs):.1f}x real time"
    )


if __name__ == "__main__":
    main()
