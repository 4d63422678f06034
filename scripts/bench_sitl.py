#!/usr/bin/env python3
"""The real-firmware flights of the tier, in calm air and in wind, measured for the README.

    scripts/bench_sitl.py [--groups ardupilot-passthrough,ardupilot-guided] [--runs 1]
                          [--wind 3] [--turbulence 1] [--noisy] [--circle-s 40]
                          [--faults kill,stop,cut] [--calm-only | --wind-only] [--mavproxy]
                          [--out DIR]

Each run is one session of ``tests/sitl/session.py`` (the firmware started fresh in its own
``unshare -n`` namespace, the shipped parameter file loaded, the daemon and the CLI flying
the paper's circle for 20 s), without the set-up mistakes, with the firmware's own motor
outputs (SERVO_OUTPUT_RAW at 50 Hz) recorded on the ground station's link. "wind" sets
ArduCopter SITL's ``SIM_WIND_SPD`` / ``SIM_WIND_DIR`` / ``SIM_WIND_TURB`` after the file;
"wind+noise" (``--noisy``) adds SITL's IMU vibration noise (``NOISY_SITL``).

Reported per run: the observer's path RMS (a ground station on the autopilot's other link:
its estimate's distance from the circle about the take-off point, the estimate as the
vehicle armed, over 30 s from 16 s after the take-off; the paper's 40 s circle by default;
and the same about the EKF origin, where quadctl 0.7 and older flew its trajectories),
tracking RMS and max (the daemon's log: the autopilot's
own estimate against the reference in time, the first 10 s of the circle skipped, as the
tier), the firmware's motor outputs step to step during tracking
(p99 of |ΔPWM| at 50 Hz: how smooth what the motors got was, for every profile alike), the
daemon's own PWM step p99 (passthrough: what it commanded, per tick), touchdown speed, and
failsafes; with ``--faults``, each fault flight after the circle (the daemon killed, frozen,
cut off mid-circle) as the observer judged it; with ``--mavproxy``, each run without and
then with MAVProxy connected beside the daemon (its column says which). The builds come from
QUADCTL_ARDUCOPTER_SITL (scripts/_sitl_env.sh sets it to ../shared/sitl/ when there). Real
time: about 100 s a run with the 40 s circle, 30 s more per fault.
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
from quadctl.tools.summary import summarize, touchdown_speed_m_s  # noqa: E402
from tests.sitl.observer import at_arm_ned_m, judge, path_rms_m  # noqa: E402

SESSION = REPO / "tests" / "sitl" / "session.py"
# ArduCopter SITL's own noise (libraries/SITL/SITL.cpp): motor vibration on the IMU as a
# factor of motor speed (SIM_ACC1_RND, m/s²; SIM_GYR1_RND, deg/s), as a real frame has.
NOISY_SITL = {"SIM_ACC1_RND": 3.0, "SIM_GYR1_RND": 3.0}
SKIP_TRACKING_S = 10.0  # as summarize() and the tier: the circle's transfer and first lap
PATH_FROM_S, PATH_SPAN_S = 16.0, 30.0  # the observer's window, from the take-off command


def run_session(group: str, out: Path, extra: dict[str, float], circle_s: float, faults: str,
                tree: Path | None = None, gps: bool = False, mavproxy: bool = False,
                ) -> dict[str, Any]:  # fmt: skip
    sets = [f"--set={k}={v:g}" for k, v in extra.items()]
    if mavproxy:
        sets.append("--mavproxy")
    if tree is not None:
        sets.append(f"--tree={tree}")
    if gps:
        sets.append("--gps")
    argv = sitl.netns_command([sys.executable, str(SESSION), "--group", group, "--out",
                               str(out), "--no-mistakes", "--outputs", f"--circle-s={circle_s:g}",
                               f"--faults={faults}", *sets])  # fmt: skip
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
    tracking = np.flatnonzero(code == log.state_index("tracking"))
    if tracking.size == 0:
        return float("nan")
    lo, hi = t_ap[tracking[0]] + SKIP_TRACKING_S, t_ap[tracking[-1]]
    t_out = rows[:, 0] / 1e6
    sel = (t_out >= lo) & (t_out <= hi)
    pwm = rows[sel, 1:5]
    if len(pwm) < 3:
        return float("nan")
    return float(np.percentile(np.abs(np.diff(pwm, axis=0)), 99))


def script_cost(report: dict[str, Any]) -> dict[str, Any] | None:
    """What the firmware logged of the failover script and its own main loop while armed
    (the dataflash log in the SITL's directory): each script run's time (µs) and memory
    (SCR, with SCR_DEBUG_OPTS 8), the main loop's long loops and worst loop time (PM)."""
    from pymavlink import mavutil

    logs = sorted((Path(report["firmware_log"]).parent / "logs").glob("*.BIN"))
    if not logs:
        return None
    runs: list[float] = []
    mem: list[float] = []
    long_loops = loops = 0
    max_loop_us = 0.0
    for path in logs:
        log = mavutil.mavlink_connection(str(path))
        while (msg := log.recv_match(type=["SCR", "PM"])) is not None:
            if msg.get_type() == "SCR":
                runs.append(float(msg.Runtime))
                mem.append(float(msg.Total_mem))
            else:
                long_loops, loops = long_loops + int(msg.NLon), loops + int(msg.NL)
                max_loop_us = max(max_loop_us, float(msg.MaxT))
    if not runs:
        return None
    r = np.array(runs)
    return {
        "script_runs": len(runs),
        "script_run_us_p50": round(float(np.percentile(r, 50)), 1),
        "script_run_us_p99": round(float(np.percentile(r, 99)), 1),
        "script_run_us_max": round(float(r.max()), 1),
        "script_mem_max_kb": round(max(mem) / 1024, 1),
        "main_long_loops": f"{long_loops} of {loops}",
        "main_loop_max_us": max_loop_us,
    }


def measure(group: str, condition: str, report: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"group": group, "air": condition, "error": report.get("error")}
    log_path = (report.get("flight") or {}).get("log")
    if not log_path:
        return row
    log = read_log(log_path)
    s = summarize(log, SKIP_TRACKING_S)
    flight = report["flight"]
    track, t0 = flight["track"], flight["t_takeoff"] + PATH_FROM_S
    takeoff_point = at_arm_ned_m(track)
    path = None if takeoff_point is None else path_rms_m(track, takeoff_point, t0, PATH_SPAN_S)
    # quadctl 0.7 and older flew its trajectories from the EKF origin, not the take-off point: an
    # older tree (--trees) is judged against the circle where it put it.
    path_origin = path_rms_m(track, (0.0, 0.0, 0.0), t0, PATH_SPAN_S)
    row |= {
        "path_rms_cm": None if path is None else round(path * 100, 2),
        "path_rms_from_ekf_origin_cm": None if path_origin is None else round(path_origin * 100, 2),
        "rms_cm": round(s.rms_err_m * 100, 2),
        "max_cm": round(s.max_err_m * 100, 2),
        "firmware_step_p99_us": round(firmware_output_step_p99_us(report, log), 1),
        "daemon_step_p99_us": round(s.pwm_steps.step_p99_us, 1)
        if s.profile == "ardupilot-passthrough"
        else None,
        "touchdown_m_s": round(touchdown_speed_m_s(log), 2),
        "failsafes": [f["reason"] for f in s.failsafes],
        "log": log_path,
        "faults": [
            {"fault": f["fault"], **judge(f["track"], f["t_fault"], f["ground_down_m"])}
            for f in report.get("faults", [])
            if "track" in f
        ],
        "script_cost": script_cost(report) if group.startswith("ardupilot") else None,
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
    parser.add_argument("--circle-s", type=float, default=40.0, help="the circle's duration, s")
    parser.add_argument("--faults", default="", help="fault flights after it: kill,stop,cut")
    parser.add_argument(
        "--script-cost", action="store_true",
        help="ArduPilot: log the failover script's run time and memory (SCR_DEBUG_OPTS 8) "
        "and report them with the main loop's, from the firmware's own log",
    )  # fmt: skip
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--calm-only", action="store_true")
    which.add_argument("--wind-only", action="store_true")
    parser.add_argument(
        "--trees",
        default="",
        help="comma-separated checkouts to fly alternately with this one ('.': this one), each "
        "its own daemon, config and parameter files under this tree's harness and observer",
    )
    parser.add_argument(
        "--px4-gps",
        action="store_true",
        help="px4-offboard: SIH's own GPS and barometer instead of motion capture",
    )
    parser.add_argument(
        "--mavproxy",
        action="store_true",
        help="ArduPilot: each run flown twice, alternately without and with MAVProxy (a "
        "ground station) connected beside the daemon",
    )
    parser.add_argument("--out", type=Path, default=None, help="keep the sessions here")
    args = parser.parse_args()
    for autopilot in {
        "px4" if g.startswith("px4") else "ardupilot" for g in args.groups.split(",")
    }:
        if sitl.binary_for(autopilot) is None:
            print(f"bench_sitl: {sitl.missing_reason(autopilot)}", file=sys.stderr)
            return 2
    base = args.out or Path(tempfile.mkdtemp(prefix="quadctl-bench-sitl-"))
    conditions = {
        "calm": {},
        "wind": {"SIM_WIND_SPD": args.wind, "SIM_WIND_DIR": 45.0, "SIM_WIND_TURB": args.turbulence},
    }
    if args.noisy:  # the realistic vehicle on the real firmware
        conditions["wind+noise"] = {**conditions["wind"], **NOISY_SITL}
    if args.calm_only:
        conditions = {"calm": {}}
    elif args.wind_only:
        conditions.pop("calm")
    trees = [None if t == "." else Path(t).resolve() for t in args.trees.split(",") if t] or [None]
    gcs = (False, True) if args.mavproxy else (False,)
    variants = [(tree, beside) for tree in trees for beside in gcs]
    rows = []
    for group in args.groups.split(","):
        for condition, extra in conditions.items():
            for k in range(args.runs):
                for i, (tree, beside) in enumerate(variants):  # alternately: the machine drifts
                    out = base / f"{group}-{condition}-{k}-{i}"
                    out.mkdir(parents=True, exist_ok=True)
                    sets = extra | ({"SCR_DEBUG_OPTS": 8.0} if args.script_cost else {})
                    report = run_session(group, out, sets, args.circle_s, args.faults, tree,
                                         args.px4_gps, beside)  # fmt: skip
                    row = measure(group, condition, report)
                    row["tree"] = str(tree or ".")
                    row["mavproxy"] = beside
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    print(f"\nwind: SIM_WIND_SPD {args.wind:g} m/s from 45 deg, SIM_WIND_TURB {args.turbulence:g}")
    print("| profile | air | observer path RMS (cm; from the EKF origin) | tracking RMS / max (cm) "
          "| firmware ΔPWM p99 (µs, 50 Hz) | daemon ΔPWM p99 (µs, per tick) | touchdown (m/s) "
          "| failsafes |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        if "rms_cm" not in r:
            print(f"| {r['group']} | {r['air']} | — | — | — | — | — | {r['error']} |")
            continue
        daemon = "—" if r["daemon_step_p99_us"] is None else f"{r['daemon_step_p99_us']:g}"
        path = f"{r['path_rms_cm']} ({r['path_rms_from_ekf_origin_cm']})"
        beside = ", MAVProxy beside" if r["mavproxy"] else ""
        print(f"| {r['group']} ({r['tree']}{beside}) | {r['air']} | {path} | {r['rms_cm']:g} / "
              f"{r['max_cm']:g} | {r['firmware_step_p99_us']:g} | {daemon} | "
              f"{r['touchdown_m_s']:g} | {'; '.join(r['failsafes']) or 'none'} |")  # fmt: skip
    for r in rows:
        if r.get("script_cost"):
            print(f"\n{r['group']} {r['air']}: failover script {r['script_cost']}")
    faults = [(r, f) for r in rows for f in r.get("faults", [])]
    if faults:
        print("\n| profile | air | fault | max tilt (deg) | touchdown after (s) | at (m/s) "
              "| moved (m) | disarmed after touchdown (s) | armed again |")  # fmt: skip
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r, f in faults:

            def num(v: Any) -> str:
                return "—" if v is None else f"{v:.2f}"

            print(f"| {r['group']} | {r['air']} | {f['fault']} | {num(f['tilt_max_deg'])} | "
                  f"{num(f['touchdown_s'])} | {num(f['touchdown_speed_m_s'])} | "
                  f"{num(f['horizontal_max_m'])} | {num(f['disarm_after_touchdown_s'])} | "
                  f"{f['armed_again']} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
