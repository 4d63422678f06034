#!/usr/bin/env python3
"""Benchmark: motor-command smoothness when telemetry arrives out of step with the loop.

Usage: .venv/bin/python scripts/bench_smoothness.py [--seconds 40] [--seeds 3]

In process (faster than real time), the S500 flies the paper's circle (eq. 84) under the
paper's gust for --seconds, three ways:
  in step   every tick measures the plant (what `quadctl simulate` does);
  link      telemetry as a link delivers it (LinkTiming: 250 Hz from a 400 Hz autopilot
            loop on a clock 50 ppm fast, 0–2 ms late, ms time stamps); the controller gets
            the samples' times as the daemon makes them (stamps placed by StampClock);
  exact     the same telemetry with its true measurement times (the best the times can do);
  untimed   the same telemetry, every tick taken as a new sample one period after the last
            (what the daemon did before it used the samples' times).
Reported per case, median over --seeds link seeds: PWM step p99 and max, single-tick
spikes per second, and RMS position error, over t ≥ 10 s (as `quadctl simulate`).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from quadctl.config import load_config
from quadctl.sim.scenario import LinkTiming, paper_scenario
from quadctl.tools.summary import pwm_steps

REPO = Path(__file__).resolve().parent.parent


def circle(seconds: float, link: LinkTiming | None) -> dict[str, float]:
    config = load_config(REPO / "config" / "s500.yaml")
    rec = paper_scenario(config, "ndo", seconds, link=link)
    sel = rec.t_s >= 10.0
    steps = pwm_steps(rec.pwm_us[sel], 1.0 / config.loop.rate_hz)
    err = np.linalg.norm(rec.pos_m[sel] - rec.pos_ref_m[sel], axis=1)
    return {**vars(steps), "rms_err_cm": 100 * float(np.sqrt(np.mean(err**2)))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    cases = {
        "in step": lambda seed: None,  # deterministic: one run is all of them
        "link": lambda seed: LinkTiming(seed=seed),
        "exact": lambda seed: LinkTiming(seed=seed, times="exact"),
        "untimed": lambda seed: LinkTiming(seed=seed, times="none"),
    }
    for name, make in cases.items():
        seeds = range(1 if name == "in step" else args.seeds)
        runs = [circle(args.seconds, make(seed)) for seed in seeds]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        print(
            f"{name:9s}: PWM step p99 {med['step_p99_us']:6.1f} µs, "
            f"max {med['step_max_us']:5.0f} µs, "
            f"spikes {med['spikes_per_s']:5.2f}/s, RMS error {med['rms_err_cm']:.2f} cm "
            f"(median of {len(runs)} runs)",
            flush=True,
        )


if __name__ == "__main__":
    main()
