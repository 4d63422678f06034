"""Flight summaries computed from a FlightLog alone (what the demo and replay print)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadctl.autopilot.profiles import flew_attitude_targets
from quadctl.recorder import FlightLog

# A single-tick PWM excursion: a step of more than this that the next tick reverses.
SPIKE_US = 100.0


@dataclass(frozen=True)
class PwmSteps:
    """How smooth a run of motor commands is, tick to tick."""

    step_p99_us: float  # over all motors' |ΔPWM|
    step_max_us: float
    spikes_per_s: float  # ticks with some motor out of line with both neighbours


def pwm_steps(pwm_us: np.ndarray, tick_s: float, valid: np.ndarray | None = None) -> PwmSteps:
    """Tick-to-tick steps of (N, motors) commands; only between consecutive ``valid`` ticks.

    A spike (one tick's command stepping > SPIKE_US away from both neighbours, in
    opposite directions) is the signature of a measurement glitch, not of flying.
    """
    ok = np.ones(len(pwm_us), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    step = np.diff(pwm_us, axis=0)
    pair = ok[1:] & ok[:-1]
    big = np.abs(step) > SPIKE_US
    spikes = big[:-1] & big[1:] & (np.sign(step[:-1]) != np.sign(step[1:]))
    spikes &= (pair[:-1] & pair[1:])[:, None]
    steps = np.abs(step[pair])
    if steps.size == 0:
        return PwmSteps(math.nan, math.nan, math.nan)
    return PwmSteps(
        step_p99_us=float(np.percentile(steps, 99)),
        step_max_us=float(steps.max()),
        spikes_per_s=float(spikes.any(axis=1).sum() / (ok.sum() * tick_s)),
    )


@dataclass(frozen=True)
class Summary:
    duration_s: float
    ticks: int
    rate_hz: float
    lateness_median_ms: float
    lateness_p99_ms: float
    overruns: int
    telemetry_age_p99_ms: float
    # The same over the ticks the telemetry's arrivals drove (tick on arrival: the log's
    # ``loop`` events with ``driven_by``), and their share of all ticks; NaN and 0 if none.
    following_age_p99_ms: float
    following_share: float
    tracking_s: float
    rms_err_m: float
    max_err_m: float
    rms_err_axis_m: tuple[float, float, float]
    pwm_min_us: float
    pwm_max_us: float
    pwm_steps: PwmSteps  # over controlled ticks
    saturated_fraction: float
    transitions: list[dict[str, Any]]
    failsafes: list[dict[str, Any]]
    profile: str = "ardupilot-passthrough"
    # U1 asked over controlled ticks (N): what an attitude-target profile sends as thrust
    thrust_cmd_range_n: tuple[float, float] = (math.nan, math.nan)


def _arr(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def following_telemetry(t_s: np.ndarray, events: list[dict[str, Any]]) -> np.ndarray:
    """Which ticks (by their ``t_s``) ran while the telemetry's arrivals drove the loop:
    from each ``loop`` event saying ``driven_by`` "telemetry" to the next saying "clock".
    An event is logged in the slack after the tick that changed the driver: the ticks that
    start after it run under the new one."""
    following = np.zeros(t_s.shape, dtype=bool)
    since: float | None = None
    for e in events:
        driver = e.get("driven_by") if e.get("kind") == "loop" else None
        if driver == "telemetry" and since is None:
            since = float(e["t_s"])
        elif driver == "clock" and since is not None:
            following |= (t_s >= since) & (t_s < float(e["t_s"]))
            since = None
    if since is not None:
        following |= t_s >= since
    return following


def summarize(log: FlightLog, skip_tracking_s: float = 10.0) -> Summary:
    timing = log.topic("/timing")
    state = log.topic("/state")
    ref = log.topic("/reference")
    motors = log.topic("/motors")
    events = log.topic("/events")
    n = min(len(timing), len(state), len(ref), len(motors))
    if n == 0:
        raise ValueError(f"{log.path}: no ticks in the log")
    t = _arr(timing[:n], "t_s")
    lateness = _arr(timing[:n], "lateness_s") * 1e3
    age = np.maximum(_arr(timing[:n], "att_age_s"), _arr(timing[:n], "pos_age_s")) * 1e3
    st = _arr(timing[:n], "state").astype(int)
    tracking = np.flatnonzero(st == log.state_index("tracking"))
    sel = np.zeros(n, dtype=bool)
    tracking_s = 0.0
    if tracking.size:
        t_start = t[tracking[0]]
        tracking_s = float(t[tracking[-1]] - t_start)
        sel[tracking] = t[tracking] >= t_start + skip_tracking_s
    pos = np.array([r["pos_m"] for r in state[:n]], dtype=float)
    pos_ref = np.array([r["pos_m"] for r in ref[:n]], dtype=float)
    err = pos_ref[sel] - pos[sel]
    dist = np.linalg.norm(err, axis=1) if err.size else np.array([math.nan])
    pwm = np.array([r["pwm_sent_us"] for r in motors[:n]], dtype=float)
    controlled = _arr(motors[:n], "controlled") > 0
    saturated = _arr(motors[:n], "saturated") > 0
    wrench = log.topic("/wrench")[:n]
    thrust = np.array([r["thrust_cmd_n"] for r in wrench], dtype=float)[controlled[: len(wrench)]]
    thrust = thrust[np.isfinite(thrust)]
    duration = float(t[-1] - t[0]) if n > 1 else 0.0
    finite_age = age[np.isfinite(age)]
    following = following_telemetry(t, events)
    following_age = age[following & np.isfinite(age)]
    return Summary(
        duration_s=duration,
        ticks=n,
        rate_hz=(n - 1) / duration if duration > 0 else math.nan,
        lateness_median_ms=float(np.median(lateness)),
        lateness_p99_ms=float(np.percentile(lateness, 99)),
        overruns=int(_arr(timing[:n], "overruns")[-1]),
        telemetry_age_p99_ms=float(np.percentile(finite_age, 99)) if finite_age.size else math.nan,
        following_age_p99_ms=float(np.percentile(following_age, 99))
        if following_age.size
        else math.nan,
        following_share=float(following.mean()),
        tracking_s=tracking_s,
        rms_err_m=float(np.sqrt(np.mean(dist**2))),
        max_err_m=float(np.max(dist)),
        rms_err_axis_m=tuple(float(v) for v in np.sqrt(np.mean(err**2, axis=0)))
        if err.size
        else (math.nan,) * 3,  # type: ignore[arg-type]
        pwm_min_us=float(pwm.min()),
        pwm_max_us=float(pwm.max()),
        pwm_steps=pwm_steps(
            np.array([r["pwm_cmd_us"] for r in motors[:n]], dtype=float),
            duration / max(n - 1, 1),
            controlled,
        ),
        saturated_fraction=float(saturated[controlled].mean()) if controlled.any() else 0.0,
        transitions=[e for e in events if e.get("kind") == "transition"],
        failsafes=[e for e in events if e.get("kind") == "failsafe"],
        profile=log.metadata.get("quadctl", {}).get("profile", "ardupilot-passthrough"),
        thrust_cmd_range_n=(float(thrust.min()), float(thrust.max()))
        if thrust.size
        else (math.nan, math.nan),
    )


def touchdown_speed_m_s(log: FlightLog, window_s: float = 0.5) -> float:
    """The largest vertical speed (the autopilot's estimate) in the last ``window_s`` of the
    landing: how hard it came down."""
    timing, state = log.topic("/timing"), log.topic("/state")
    n = min(len(timing), len(state))
    t = _arr(timing[:n], "t_s")
    code = _arr(timing[:n], "state").astype(int)
    vz = np.array([r["vel_m_s"][2] for r in state[:n]], dtype=float)
    landing = np.flatnonzero(code == log.state_index("landing"))
    if landing.size == 0:
        return math.nan
    end = t[landing[-1]]
    window = (t > end - window_s) & (t <= end)
    return float(np.max(np.abs(vz[window])))


def _pwm_lines(s: Summary) -> list[str]:
    return [
        f"PWM sent {s.pwm_min_us:.0f} .. {s.pwm_max_us:.0f} us; mixer saturated on "
        f"{100 * s.saturated_fraction:.1f} % of controlled ticks",
        f"PWM steps (controlled ticks): p99 {s.pwm_steps.step_p99_us:.1f} us, "
        f"max {s.pwm_steps.step_max_us:.0f} us; "
        f"{s.pwm_steps.spikes_per_s:.2f} single-tick spikes/s",
    ]


def _attitude_target_lines(s: Summary) -> list[str]:
    lo, hi = s.thrust_cmd_range_n
    return [
        f"{s.profile}: attitude targets with U1 {lo:.2f} .. {hi:.2f} N (controlled ticks); "
        "the autopilot's loops and mixer drive the motors (their pulse widths are not in "
        "this log)"
    ]


def format_summary(s: Summary) -> str:
    lines = [
        f"flight: {s.duration_s:.1f} s, {s.ticks} ticks ({s.rate_hz:.1f} Hz achieved), "
        f"{s.overruns} overruns",
        f"tick start lateness: median {s.lateness_median_ms:.3f} ms, "
        f"p99 {s.lateness_p99_ms:.3f} ms; "
        f"telemetry age p99 {s.telemetry_age_p99_ms:.2f} ms ("
        + (
            f"{s.following_age_p99_ms:.2f} ms over the {100 * s.following_share:.0f} % of ticks "
            "that followed the telemetry's arrivals)"
            if s.following_share > 0
            else "the loop's own clock drove every tick)"
        ),
        f"tracking ({s.tracking_s:.1f} s, first 10 s skipped): RMS {100 * s.rms_err_m:.2f} cm, "
        f"max {100 * s.max_err_m:.2f} cm; per axis "
        + " / ".join(f"{100 * v:.2f}" for v in s.rms_err_axis_m)
        + " cm",
        *(_attitude_target_lines(s) if flew_attitude_targets(s.profile) else _pwm_lines(s)),
        "transitions: " + ", ".join(f"{e['from']}→{e['to']}" for e in s.transitions),
        "failsafes: "
        + (
            "none"
            if not s.failsafes
            else "; ".join(f"{e['reason']} ({e['action']})" for e in s.failsafes)
        ),
    ]
    return "\n".join(lines)
