"""The failsafe rules: what was observed, and when, in; a verdict (action, reason) out.

Each rule is a function of an ``Observation`` and the thresholds of the config;
``Supervisor.step`` runs them in order each tick and applies what they find to the
``Flight`` (the strongest action wins there). Nothing here reads a clock or a socket, so
the virtual-time tests run the same rules the daemon does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from quadctl.core.params import ATTITUDE_TARGET_PROFILES, Config, FailsafeParams
from quadctl.core.types import VehicleState
from quadctl.daemon.flight import ARMED_STATES, Flight, State, tilt_rad
from quadctl.trajectory_file import Limits

# ArduPilot's own words when it disarms itself in the air believing it has landed
# (events.cpp announce_failsafe, crash_check.cpp): an automatic disarm with a reason. A
# pilot's disarm (stick, switch, a ground station) and DISARM_DELAY's say nothing.
AUTOPILOT_FAILSAFE_DISARM_TEXTS = ("Failsafe - Disarming", "Crash: Disarming")
DISARM_TEXT_WINDOW_S = 2.0  # a STATUSTEXT this long before the disarm is seen explains it

Verdict = tuple[str, str]  # (hold | land | cut, reason)


@dataclass(frozen=True)
class Observation:
    """What one tick knows, all on the daemon's monotonic clock (s)."""

    now_s: float
    state: VehicleState | None  # the newest telemetry, fresh or not
    fresh: bool  # usable for control
    why_not_fresh: str
    heartbeat_age_s: float  # inf before the first
    autopilot_armed: bool
    autopilot_mode: int | None
    statustexts: Sequence[tuple[float, str]]  # (received s, text), newest last
    loop_starved: str | None = None  # LoopHealth's verdict: why the loop cannot keep its rate


def telemetry_verdict(
    fs: FailsafeParams,
    state: VehicleState,
    att_age_s: float,
    pos_age_s: float,
    rates_hz: Sequence[tuple[str, float]],
    invalid_dropped: int,
) -> tuple[bool, str]:
    """Whether the telemetry may fly the vehicle: (fresh, why not)."""
    if att_age_s > fs.telemetry_timeout_s or pos_age_s > fs.telemetry_timeout_s:
        extra = f", {invalid_dropped} invalid messages dropped" if invalid_dropped else ""
        return (
            False,
            f"telemetry stale (attitude {att_age_s:.2f} s, position {pos_age_s:.2f} s old{extra})",
        )
    for name, rate in rates_hz:  # each counted over the last second
        if rate < fs.telemetry_min_rate_hz:
            return False, f"{name} at {rate:.0f} Hz, below {fs.telemetry_min_rate_hz:g} Hz"
    if not state.is_finite():
        return False, "non-finite state"
    return True, ""


def readiness(fs: FailsafeParams, obs: Observation) -> tuple[State, str]:
    """Not armed: the state the connection is in, and why not ready ("" when ready)."""
    hb_age = obs.heartbeat_age_s
    if hb_age > fs.heartbeat_timeout_s:
        since = f" for {hb_age:.1f} s" if math.isfinite(hb_age) else " yet"
        why = "no autopilot heartbeat" + since
        return State.DISCONNECTED, why
    if not obs.fresh:
        return State.CONNECTED, obs.why_not_fresh
    if obs.autopilot_armed:
        return State.CONNECTED, "autopilot is armed by someone else: disarm it first"
    return State.READY, ""


def autopilot_disarm_verdict(fs: FailsafeParams, obs: Observation) -> Verdict:
    """What to do now that the autopilot disarmed in flight, and why.

    ArduPilot names the disarms it makes itself believing the vehicle landed (its RC,
    battery or GCS failsafe, its crash check) in a STATUSTEXT; the configured
    ``on_autopilot_failsafe_disarm`` applies (default land: ArduPilot was wrong about
    the landing, and the passthrough outputs still obey us). Any other disarm comes
    without a word: a pilot's stick or switch, another ground station, or DISARM_DELAY
    (which the audit refuses to arm with). A pilot's disarm must stop the motors, so
    ``on_autopilot_disarm`` defaults to cut.
    """
    since = obs.now_s - DISARM_TEXT_WINDOW_S
    texts = [t for ts, t in obs.statustexts if ts >= since]
    named = [t for t in texts if any(k in t for k in AUTOPILOT_FAILSAFE_DISARM_TEXTS)]
    if named:
        return fs.on_autopilot_failsafe_disarm, f"autopilot disarmed itself in flight: {named[-1]}"
    return (
        fs.on_autopilot_disarm,
        "autopilot disarmed under us, no reason given (a pilot's disarm, or DISARM_DELAY)",
    )


def heartbeat_rule(fs: FailsafeParams, obs: Observation) -> Verdict | None:
    if obs.heartbeat_age_s > fs.heartbeat_timeout_s:
        return fs.on_heartbeat_loss, f"autopilot heartbeat lost ({obs.heartbeat_age_s:.1f} s)"
    return None


def telemetry_rule(fs: FailsafeParams, obs: Observation) -> Verdict | None:
    return None if obs.fresh else (fs.on_telemetry_loss, obs.why_not_fresh)


def tilt_rule(fs: FailsafeParams, state: VehicleState) -> Verdict | None:
    tilt = tilt_rad(state)
    if tilt > fs.tilt_max_rad:
        return fs.on_tilt, (
            f"tilt {math.degrees(tilt):.0f}° beyond {math.degrees(fs.tilt_max_rad):.0f}°"
        )
    return None


def geofence_rule(fs: FailsafeParams, limits: Limits, state: VehicleState) -> Verdict | None:
    """Outside the box: ``on_geofence`` (land where it is, by default). Further out than
    ``fence_cut_margin_m`` (if set): cut, the hard fence."""
    lo, hi = limits.fence_min_m, limits.fence_max_m
    for i, axis in enumerate("xyz"):
        p = state.pos_m[i]
        if not lo[i] <= p <= hi[i]:
            where = f"geofence: {axis} = {p:.2f} m outside [{lo[i]:g}, {hi[i]:g}]"
            beyond_m = max(lo[i] - p, p - hi[i])
            margin = fs.fence_cut_margin_m
            if margin is not None and beyond_m > margin:
                return "cut", f"{where}, more than {margin:g} m beyond (fence_cut_margin_m)"
            return fs.on_geofence, where
    return None


def loop_rule(fs: FailsafeParams, obs: Observation) -> Verdict | None:
    return None if obs.loop_starved is None else (fs.on_loop_starved, obs.loop_starved)


class Supervisor:
    """Runs the rules each tick, in order, and applies their verdicts to the flight."""

    def __init__(self, config: Config, limits: Limits) -> None:
        self.fs = config.daemon.failsafe
        self.limits = limits
        # With an attitude target the autopilot drives the motors: disarmed, they stop,
        # whatever its reason; there is nothing left to land with.
        self.autopilot_owns_motors = config.daemon.link.profile in ATTITUDE_TARGET_PROFILES
        self.not_ready_reason = "no autopilot heartbeat yet"

    def step(self, obs: Observation, flight: Flight) -> None:
        fs, now = self.fs, obs.now_s
        if flight.state not in ARMED_STATES:
            if flight.arming:
                return  # the arm handler owns the state until the autopilot answers
            state, self.not_ready_reason = readiness(fs, obs)
            flight.transition(state, self.not_ready_reason or "heartbeat and fresh telemetry")
            return

        disarmed_under_us = flight.armed_confirmed and not obs.autopilot_armed
        if disarmed_under_us and not flight.landing_after_autopilot_disarm:
            if flight.disarm_pending or flight.landed or flight.state == State.ARMED:
                flight.disarmed("autopilot disarmed")
                return
            action, reason = autopilot_disarm_verdict(fs, obs)
            if self.autopilot_owns_motors and action != "cut":
                action, reason = "cut", f"{reason}; its motors stopped with it"
            flight.failsafe(now, action, reason)
            if action == "cut":
                flight.disarmed("autopilot disarmed")
                return
            # Passthrough outputs follow our overrides whether it is armed or not: land.
            flight.landing_after_autopilot_disarm = True
        if flight.landing_after_autopilot_disarm and (flight.landed or flight.kill_requested):
            flight.disarmed("autopilot disarmed (its failsafe), landed")
            return
        verdicts = [heartbeat_rule(fs, obs)]
        mode = obs.autopilot_mode
        if flight.armed_mode is not None and mode is not None and mode != flight.armed_mode:
            why = f"autopilot mode changed {flight.armed_mode} → {mode}"
            verdicts.append((fs.on_autopilot_mode_change, why))
            flight.armed_mode = mode  # report a further change again, not this one every tick
        verdicts.append(telemetry_rule(fs, obs))
        if obs.fresh and obs.state is not None:
            verdicts += [tilt_rule(fs, obs.state), geofence_rule(fs, self.limits, obs.state)]
        verdicts.append(loop_rule(fs, obs))
        for verdict in verdicts:
            if verdict is not None:
                flight.failsafe(now, *verdict)
        if flight.landing_overdue(now):
            flight.failsafe(now, "cut", f"landing not complete after {fs.land_timeout_s:g} s")
