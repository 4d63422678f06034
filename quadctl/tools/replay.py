"""Offline work on a flight's MCAP: re-run the controller, export CSV, the detailed table.

``rerun`` feeds the logged state and reference of every controlled tick through a fresh
controller, reset exactly as the flight's was (the ``controller_reset`` event). With the
flight's own config it must reproduce the logged motor commands bit for bit: the
controller has no clock and no randomness, the log stores every input as a JSON float
(which round-trips exactly, the tick's and the samples' times included), and dt is
the configured period. With other gains it shows
what they would have commanded on the same telemetry.
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import quadctl
from quadctl.autopilot.profiles import flew_attitude_targets
from quadctl.core.control.controller import ndo_controller, position_controller
from quadctl.core.types import Reference, SampleTimes, VehicleState
from quadctl.core.vec import vec3
from quadctl.recorder import FlightLog
from quadctl.recorder.layout import TICK_LAYOUT
from quadctl.recorder.reader import platform_id
from quadctl.settings import Config

Progress = Callable[[int, int], None]


def stderr_progress(label: str) -> Progress:
    """A progress callback that redraws one stderr line (only on a terminal)."""
    last = [-1]

    def show(done: int, total: int) -> None:
        pct = 100 * done // max(total, 1)
        if pct != last[0] and sys.stderr.isatty():
            last[0] = pct
            print(
                f"\r{label}: {pct:3d} %",
                end="" if done < total else "\n",
                file=sys.stderr,
                flush=True,
            )

    return show


# A re-run is bit for bit only where the flight's arithmetic is repeated exactly: the same
# quadctl, Python and numpy on the same kind of CPU (numpy dispatches SIMD kernels by CPU
# feature, and libm's transcendental functions differ between builds). Elsewhere the
# float64 rounding differs in the last bits, and the observers carry it on: a 0.5 log
# re-run on another x86 machine differed by at most 5e-12 µs. A change to the law moves a
# command by far more than this bound (the smallest gain change a tune makes: ~1e-3 µs).
RERUN_TOLERANCE_US = 1e-6


@dataclass(frozen=True)
class RerunResult:
    ticks: int  # controlled ticks re-run
    identical: int  # ticks whose four PWM commands equal the logged ones exactly
    max_abs_diff_us: float
    logged_pwm_us: np.ndarray  # (ticks, 4)
    rerun_pwm_us: np.ndarray  # (ticks, 4)
    t_s: np.ndarray

    @property
    def exact(self) -> bool:
        return self.ticks > 0 and self.identical == self.ticks

    def holds(self, same_platform: bool) -> bool:
        """Exact where the flight's arithmetic repeats (same version and platform); within
        RERUN_TOLERANCE_US where it cannot."""
        if same_platform:
            return self.exact
        return self.ticks > 0 and self.max_abs_diff_us <= RERUN_TOLERANCE_US


def _state(d: dict[str, Any]) -> VehicleState:
    return VehicleState(
        vec3(d["pos_m"]), vec3(d["vel_m_s"]), vec3(d["euler_rad"]), vec3(d["euler_rate_rad_s"])
    )


def _times(tick: dict[str, dict[str, Any]]) -> SampleTimes | None:
    """The tick's and its samples' times, as the daemon gave them (None in older logs)."""
    st = tick["/state"]
    if "pos_time_s" not in st:
        return None
    return SampleTimes(
        float(tick["/timing"]["t_s"]), float(st["pos_time_s"]), float(st["att_time_s"])
    )


def _ticks(log: FlightLog) -> list[tuple[int, dict[str, dict[str, Any]]]]:
    """Tick messages grouped per tick: [(log_time, {topic: message})], in log order."""
    topics = [t for t, _ in TICK_LAYOUT]
    lists = [log.messages.get(t, []) for t in topics]
    n = min(len(x) for x in lists)
    return [(lists[0][i][0], {t: lists[k][i][1] for k, t in enumerate(topics)}) for i in range(n)]


def rerun(log: FlightLog, config: Config, progress: Progress | None = None) -> RerunResult:
    # The controller the flight flew: an attitude-target profile's position subsystem alone.
    profile = log.metadata.get("quadctl", {}).get("profile", "")
    ctl = (
        position_controller(config.vehicle, config.gains_for(profile))
        if flew_attitude_targets(profile)
        else ndo_controller(config.vehicle, config.gains)
    )
    dt = 1.0 / float(log.metadata.get("quadctl", {}).get("rate_hz", config.loop.rate_hz))
    resets = sorted(
        (t, e) for t, e in log.messages.get("/events", []) if e.get("kind") == "controller_reset"
    )
    ticks = _ticks(log)
    logged, fresh, times = [], [], []
    next_reset = 0
    for i, (t_ns, tick) in enumerate(ticks):
        while next_reset < len(resets) and resets[next_reset][0] <= t_ns:
            e = resets[next_reset][1]
            ctl.reset(_state(e["state"]), thrust_n=float(e["thrust_n"]))
            next_reset += 1
        if not tick["/motors"]["controlled"]:
            continue
        ref = tick["/reference"]
        reference = Reference(
            vec3(ref["pos_m"]), vec3(ref["vel_m_s"]), vec3(ref["acc_m_s2"]),
            ref["yaw_rad"], ref["yaw_rate_rad_s"], ref["yaw_acc_rad_s2"],
        )  # fmt: skip
        state = _state(tick["/state"])
        # The interval the daemon integrated over (logs before 0.5 have the period only).
        tick_dt = float(tick["/timing"].get("dt_s", dt))
        out = ctl.step(state, reference, tick_dt, _times(tick))
        logged.append(tick["/motors"]["pwm_cmd_us"])
        fresh.append(out.pwm_us)
        times.append(tick["/timing"]["t_s"])
        if progress is not None and i % 500 == 0:
            progress(i, len(ticks))
    if progress is not None:
        progress(len(ticks), len(ticks))
    a, b = np.array(logged, dtype=float).reshape(-1, 4), np.array(fresh, dtype=float).reshape(-1, 4)
    same = int(np.sum(np.all(a == b, axis=1)))
    return RerunResult(
        len(a), same, float(np.max(np.abs(a - b))) if len(a) else math.nan, a, b, np.array(times)
    )


def export_csv(log: FlightLog, out_dir: str | Path, progress: Progress | None = None) -> list[Path]:
    """One CSV per channel; array fields become name_0, name_1, …; the first column is log time."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    total = sum(len(v) for v in log.messages.values())
    done = 0
    for topic, items in sorted(log.messages.items()):
        if not items:
            continue
        path = out / (topic.strip("/").replace("/", "_") + ".csv")
        keys: list[str] = []
        for _, m in items:
            keys.extend(k for k in m if k not in keys)
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            header = ["log_time_ns"]
            for k in keys:
                v = items[0][1].get(k)
                header += [f"{k}_{i}" for i in range(len(v))] if isinstance(v, list) else [k]
            w.writerow(header)
            for t, m in items:
                row: list[Any] = [t]
                for k in keys:
                    v = m.get(k)
                    row += v if isinstance(v, list) else [v if not isinstance(v, dict) else str(v)]
                w.writerow(row)
                done += 1
                if progress is not None and done % 2000 == 0:
                    progress(done, total)
        written.append(path)
    if progress is not None:
        progress(total, total)
    return written


def detail_table(log: FlightLog) -> str:
    """Observer estimates and per-motor saturation: the replay table beyond ``summarize``."""
    ticks = _ticks(log)
    controlled = [tk for _, tk in ticks if tk["/motors"]["controlled"]]
    if not controlled:
        return "no controlled ticks"
    d_pos = np.array([tk["/observer"]["dist_pos_m_s2"] for tk in controlled], dtype=float)
    d_att = np.array([tk["/observer"]["dist_att_rad_s2"] for tk in controlled], dtype=float)
    pwm = np.array([tk["/motors"]["pwm_cmd_us"] for tk in controlled], dtype=float)
    err = np.array([tk["/errors"]["pos_err_m"] for tk in controlled], dtype=float)
    lo, hi = float(np.nanmin(pwm)), float(np.nanmax(pwm))
    vehicle = log.metadata.get("vehicle", {})
    pwm_max = float(vehicle.get("pwm_max_us", 2000.0))
    a0 = 1036.3
    if "pwm" in vehicle:
        import json

        a0 = float(json.loads(vehicle["pwm"])["a0_us"])
    rate = len(controlled)
    lines = [
        "observer d̂_p (m/s²)   mean " + " / ".join(f"{v:+.3f}" for v in d_pos.mean(axis=0))
        + "   max |.| " + " / ".join(f"{v:.3f}" for v in np.abs(d_pos).max(axis=0)),
        "observer d̂_Θ (rad/s²) mean " + " / ".join(f"{v:+.3f}" for v in d_att.mean(axis=0))
        + "   max |.| " + " / ".join(f"{v:.3f}" for v in np.abs(d_att).max(axis=0)),
        "position error max (cm, every controlled tick: take-off and touchdown too) x / y / z "
        + " / ".join(f"{100 * v:.2f}" for v in np.abs(err).max(axis=0)),
        f"PWM commanded {lo:.0f} .. {hi:.0f} us",
    ]  # fmt: skip
    at_limit = (pwm <= a0 + 1e-6) | (pwm >= pwm_max - 1e-6)
    lines.append(
        "time at a motor limit (%) "
        + " / ".join(
            f"m{i + 1} {100 * at_limit[:, i].sum() / rate:.1f}" for i in range(pwm.shape[1])
        )
    )
    return "\n".join(lines)


def rerun_report(log: FlightLog, result: RerunResult, other_config: str | None
                 ) -> tuple[list[str], bool]:  # fmt: skip
    """What ``replay --rerun`` says of ``result`` (the log re-run with its own config, or
    with ``other_config``'s gains), and whether it holds: bit for bit where the flight's
    version and platform are this one's, within RERUN_TOLERANCE_US where they are not."""
    which = other_config or "the flight's own config"
    lines = [
        f"rerun with {which}: {result.ticks} controlled ticks, {result.identical} identical, "
        f"max |ΔPWM| {result.max_abs_diff_us:.6g} us" + (" — bit for bit" if result.exact else "")
    ]
    if other_config and result.ticks:
        diff_us = result.rerun_pwm_us - result.logged_pwm_us
        lines.append(
            f"  other gains vs flown: ΔPWM RMS {np.sqrt(np.mean(diff_us**2)):.1f} us; "
            f"PWM range flown "
            f"{result.logged_pwm_us.min():.0f}..{result.logged_pwm_us.max():.0f}, "
            f"rerun {result.rerun_pwm_us.min():.0f}..{result.rerun_pwm_us.max():.0f} us"
        )
    meta = log.metadata.get("quadctl", {})
    flown_by, flown_on = meta.get("version"), meta.get("platform")
    here = platform_id()
    same = flown_by == quadctl.__version__ and flown_on == here
    if not result.exact:
        verdict = (
            "the same, so it must be exact"
            if same
            else f"the last bits may differ; it must hold within {RERUN_TOLERANCE_US:g} us"
        )
        lines.append(
            f"  (flown by quadctl {flown_by or 'unknown'} on "
            f"{flown_on or 'an unrecorded platform'}, re-run by {quadctl.__version__} on "
            f"{here}: {verdict})"
        )
    return lines, result.holds(same)
