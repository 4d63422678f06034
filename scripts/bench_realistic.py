#!/usr/bin/env python3
"""Benchmark: the realistic vehicle through the real daemon, as issue 22's table flew it.

Usage: .venv/bin/python scripts/bench_realistic.py [--duration 40] [--configs A.yaml B.yaml]

For each config and each vehicle, ``quadctl demo`` as a user runs it (the simulated
ArduPilot peer and the daemon as processes on loopback UDP, real time, SCHED_FIFO, the
paper's circle under its gust), with the peer's plant and telemetry set to:

  ideal      the paper's vehicle: instant motors, exact telemetry;
  realistic  30 ms motors (``sim.motor_time_constant_s``), 5 ms of telemetry latency and an
             EKF with 5 mm / 0.5 mrad / 5 mrad/s of noise: the row of issue 22's table that
             tipped the shipped gains over in the take-off.

Printed per flight, from its MCAP log: tracking RMS against the (noisy) telemetry, PWM step
p99 and spikes per second over the tracking, the share of ticks with a motor at a limit,
and every failsafe.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from quadctl.config import load_config  # noqa: E402
from quadctl.recorder import read_log  # noqa: E402
from quadctl.tools.demo import run_demo  # noqa: E402
from quadctl.tools.summary import summarize  # noqa: E402

VEHICLES: dict[str, tuple[float, tuple[str, ...]]] = {
    # name → (the plant's motor lag s, quadctl sim's options)
    "ideal": (0.0, ()),
    "realistic": (0.03, ("--latency", "0.005", "--noise-pos", "0.005", "--noise-att", "0.0005",
                         "--noise-rate", "0.005", "--seed", "1")),
}  # fmt: skip


def fly(config: Path, vehicle: str, duration_s: float, tmp: Path) -> str:
    lag_s, sim_args = VEHICLES[vehicle]
    doc = yaml.safe_load(load_config(config).document)
    doc["sim"]["motor_time_constant_s"] = lag_s  # the plant's; the daemon does not read it
    path = tmp / f"{config.stem}-{vehicle}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    out = tmp / f"{config.stem}-{vehicle}"
    code = run_demo(path, out, duration_s, sim_args=sim_args)
    logs = sorted((out / "logs").glob("*.mcap"))
    if not logs:
        return f"{config.name:<22} {vehicle:<10} no log (demo exit {code})"
    s = summarize(read_log(logs[-1]))
    cut = "; ".join(f"{e['reason']} ({e['action']})" for e in s.failsafes)
    return (
        f"{config.name:<22} {vehicle:<10} RMS {100 * s.rms_err_m:6.2f} cm  PWM step p99 "
        f"{s.pwm_steps.step_p99_us:6.1f} us  spikes {s.pwm_steps.spikes_per_s:6.1f}/s  at a "
        f"limit {100 * s.saturated_fraction:5.1f} %  failsafes: {cut or 'none'}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=40.0)
    configs = [REPO / "config" / "s500.yaml", REPO / "config" / "s500-realistic.yaml"]
    ap.add_argument("--configs", type=Path, nargs="+", default=configs)
    ap.add_argument("--vehicles", nargs="+", choices=sorted(VEHICLES), default=sorted(VEHICLES))
    args = ap.parse_args()
    lines = []
    with tempfile.TemporaryDirectory() as tmp_s:
        for config in args.configs:
            for vehicle in args.vehicles:
                lines.append(fly(config, vehicle, args.duration, Path(tmp_s)))
                print(lines[-1], flush=True)
    print("\n".join(["", "summary", *lines]))


if __name__ == "__main__":
    main()
