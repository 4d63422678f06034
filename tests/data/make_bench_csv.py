"""Generate tests/data/bench_rcbenchmark.csv: a synthetic RCbenchmark 1580 export.

Thrust follows the paper's eq. 82 inverted at each ESC step, the reaction torque its
eq. 83 line, each with bench-like noise (thrust σ 0.02 N, torque σ 0.3 mN m), seed 82.
Run: python tests/data/make_bench_csv.py
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

A2, A1, A0 = -13.0701, 227.6249, 1036.3
SLOPE, OFFSET = 72.17, -0.047
G0 = 9.80665


def main() -> None:
    rng = np.random.default_rng(82)
    out = Path(__file__).with_name("bench_rcbenchmark.csv")
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "Time (s)",
                "ESC signal (µs)",
                "Thrust (kgf)",
                "Torque (N·m)",
                "Voltage (V)",
                "Current (A)",
            ]
        )
        for k, pw in enumerate(range(1100, 1960, 10)):
            rise = pw - A0
            thrust = 2 * rise / (A1 + np.sqrt(A1 * A1 + 4 * A2 * rise))  # eq. 82 inverse
            torque = (thrust - OFFSET) / SLOPE  # eq. 83
            thrust_meas = thrust + rng.normal(0, 0.02)
            torque_meas = torque + rng.normal(0, 0.0003)
            w.writerow([f"{0.5 * k:.1f}", pw, f"{thrust_meas / G0:.5f}", f"{-torque_meas:.6f}",
                        "12.30", f"{0.5 + 1.2 * thrust:.2f}"])  # fmt: skip


if __name__ == "__main__":
    main()
