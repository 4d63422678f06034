#!/usr/bin/env python3
"""Benchmark: per-tick cost of Controller.step and the plant's real-time factor.

Usage: .venv/bin/python scripts/bench_controller.py [--ticks 20000] [--repeats 5]

Controller: states and references recorded from the paper scenario (so the branches
and magnitudes are the real ones) are fed to a fresh controller; each call is timed
with perf_counter_ns. Plant: RK4 steps at the config's rate under the paper's gust.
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
from quadctl.core.types import VehicleState
from quadctl.sim.disturbance import PaperGust
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import paper_scenario

CONFIG = Path(__file__).resolve().parent.parent / "config" / "s500.yaml"


def bench_controller(ticks: int) -> tuple[float, float]:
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
    for s, r in zip(states, refs, strict=True):
        t0 = clock()
        ctl.step(s, r, dt)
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
    medians, p99s, rtfs = [], [], []
    for i in range(args.repeats):
        med, p99 = bench_controller(args.ticks)
        rtf = bench_plant(10.0)
        medians.append(med)
        p99s.append(p99)
        rtfs.append(rtf)
        print(
            f"run {i + 1}: Controller.step median {med:.1f} us, p99 {p99:.1f} us "
            f"({args.ticks} ticks); plant {rtf:.1f}x real time at {cfg.sim.rate_hz:g} Hz RK4"
        )
    print(
        f"median of {args.repeats} runs: step median {statistics.median(medians):.1f} us, "
        f"p99 {statistics.median(p99s):.1f} us; plant {statistics.median(rtfs):.1f}x real time"
    )


if __name__ == "__main__":
    main()
