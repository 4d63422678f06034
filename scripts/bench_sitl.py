#!/usr/bin/env python3
"""The real-firmware flights of the tier, in calm air and in wind, measured for the README.

    scripts/bench_sitl.py [--groups ardupilot-passthrough,ardupilot-guided] [--runs 1]
                          [--wind 3] [--turbulence 1] [--noisy] [--out DIR]

Each run is one session of ``tests/sitl/session.py`` (the firmware started fresh in its own
``unshare -n`` namespace, the shipped parameter file loaded, the daemon and the CLI flying
the paper's circle for 20 s), without the set-up mistakes, with the firmware's own motor
outputs (SERVO_OUTPUT_RAW at 50 Hz) recorded on the ground station's link. "wind" sets
ArduCopter SITL's ``SIM_WIND_SPD`` / ``SIM_WIND_DIR`` / ``SIM_WIND_TURB`` after the file;
"wind+noise" (``--noisy``) adds SITL's IMU vibration noise (``NOISY_SITL``).

Reported per run: tracking RMS and max (the autopilot's own estimate, the first 10 s of the
circle skipped, as the tier), the firmware's motor outputs step to step during tracking
(p99 of |ΔPWM| at 50 Hz: how smooth what the motors got was, for every profile alike), the
daemon's own PWM step p99 (passthrough: what it commanded, per tick), touchdown speed, and
failsafes. The builds come from QUADCTL_ARDUCOPTER_SITL (scripts/_sitl_env.sh sets it to
../shared/sitl/ when there). Real time: about 80 s a run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from quadctl.recorder import read_log  # noqa: E402
from quadctl.sim import sitl  # noqa: E402
from quadctl.tools.summary import STATE_NAMES, summarize, touchdown_speed_m_s  # noqa: E402

SESSION = REPO / "tests" / "sitl" / "session.py"
# ArduCopter SITL's own noise (libraries/SITL/SITL.cpp): motor vibration on the IMU as a
# factor of motor speed (SIM_ACC1_RND, m/s²; SIM_GYR1_RND, deg/s), as a real frame has.
NOISY_SITL = {"SIM_ACC1_RND": 3.0, "SIM_GYR1_RND": 3.0}
SKIP_TRACKING_S = 10.0  # as summarize() and the tier: the circle's transfer and first lap


def run_session(group: str, out: Path, extra: dict[str, float]) -> dict[str, Any]:
    sets = [f"--set={k}={v:g}" for k, v in extra.items()]
    argv = sitl.netns_command([sys.executable, str(SESSION), "--group", group, "--out",
                               str(out), "--no-mistakes", "--outputs", *sets])  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900)
    report_path = out / "report.json"
    if not report_path.exists():
        raise RuntimeError(f"{group}: no report (exit {proc.returncode}): {proc.stderr[-1500:]}")
    report: dict[str, Any] = json.loads(report_path.read_text())
    return report


def firmware_output_step_p99_us(report: dict[str, Any], log: Any) -> float:
    """p99 of |ΔPWM| between consecutive SERVO_OUTPUT_RAW samples, motors 1-4, while
    tracking (after the skipped start), on the autopilot's clock."""
    rows = np.array(report.get("outputs") or [], dtype=float)
    if rows.size == 0:
        return float("nan")
    state, timing = log.topic("/state"), log.topic("/timing")
    n = min(len(state), len(timing))
    code = np.array([r["state"] for r in timing[:n]])
    t_ap = np.array([r["pos_time_s"] for r in state[:n]], dtype=float)  # autopilot's clock
    tracking = np.flatnonzero(code == STATE_NAMES.index("tracking"))
    if tracking.size == 0:
        return float("nan")
    lo, hi = t_ap[tracking[0]] + SKIP_TRACKING_S, t_ap[tracking[-1]]
    t_out = rows[:, 0] / 1e6
    sel = (t_out >= lo) & (t_out <= hi)
    pwm = rows[sel, 1:5]
    if len(pwm) < 3:
        return float("nan")
    return float(np.percentile(np.abs(np.diff(pwm, axis=0)), 99))


def measure(group: str, condition: str, report: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"group": group, "air": condition, "error": report.get("error")}
    log_path = (report.get("flight") or {}).get("log")
    if not log_path:
        return row
    log = read_log(log_path)
    s = summarize(log, SKIP_TRACKING_S)
    row |= {
        "rms_cm": round(s.rms_err_m * 100, 2),
        "max_cm": round(s.max_err_m * 100, 2),
        "firmware_step_p99_us": round(firmware_output_step_p99_us(report, log), 1),
        "daemon_step_p99_us": round(s.pwm_steps.step_p99_us, 1)
        if s.profile == "ardupilot-passthrough"
        else None,
        "touchdown_m_s": round(touchdown_speed_m_s(log), 2),
        "failsafes": [f["reason"] for f in s.failsafes],
        "log": log_path,
    }
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--groups", default="ardupilot-passthrough,ardupilot-guided")
    parser.add_argument("--runs", type=int, default=1, help="runs per group and condition")
    parser.add_argument("--wind", type=float, default=3.0, help="SIM_WIND_SPD, m/s")
    parser.add_argument("--turbulence", type=float, default=1.0, help="SIM_WIND_TURB, m/s")
    parser.add_argument(
        "--noisy", action="store_true",
        help="a third condition: the wind, with SITL's IMU noise raised (NOISY_SITL: "
        "SIM_ACC1_RND, SIM_GYR1_RND, motor vibration)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, help="keep the sessions here")
    args = parser.parse_args()
    if sitl.binary_for("ardupilot") is None:
        print(f"bench_sitl: {sitl.missing_reason('ardupilot')}", file=sys.stderr)
        return 2
    base = args.out or Path(tempfile.mkdtemp(prefix="quadctl-bench-sitl-"))
    conditions = {
        "calm": {},
        "wind": {"SIM_WIND_SPD": args.wind, "SIM_WIND_DIR": 45.0, "SIM_WIND_TURB": args.turbulence},
    }
    if args.noisy:  # issue 22: the realistic vehicle on the real firmware
        conditions["wind+noise"] = {**conditions["wind"], **NOISY_SITL}
    rows = []
    for group in args.groups.split(","):
        for condition, extra in conditions.items():
            for k in range(args.runs):
                out = base / f"{group}-{condition}-{k}"
                out.mkdir(parents=True, exist_ok=True)
                row = measure(group, condition, run_session(group, out, extra))
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"\nwind: SIM_WIND_SPD {args.wind:g} m/s from 45 deg, SIM_WIND_TURB {args.turbulence:g}")
    print("| profile | air | tracking RMS / max (cm) | firmware ΔPWM p99 (µs, 50 Hz) "
          "| daemon ΔPWM p99 (µs, per tick) | touchdown (m/s) | failsafes |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        if "rms_cm" not in r:
            print(f"| {r['group']} | {r['air']} | — | — | — | — | {r['error']} |")
            continue
        daemon = "—" if r["daemon_step_p99_us"] is None else f"{r['daemon_step_p99_us']:g}"
        print(f"| {r['group']} | {r['air']} | {r['rms_cm']:g} / {r['max_cm']:g} | "
              f"{r['firmware_step_p99_us']:g} | {daemon} | {r['touchdown_m_s']:g} | "
              f"{'; '.join(r['failsafes']) or 'none'} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
