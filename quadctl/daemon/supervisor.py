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

from quadctl.autopilot.profiles import facts, mode_name
from quadctl.core.types import VehicleState
from quadctl.daemon.flight import ARMED_STATES, Flight, State, tilt_rad
from quadctl.settings import Config, FailsafeParams
from quadctl.trajectory_file import Limits

# ArduPilot's own words when it disarms itself in the air (events.cpp announce_failsafe,
# crash_check.cpp): an automatic disarm with a reason. A pilot's disarm (stick, switch, a
# ground station) says nothing.
AUTOPILOT_FAILSAFE_DISARM_TEXTS = ("Failsafe - Disarming", "Crash: Disarming")
DISARM_TEXT_WINDOW_S = 2.0  # a STATUSTEXT this long before the disarm is seen explains it

Verdict = tuple[str, str]  # (hold | land | handover | cut, reason)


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
    # ArduPilot: why its failover script is not there any more (its reports stopped); None
    # while it reports, and on PX4
    failover_lost: str | None = None
    link_hint: str = ""  # MavlinkLink.silence_hint(): what arrived on a link never heard
    # The newest attitude's and position's ages as the telemetry rule judged them (a pause
    # of the daemon's own not counted: daemon.pause; before both have arrived, as they
    # stand), and when the autopilot measured them; nan before the first of each.
    att_age_s: float = math.nan
    pos_age_s: float = math.nan
    att_measured_s: float = math.nan
    pos_measured_s: float = math.nan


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


def readiness(fs: FailsafeParams, obs: Observation, autopilot: str) -> tuple[State, str]:
    """Not armed: the state the connection is in, and why not ready ("" when ready).

    An autopilot armed without us (a daemon restarted by systemd in flight finds the
    vehicle in the autopilot's failover; or another operator armed it) is left alone:
    quadctl sends it nothing and waits for its disarm."""
    hb_age = obs.heartbeat_age_s
    if hb_age > fs.heartbeat_timeout_s:
        since = f" for {hb_age:.1f} s" if math.isfinite(hb_age) else " yet"
        why = "no autopilot heartbeat" + since + obs.link_hint
        return State.DISCONNECTED, why
    if not obs.fresh:
        return State.CONNECTED, obs.why_not_fresh
    if obs.autopilot_armed:
        mode = obs.autopilot_mode
        where = "" if mode is None else f" in {mode_name(autopilot, mode)}"
        return State.CONNECTED, (
            f"autopilot is armed{where}, not by this daemon: it flies (or idles) by itself; "
            "quadctl sends nothing and waits for its disarm"
        )
    return State.READY, ""


def autopilot_disarm_reason(obs: Observation) -> str:
    """Why the autopilot disarmed in flight, as far as it said: the autopilot owns the
    motors in every profile, so they stopped with it. ArduPilot names its own disarms
    (its failsafes, its crash check) in a STATUSTEXT just before; a pilot's disarm (stick,
    switch, another ground station) comes without a word."""
    since = obs.now_s - DISARM_TEXT_WINDOW_S
    texts = [t for ts, t in obs.statustexts if ts >= since]
    named = [t for t in texts if any(k in t for k in AUTOPILOT_FAILSAFE_DISARM_TEXTS)]
    if named:
        return f"autopilot disarmed itself in flight: {named[-1]}; its motors stopped with it"
    return "autopilot disarmed under us, no reason given (a pilot's disarm); its motors stopped"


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


def geofence_rule(
    fs: FailsafeParams, limits: Limits, state: VehicleState, landing: bool = False
) -> Verdict | None:
    """Outside the box: ``on_geofence`` (land where it is, by default). Further out than
    ``fence_cut_margin_m`` (if set): cut, the hard fence.

    While the vehicle lands, the floor is not checked: it is going down to the ground
    wherever the estimate puts it, and a barometer's height drifts by decimetres over a
    flight (PX4 SIH on its own baro: 0.5 m below the take-off point by the touchdown), so
    the floor would turn the landing into a failsafe, or with a hard fence into a cut, near
    the ground. The sides and the ceiling hold while landing, and the floor everywhere else."""
    lo, hi = limits.fence_min_m, limits.fence_max_m
    for i, axis in enumerate("xyz"):
        p = state.pos_m[i]
        if landing and axis == "z" and p < lo[i]:
            continue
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


def failover_rule(obs: Observation) -> Verdict | None:
    """The autopilot's failover is gone in flight (ArduPilot's script stopped: SCR_ENABLE set
    to 0, a Lua error): nothing would land the vehicle if quadctl died now. quadctl lands
    it while it still can (passthrough: ArduPilot flies quadctl's attitude target once the
    script no longer puts the pulse widths on)."""
    return None if obs.failover_lost is None else ("land", obs.failover_lost)


class Supervisor:
    """Runs the rules each tick, in order, and applies their verdicts to the flight."""

    def __init__(self, config: Config, limits: Limits) -> None:
        self.fs = config.daemon.failsafe
        self.limits = limits
        self.autopilot = facts(config.daemon.link.profile).autopilot
        self.not_ready_reason = "no autopilot heartbeat yet"

    def step(self, obs: Observation, flight: Flight) -> None:
        fs, now = self.fs, obs.now_s
        if flight.state not in ARMED_STATES:
            if flight.arming or flight.motor_testing:
                return  # the arm (or motor test) handler owns the state until it is done
            state, self.not_ready_reason = readiness(fs, obs, self.autopilot)
            flight.transition(state, self.not_ready_reason or "heartbeat and fresh telemetry")
            return

        if flight.armed_confirmed and not obs.autopilot_armed:
            if flight.disarm_pending or flight.landed or flight.state == State.ARMED:
                flight.disarmed("autopilot disarmed")
            elif flight.state == State.AUTOPILOT:
                flight.disarmed("autopilot disarmed: its own flight ended")
            else:
                flight.failsafe(now, "cut", autopilot_disarm_reason(obs))
                flight.disarmed("autopilot disarmed")
            return
        if flight.state == State.AUTOPILOT:
            return  # it flies until it disarms; only a kill (commands) still acts
        mode = obs.autopilot_mode
        if flight.armed_mode is not None and mode is not None and mode != flight.armed_mode:
            flight.autopilot_took_over(now, (
                f"autopilot left {mode_name(self.autopilot, flight.armed_mode)} for "
                f"{mode_name(self.autopilot, mode)}: it flies the vehicle (its failover, its "
                "own failsafe or a pilot's switch)"))  # fmt: skip
            return
        verdicts = [heartbeat_rule(fs, obs), telemetry_rule(fs, obs)]
        if obs.fresh and obs.state is not None:
            verdicts += [
                tilt_rule(fs, obs.state),
                geofence_rule(fs, self.limits, obs.state, flight.landing()),
            ]
        verdicts += [loop_rule(fs, obs), failover_rule(obs)]
        for verdict in verdicts:
            if verdict is not None:
                flight.failsafe(now, *verdict)
        if flight.landing_overdue(now):
            flight.failsafe(now, "cut", f"landing not complete after {fs.land_timeout_s:g} s")
