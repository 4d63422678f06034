"""The flight daemon: a fixed-rate control loop, the flight state machine and its failsafes.

One asyncio process. The control loop is scheduled by absolute deadlines: it sleeps on
the event loop until shortly before the deadline (so telemetry, the heartbeat and the
control socket are served meanwhile), then waits the last stretch with ``time.sleep``,
which is precise to ~0.1 ms where the event loop's timer is rounded up to whole
milliseconds. Before each tick it drains the link, so the tick uses the freshest
telemetry. Log writing happens in another process (``recorder``); nothing in a tick waits
for I/O.

States (every transition is logged with its reason)::

    DISCONNECTED → CONNECTED (heartbeat) → READY (fresh telemetry, checks pass)
    → ARMED (idle) → TAKEOFF → HOLD ⇄ TRACKING → LANDING → DISARMED → READY …
    plus FAILSAFE (hold, land or cut, with its reason) from any armed state.

Motor safety, enforced in one place (``_gate``): nothing above the minimum unless the
autopilot reports armed and we are in an armed state; nothing above idle unless a
controller is flying; ``kill`` and every stop send the minimum on every motor and keep
sending it until the autopilot is disarmed (never a release to the RC receiver). One
exception, configured: when ArduPilot disarms itself in the air on a failsafe that it
names (it believed the vehicle landed), the passthrough outputs still obey us, and the
daemon lands before it stops (``on_autopilot_failsafe_disarm``).

Before every arm the autopilot's parameters are audited against the profile
(``quadctl.audit``); a mismatch refuses the arm unless ``daemon.audit`` is ``warn``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import math
import os
import signal
import time
from collections.abc import Coroutine
from dataclasses import asdict
from enum import StrEnum
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

import quadctl
from quadctl.audit import Finding, first_problem, full_audit
from quadctl.control_socket import ControlServer
from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import ndo_controller
from quadctl.core.params import Config
from quadctl.core.trajectory import (
    Hover,
    Quintic,
    Segment,
    Trajectory,
    TrajectorySequence,
    brake,
    takeoff,
)
from quadctl.core.types import ControlOutput, Reference, SampleTimes, VehicleState
from quadctl.mavlink.codec import vehicle_state
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.params import NoAnswer, ParamReader
from quadctl.mavlink.profiles import ArduPilotPassthrough, NoOutput, OutputProfile
from quadctl.mavlink.signing import load_key
from quadctl.preflight import read_audit_params, read_rc_inputs
from quadctl.recorder import KIND_LINK, LogWriter
from quadctl.sdnotify import Notifier
from quadctl.trajectory_file import Limits, TrajectoryError, trajectory_from_any, validate_async

log = logging.getLogger("quadctl.daemon")
MAV = mavlink2

FINE_WAIT_S = 0.0015  # the last stretch before a deadline is waited with time.sleep
GC_SLACK_S = 0.002  # collect garbage only when the next tick is at least this far off
BLIND_DESCENT_FRACTION = 0.9  # thrust/weight while descending without telemetry
BLIND_LIMIT_S = 5.0  # blind flight longer than this cuts the motors
TOUCHDOWN_HEIGHT_M = 0.05
TOUCHDOWN_SPEED_M_S = 0.15
TOUCHDOWN_HOLD_S = 0.3
LAND_BELOW_GROUND_M = 0.2  # the landing reference ends this far below the ground: a firm touchdown
STATUSTEXT_KEEP = 10
# ArduPilot's own words when it disarms itself in the air believing it has landed
# (events.cpp announce_failsafe, crash_check.cpp): an automatic disarm with a reason. A
# pilot's disarm (stick, switch, a ground station) and DISARM_DELAY's say nothing.
AUTOPILOT_FAILSAFE_DISARM_TEXTS = ("Failsafe - Disarming", "Crash: Disarming")
DISARM_TEXT_WINDOW_S = 2.0  # a STATUSTEXT this long before the disarm is seen explains it


class State(StrEnum):
    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    READY = "ready"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    TRACKING = "tracking"
    HOLD = "hold"
    LANDING = "landing"
    FAILSAFE = "failsafe"
    DISARMED = "disarmed"


STATE_INDEX = {s: i for i, s in enumerate(State)}
ARMED_STATES = {
    State.ARMED,
    State.TAKEOFF,
    State.TRACKING,
    State.HOLD,
    State.LANDING,
    State.FAILSAFE,
}
FLYING_STATES = {State.TAKEOFF, State.TRACKING, State.HOLD, State.LANDING}
ACTION_RANK = {"hold": 1, "land": 2, "cut": 3}


class PausedTime:
    """Time the control loop did not run, so that telemetry ages can leave it out.

    Ticks start a period apart. A longer gap between two tick starts, whether the tick
    started late or the one before it never finished in time, means the daemon, or the
    whole machine (with a simulated autopilot on it), was stopped: we were not listening.
    What we did not hear then is no evidence against the link, so a sample's age counts
    only the time since it came that we were running. A sample that came before the
    pause could have begun (the moment the tick was due) is credited with it; one that
    came later came after it. A link that is really gone is still found within the timeout
    of listening after the pause, and the stream-rate check (over a second of wall time)
    leaves nothing out.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.total_s = 0.0
        self._last_start_s: float | None = None
        self._before_tick_s = 0.0
        self._credit_before_s = -math.inf
        self._seen: dict[str, tuple[float, float]] = {}  # key → (received_s, total_s then)

    def tick(self, start_s: float) -> float:
        """Account for the tick starting now; returns the pause before it (s)."""
        last, self._last_start_s = self._last_start_s, start_s
        paused_s = 0.0 if last is None else max(0.0, start_s - last - self.period_s)
        self._before_tick_s = self.total_s
        self.total_s += paused_s
        self._credit_before_s = start_s - paused_s
        return paused_s

    def age_s(self, key: str, received_s: float, now: float) -> float:
        seen = self._seen.get(key)
        if seen is None or seen[0] != received_s:
            before = received_s < self._credit_before_s
            seen = self._seen[key] = (received_s, self._before_tick_s if before else self.total_s)
        return now - received_s - (self.total_s - seen[1])


class LinkSetupError(RuntimeError):
    """The MAVLink endpoint cannot be opened (no such serial device, port in use, …)."""


def trajectory_limits(config: Config) -> Limits:
    """What an upload must respect: the geofence, the speed limit, tilt and thrust margins."""
    f = config.daemon.flight
    v = config.vehicle
    return Limits(
        f.fence_min_m,
        f.fence_max_m,
        f.max_speed_m_s,
        config.gains.tilt_max_rad,
        4 * Mixer(v).thrust_max_n,
        v.mass_kg,
        v.gravity_m_s2,
    )


class FlightDaemon:
    def __init__(
        self,
        config: Config,
        *,
        link_url: str | None = None,
        socket_path: str | None = None,
        log_dir: str | None = None,
        socket_group: str | None = "",
        dry_run: bool = False,
    ) -> None:
        """Keyword arguments override the config's daemon section (``socket_group=None``:
        service user only; the default ``""`` keeps the configured group)."""
        self.config = config
        d = config.daemon
        v = config.vehicle
        self.period_s = 1.0 / config.loop.rate_hz
        self.mixer = Mixer(v)
        self.controller = ndo_controller(v, config.gains, self.mixer)
        self.dry_run = dry_run
        self.profile: OutputProfile = (
            NoOutput(system_id=d.link.system_id)
            if dry_run or d.link.profile == "none"
            else ArduPilotPassthrough(
                tuple(m.output_channel for m in v.motors),
                v.pwm_min_us,
                v.pwm_max_us,
                d.link.system_id,
            )
        )
        key = load_key(d.link.signing_key_file) if d.link.signing_key_file else None
        rate = d.link.telemetry_rate_hz
        # Heartbeats carry armed state and mode. At the autopilot's default 1 Hz, 30 % loss
        # loses four in a row (a 5 s gap) every three minutes or so; 4 Hz rides through.
        streams = {"ATTITUDE": rate, "LOCAL_POSITION_NED": rate}
        if d.link.heartbeat_rate_hz > 1.0:
            streams["HEARTBEAT"] = d.link.heartbeat_rate_hz
        self.link = MavlinkLink(
            link_url or d.link.url,
            system_id=d.link.system_id,
            component_id=d.link.component_id,
            streams=streams,
            signing_key=key,
        )
        self.link.subscribe(self._on_message)
        self.param_reader = ParamReader(self.link)
        self.audit_result: dict[str, Any] | None = None
        self._absent_params: set[str] = set()  # names this autopilot has not (read_audit_params)
        self._audit_lock = asyncio.Lock()
        # The receiver on our motor channels, read once per connection before our first
        # override masks it: what the outputs fall back to when our overrides expire.
        self._receiver_read = False
        self._receiver_rc_us: dict[int, int] | None = None
        group = d.socket_group if socket_group == "" else socket_group
        self.server = ControlServer(socket_path or d.socket_path, group, self.handle_request)
        self.log_dir = Path(log_dir or d.log_dir)
        self.notifier = Notifier()
        self.limits = trajectory_limits(config)
        self.pwm_min: tuple[float, ...] = (v.pwm_min_us,) * 4
        self.pwm_idle: tuple[float, ...] = (d.flight.idle_pwm_us,) * 4
        # flight state
        self.state = State.DISCONNECTED
        self.state_reason = "starting"
        self.failsafe_action: str | None = None
        self.failsafe_reason: str | None = None
        self.last_failsafe: dict[str, Any] | None = None
        self.not_ready_reason = "no autopilot heartbeat yet"
        self.uploaded: Trajectory | None = None
        self.uploaded_source = ""
        self.active: Trajectory | None = None
        self.active_t0 = 0.0
        self.hold_point = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        self.ground_z = 0.0
        self.touchdown_since: float | None = None
        self.landed = False
        self.blind_since: float | None = None
        self.kill_requested = False
        self.armed_confirmed = False
        self.armed_mode: int | None = None
        self.disarm_pending = False
        self.landing_after_autopilot_disarm = False  # its failsafe disarmed it in the air
        self.arming = False
        self.stop_requested = False
        self.exit_event = asyncio.Event()
        self.last_state: VehicleState | None = None
        self.statustexts: list[tuple[float, str]] = []
        self.battery: dict[str, float] = {}
        # timing
        self.t0 = time.monotonic()
        self.ticks = 0
        self.overruns = 0
        self.last_lateness_s = 0.0
        self.last_compute_s = 0.0
        self.max_lateness_s = 0.0
        self.paused = PausedTime(self.period_s)
        self.telemetry_verdict = (False, "no telemetry yet")  # (fresh, why not) at the last tick
        self.last_out: ControlOutput | None = None
        self.last_pwm_sent: tuple[float, ...] = self.pwm_min
        # log
        self.logger: LogWriter | None = None
        self.log_path: Path | None = None
        self.events: list[dict[str, Any]] = []
        self._last_link_log = 0.0
        self._last_gc = self._last_full_gc = time.monotonic()
        self.gc_max_s = 0.0
        self._last_watchdog = 0.0
        self._tasks: list[asyncio.Task[Any]] = []

    # ---- events and transitions ------------------------------------------------------

    def _t(self) -> float:
        return time.monotonic() - self.t0

    def event(self, kind: str, **fields: Any) -> None:
        record = {"kind": kind, "t_s": round(self._t(), 4), **fields}
        self.events.append(record)
        del self.events[:-200]
        log.info("%s", json.dumps(record))
        if self.logger is not None:
            self.logger.event(record)

    def transition(self, new: State, reason: str) -> None:
        if new == self.state:
            return
        old = self.state
        self.state = new
        self.state_reason = reason
        self.event("transition", **{"from": old.value, "to": new.value, "reason": reason})
        self.notifier.status(f"{new.value}: {reason}")
        if old == State.DISCONNECTED:  # an autopilot (again, maybe rebooted): check its setup
            self._absent_params.clear()
            self._spawn(self._audit_quietly())
        elif new == State.DISCONNECTED:
            self.audit_result = None
            self._receiver_read = False  # read it again: a rebooted autopilot holds none of ours

    # ---- telemetry side-channels -----------------------------------------------------

    def _on_message(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.statustexts.append((time.monotonic(), text))
            del self.statustexts[:-STATUSTEXT_KEEP]
            self.event("autopilot", text=text)
        elif mtype == "SYS_STATUS":
            self.battery = {
                "voltage_v": msg.voltage_battery / 1000.0,
                "current_a": msg.current_battery / 100.0,
                "remaining_pct": float(msg.battery_remaining),
            }

    # ---- the loop --------------------------------------------------------------------

    async def _control_loop(self) -> None:
        period = self.period_s
        deadline = time.monotonic() + period
        while not self.exit_event.is_set():
            remaining = deadline - time.monotonic()
            if remaining > FINE_WAIT_S:
                await asyncio.sleep(remaining - FINE_WAIT_S)
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            start = time.monotonic()
            self.link.poll()
            self._tick(start, start - deadline)
            end = time.monotonic()
            self.last_compute_s = end - start
            deadline += period
            if end > deadline:  # overran into the next period: skip, never burst
                self.overruns += 1
                deadline += math.ceil((end - deadline) / period) * period
            self._collect_garbage(end, deadline)
            if (
                self.notifier.watchdog_s
                and end - self._last_watchdog > self.notifier.watchdog_s / 2
            ):
                self.notifier.watchdog()  # from the loop itself: a stalled loop stops the pings
                self._last_watchdog = end
            if self.logger is not None and end - self._last_link_log > 1.0:
                self._last_link_log = end
                self.logger.json(KIND_LINK, self.link.health())
                for line in self.logger.read_status():
                    self.event("log", message=line)

    def _collect_garbage(self, now: float, next_deadline: float) -> None:
        """Young generations every second, all of them every minute, only with ≥ 2 ms of slack."""
        if next_deadline - now < GC_SLACK_S:
            return
        if now - self._last_full_gc > 60.0:
            generation = 2
            self._last_full_gc = now
        elif now - self._last_gc > 1.0:
            generation = 1
        else:
            return
        self._last_gc = now
        t0 = time.monotonic()
        gc.collect(generation)
        self.gc_max_s = max(self.gc_max_s, time.monotonic() - t0)

    def _telemetry(self, now: float) -> tuple[VehicleState | None, bool, str]:
        att, pos = self.link.attitude, self.link.position
        if att is None or pos is None:
            return None, False, "no telemetry yet"
        state = vehicle_state(att.value, pos.value)
        fs = self.config.daemon.failsafe
        att_age = self.paused.age_s("ATTITUDE", att.received_s, now)
        pos_age = self.paused.age_s("LOCAL_POSITION_NED", pos.received_s, now)
        if att_age > fs.telemetry_timeout_s or pos_age > fs.telemetry_timeout_s:
            invalid = self.link.counters.invalid_telemetry
            extra = f", {invalid} invalid messages dropped" if invalid else ""
            return (
                state,
                False,
                f"telemetry stale (attitude {att_age:.2f} s, position {pos_age:.2f} s old{extra})",
            )
        for name in ("ATTITUDE", "LOCAL_POSITION_NED"):  # each rate counted over the last second
            rate = self.link.streams[name].rate_hz(now)
            if rate < fs.telemetry_min_rate_hz:
                return (
                    state,
                    False,
                    f"{name} at {rate:.0f} Hz, below {fs.telemetry_min_rate_hz:g} Hz",
                )
        if not state.is_finite():
            return state, False, "non-finite state"
        return state, True, ""

    def _tick(self, now: float, lateness_s: float) -> None:
        self.ticks += 1
        self.last_lateness_s = lateness_s
        self.max_lateness_s = max(self.max_lateness_s, lateness_s)
        paused_s = self.paused.tick(now)
        if paused_s > self.config.daemon.failsafe.telemetry_timeout_s / 4:
            self.event(
                "loop",
                reason=f"no tick for {(paused_s + self.period_s) * 1e3:.0f} ms: the daemon was "
                "not running; telemetry ages leave that time out",
            )
        state, fresh, why = self._telemetry(now)
        self.telemetry_verdict = fresh, why
        if fresh:
            self.last_state = state
        hb = self.link.autopilot_heartbeat
        hb_age = self.link.heartbeat_age_s()
        ap_armed = hb is not None and bool(hb.value.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        ap_mode = int(hb.value.custom_mode) if hb is not None else None
        self._supervise(now, state, fresh, why, hb_age, ap_armed, ap_mode)
        pwm_cmd, out, ref = self._command(now, state, fresh)
        pwm = self._gate(pwm_cmd, ap_armed)
        self._send(pwm)
        self.last_out = out
        self.last_pwm_sent = pwm
        if self.logger is not None:
            self._record(now, lateness_s, state, ref, out, pwm_cmd, pwm)

    # ---- supervision: connection states and failsafes --------------------------------

    def _supervise(
        self,
        now: float,
        state: VehicleState | None,
        fresh: bool,
        why: str,
        hb_age: float,
        ap_armed: bool,
        ap_mode: int | None,
    ) -> None:
        fs = self.config.daemon.failsafe
        hb_ok = hb_age <= fs.heartbeat_timeout_s
        if self.state not in ARMED_STATES:
            if self.state == State.DISARMED and self.logger is not None:
                self._close_log()
            if self.arming:
                return  # the arm handler owns the state until the autopilot answers
            if not hb_ok:
                self.not_ready_reason = "no autopilot heartbeat" + (
                    f" for {hb_age:.1f} s" if math.isfinite(hb_age) else " yet"
                )
                self.transition(State.DISCONNECTED, self.not_ready_reason)
            elif not fresh:
                self.not_ready_reason = why
                self.transition(State.CONNECTED, why)
            elif ap_armed:
                self.not_ready_reason = "autopilot is armed by someone else: disarm it first"
                self.transition(State.CONNECTED, self.not_ready_reason)
            else:
                self.not_ready_reason = ""
                self.transition(State.READY, "heartbeat and fresh telemetry")
            return

        if self.armed_confirmed and not ap_armed and not self.landing_after_autopilot_disarm:
            if self.disarm_pending or self.landed or self.state == State.ARMED:
                self.transition(State.DISARMED, "autopilot disarmed")
                self._reset_flight()
                return
            action, reason = self._autopilot_disarm_verdict()
            self.failsafe(action, reason)
            if action == "cut":
                self.transition(State.DISARMED, "autopilot disarmed")
                self._reset_flight()
                return
            # Passthrough outputs follow our overrides whether it is armed or not: land.
            self.landing_after_autopilot_disarm = True
        if self.landing_after_autopilot_disarm and (self.landed or self.kill_requested):
            self.transition(State.DISARMED, "autopilot disarmed (its failsafe), landed")
            self._reset_flight()
            return
        if not hb_ok:
            self.failsafe(fs.on_heartbeat_loss, f"autopilot heartbeat lost ({hb_age:.1f} s)")
        if self.armed_mode is not None and ap_mode is not None and ap_mode != self.armed_mode:
            self.failsafe(
                fs.on_autopilot_mode_change, f"autopilot mode changed {self.armed_mode} → {ap_mode}"
            )
            self.armed_mode = ap_mode  # report a further change again, not this one every tick
        if not fresh:
            self.failsafe(fs.on_telemetry_loss, why)
        elif state is not None:
            tilt = math.acos(
                max(-1.0, min(1.0, math.cos(state.euler_rad[0]) * math.cos(state.euler_rad[1])))
            )
            if tilt > fs.tilt_max_rad:
                self.failsafe(
                    fs.on_tilt,
                    f"tilt {math.degrees(tilt):.0f}° beyond {math.degrees(fs.tilt_max_rad):.0f}°",
                )
            lo, hi = self.limits.fence_min_m, self.limits.fence_max_m
            for i, axis in enumerate("xyz"):
                if not lo[i] <= state.pos_m[i] <= hi[i]:
                    self.failsafe(
                        self.config.daemon.failsafe.on_geofence,
                        f"geofence: {axis} = {state.pos_m[i]:.2f} m outside [{lo[i]:g}, {hi[i]:g}]",
                    )
                    break
        if (
            self.state in (State.LANDING, State.FAILSAFE)
            and self.active_t0
            and self._landing_overdue(now)
        ):
            self.failsafe("cut", f"landing not complete after {fs.land_timeout_s:g} s")

    def _autopilot_disarm_verdict(self) -> tuple[str, str]:
        """What to do now that the autopilot disarmed in flight, and why.

        ArduPilot names the disarms it makes itself believing the vehicle landed (its RC,
        battery or GCS failsafe, its crash check) in a STATUSTEXT; the configured
        ``on_autopilot_failsafe_disarm`` applies (default land: ArduPilot was wrong about
        the landing, and the passthrough outputs still obey us). Any other disarm comes
        without a word: a pilot's stick or switch, another ground station, or DISARM_DELAY
        (which the audit refuses to arm with). A pilot's disarm must stop the motors, so
        ``on_autopilot_disarm`` defaults to cut.
        """
        fs = self.config.daemon.failsafe
        since = time.monotonic() - DISARM_TEXT_WINDOW_S
        texts = [t for ts, t in self.statustexts if ts >= since]
        named = [t for t in texts if any(k in t for k in AUTOPILOT_FAILSAFE_DISARM_TEXTS)]
        if named:
            return (
                fs.on_autopilot_failsafe_disarm,
                f"autopilot disarmed itself in flight: {named[-1]}",
            )
        return (
            fs.on_autopilot_disarm,
            "autopilot disarmed under us, no reason given (a pilot's disarm, or DISARM_DELAY)",
        )

    def _landing_overdue(self, now: float) -> bool:
        return self._landing() and now - self.active_t0 > self.config.daemon.failsafe.land_timeout_s

    def failsafe(self, action: str, reason: str) -> None:
        if self.state == State.ARMED or self.landed:
            action = "cut"  # on the ground the only safe reaction is to stop
        current = (
            ACTION_RANK.get(self.failsafe_action or "", 0) if self.state == State.FAILSAFE else 0
        )
        if ACTION_RANK[action] <= current:
            return
        self.failsafe_action = action
        self.failsafe_reason = reason
        self.last_failsafe = {"reason": reason, "action": action, "t_s": round(self._t(), 3)}
        self.event("failsafe", reason=reason, action=action)
        self.transition(State.FAILSAFE, f"{reason}: {action}")
        now = time.monotonic()
        if action == "hold":
            self._begin_hold(now)
        elif action == "land":
            self._begin_landing(now)
        else:
            self._request_disarm(force=True)

    # ---- references ------------------------------------------------------------------

    def _here(self) -> tuple[tuple[float, float, float], float]:
        s = self.last_state
        if s is None:
            return (0.0, 0.0, 0.0), 0.0
        return s.pos_m, s.euler_rad[2]

    def _begin_hold(self, now: float) -> None:
        self.hold_point, self.hold_yaw = self._here()
        self.active = Hover(self.hold_point, self.hold_yaw)
        self.active_t0 = now

    def _begin_landing(self, now: float) -> None:
        pos, yaw = self._here()
        bottom = self.ground_z - LAND_BELOW_GROUND_M
        drop = max(pos[2] - bottom, 0.01)
        # Minimum-jerk peak speed is 1.875 × the mean: choose the duration for the descent speed.
        duration = 1.875 * drop / self.config.daemon.flight.descent_speed_m_s
        self.active = TrajectorySequence(
            [
                Segment(pos, (pos[0], pos[1], bottom), duration, yaw, yaw),
                Hover((pos[0], pos[1], bottom), yaw),
            ]
        )
        self.active_t0 = now
        self.touchdown_since = None

    def _reference_time(self, now: float) -> float:
        return now - self.active_t0

    # ---- commands to the motors ------------------------------------------------------

    def _command(
        self, now: float, state: VehicleState | None, fresh: bool
    ) -> tuple[tuple[float, ...], ControlOutput | None, Reference | None]:
        """What the motors should get, the controller's output and the reference it used."""
        s = self.state
        controlled = s in FLYING_STATES or (
            s == State.FAILSAFE and self.failsafe_action in ("hold", "land")
        )
        if s == State.ARMED:
            return self.pwm_idle, None, None
        if not controlled or self.landed or self.kill_requested:
            return self.pwm_min, None, None
        if not fresh or state is None:
            return self._blind(now), None, None
        self.blind_since = None
        assert self.active is not None
        t = self._reference_time(now)
        if self._landing() and self._touchdown(now, state):
            # On the ground: spool down to idle at once. Flying on, the controller would
            # fight the ground's reaction (the observers take it for a disturbance) and
            # thrash the motors until touchdown is confirmed.
            return self.pwm_idle, None, None
        ref = self.active.sample(t)
        out = self.controller.step(state, ref, self.period_s, self._sample_times(now))
        self._progress(now, t)
        return out.pwm_us, out, ref

    def _sample_times(self, now: float) -> SampleTimes | None:
        """This tick and the measurement times of the telemetry in use, on the flight clock."""
        att, pos = self.link.attitude, self.link.position
        if att is None or pos is None:
            return None
        return SampleTimes(now - self.t0, pos.measured_s - self.t0, att.measured_s - self.t0)

    def _blind(self, now: float) -> tuple[float, ...]:
        """No usable telemetry: level thrust, no torque. Hold hovers, land sinks, then cut."""
        if self.blind_since is None:
            self.blind_since = now
        if now - self.blind_since > BLIND_LIMIT_S or self.failsafe_action == "cut":
            if self.failsafe_action != "cut":
                self.failsafe("cut", f"no usable telemetry for {BLIND_LIMIT_S:g} s")
            return self.pwm_min
        fraction = BLIND_DESCENT_FRACTION if self.failsafe_action == "land" else 1.0
        f = fraction * self.config.vehicle.weight_n / 4
        return (self.mixer.pwm.thrust_to_pwm_us(f),) * 4

    def _progress(self, now: float, t: float) -> None:
        """Finish take-off and trajectory when their time has come."""
        assert self.active is not None
        if self.state == State.TAKEOFF and t >= self.active.duration_s:
            self.transition(State.HOLD, "take-off complete")
            top = self.active.sample(self.active.duration_s)  # where the climb ended, at rest
            self.hold_point, self.hold_yaw = top.pos_m, top.yaw_rad
            self.active = Hover(top.pos_m, top.yaw_rad)
            self.active_t0 = now
        elif self.state == State.TRACKING and t >= self.active.duration_s:
            self.transition(State.HOLD, "trajectory complete")
            # Come to rest from the trajectory's last state, then hold where that ends.
            stop = brake(self.active.sample(t))
            end = stop.sample(stop.duration_s)
            self.active = TrajectorySequence([stop, Hover(end.pos_m, end.yaw_rad)])
            self.active_t0 = now

    def _landing(self) -> bool:
        return self.state == State.LANDING or self.failsafe_action == "land"

    def _touchdown(self, now: float, state: VehicleState) -> bool:
        """True from the first tick near the ground and slow; landed (and disarm) after a hold."""
        near = state.pos_m[2] - self.ground_z < TOUCHDOWN_HEIGHT_M
        slow = abs(state.vel_m_s[2]) < TOUCHDOWN_SPEED_M_S
        if not (near and slow):
            self.touchdown_since = None
            return False
        if self.touchdown_since is None:
            self.touchdown_since = now
        elif now - self.touchdown_since > TOUCHDOWN_HOLD_S and not self.landed:
            self.landed = True
            self.event("landed", z_m=round(state.pos_m[2], 3))
            self._request_disarm(force=False)
        return True

    def _gate(self, pwm: tuple[float, ...], ap_armed: bool) -> tuple[float, ...]:
        """The one place that decides what may reach the motors."""
        if (
            self.kill_requested
            or not (ap_armed or self.landing_after_autopilot_disarm)
            or not self.armed_confirmed
            or self.state not in ARMED_STATES
        ):
            return self.pwm_min
        lo, hi = self.config.vehicle.pwm_min_us, self.config.vehicle.pwm_max_us
        if self.state == State.ARMED:
            hi = self.config.daemon.flight.idle_pwm_us
        return tuple(min(max(p, lo), hi) for p in pwm)

    def _send(self, pwm: tuple[float, ...]) -> None:
        if self.link.target_system is None:
            return
        if not self._receiver_read and self.state not in ARMED_STATES:
            # Until the receiver's RC 9..12 are read (a round trip after connecting): the
            # outputs follow the receiver meanwhile, as they did before the daemon started.
            return
        for msg in self.profile.motor_messages(
            pwm, self.link.target_system, self.link.target_component
        ):
            self.link.send(msg)

    def _request_disarm(self, force: bool) -> None:
        self.disarm_pending = True

        async def go() -> None:
            for _ in range(5):
                try:
                    result = await self.link.command(
                        MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0, timeout_s=0.5
                    )
                except TimeoutError:
                    continue
                if result == MAV.MAV_RESULT_ACCEPTED:
                    return
                force_now = True  # refused (e.g. "not landed"): the motors are stopped, insist
                await self.link.command(
                    MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force_now else 0
                )
                return

        self._spawn(go())

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        """Run a background job of the daemon's; exit awaits those still running."""
        self._tasks = [t for t in self._tasks if not t.done()]
        self._tasks.append(asyncio.ensure_future(coro))

    def _reset_flight(self) -> None:
        self.armed_confirmed = False
        self.landing_after_autopilot_disarm = False
        self.armed_mode = None
        self.disarm_pending = False
        self.landed = False
        self.kill_requested = False
        self.failsafe_action = None
        self.failsafe_reason = None
        self.active = None
        self.blind_since = None
        self.touchdown_since = None

    # ---- the log ---------------------------------------------------------------------

    def _open_log(self) -> str | None:
        """Start this flight's MCAP; returns the reason when it cannot."""
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            path = self._new_log_path()  # creating it is the check that we may write there
        except OSError as exc:
            return f"log directory {self.log_dir} is not writable: {exc.strerror or exc}"
        self.logger = LogWriter(path)
        self.log_path = path
        c = self.config
        self.logger.metadata(
            "quadctl",
            {
                "version": quadctl.__version__,
                "config_source": c.source,
                "rate_hz": str(c.loop.rate_hz),
                "profile": self.profile.name,
                "dry_run": str(self.dry_run),
            },
        )
        self.logger.metadata("vehicle", {k: json.dumps(v) for k, v in asdict(c.vehicle).items()})
        self.logger.metadata("gains", {k: json.dumps(v) for k, v in asdict(c.gains).items()})
        with contextlib.suppress(OSError):
            self.logger.attachment("config.yaml", "application/yaml", Path(c.source).read_text())
        for record in self.events:  # what happened before the flight: connection, readiness
            self.logger.event(record)
        return None

    def _new_log_path(self) -> Path:
        """A file name of our own, created here: two arms in one second (a refused one and
        its retry) must not share a file, nor may a writer still finishing the last one."""
        base = f"flight-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
        for n in range(1, 1000):
            path = self.log_dir / (f"{base}.mcap" if n == 1 else f"{base}-{n}.mcap")
            try:
                path.touch(exist_ok=False)
            except FileExistsError:
                continue
            return path
        raise OSError(f"{self.log_dir}: no free file name for {base}")

    def _close_log(self) -> None:
        if self.logger is None:
            return
        logger, self.logger = self.logger, None
        logger.event({"kind": "log", "t_s": round(self._t(), 4), "message": "log closed",
                      "frames": logger.stats.frames, "dropped": logger.stats.dropped})  # fmt: skip

        async def finish() -> None:
            # The writer compresses the last chunk and writes the file's summary: ~0.1 s, more
            # for a writer just started (CI: a refused arm stalled the loop 113 ms). A thread
            # waits for it, not the control loop.
            await asyncio.to_thread(logger.close)
            self.event(
                "log",
                message=f"closed {logger.path}",
                frames=logger.stats.frames,
                dropped=logger.stats.dropped,
            )

        self._spawn(finish())

    def _record(
        self,
        now: float,
        lateness_s: float,
        state: VehicleState | None,
        ref: Reference | None,
        out: ControlOutput | None,
        pwm_cmd: tuple[float, ...],
        pwm_sent: tuple[float, ...],
    ) -> None:
        assert self.logger is not None
        att, pos = self.link.attitude, self.link.position
        nan3 = (math.nan,) * 3
        s = state or VehicleState(nan3, nan3, nan3, nan3)
        o = out
        values: list[float] = [
            now - self.t0, float(self.ticks), lateness_s, self.last_compute_s, float(self.overruns),
            now - att.received_s if att else math.nan, now - pos.received_s if pos else math.nan,
            float(STATE_INDEX[self.state]),
            *s.pos_m, *s.vel_m_s, *s.euler_rad, *s.euler_rate_rad_s,
            pos.measured_s - self.t0 if pos else math.nan,
            att.measured_s - self.t0 if att else math.nan,
            *(ref.pos_m if ref else nan3), *(ref.vel_m_s if ref else nan3),
            *(ref.acc_m_s2 if ref else nan3),
            ref.yaw_rad if ref else math.nan, ref.yaw_rate_rad_s if ref else math.nan,
            ref.yaw_acc_rad_s2 if ref else math.nan,
            *(o.att_ref_rad if o else nan3), *(o.att_rate_ref_rad_s if o else nan3),
            *(o.pos_err_m if o else nan3), *(o.vel_err_m_s if o else nan3),
            *(o.att_err_rad if o else nan3), *(o.sliding_rad_s if o else nan3),
            *(o.dist_pos_m_s2 if o else nan3), *(o.dist_att_rad_s2 if o else nan3),
            o.thrust_cmd_n if o else math.nan, *(o.torque_cmd_n_m if o else nan3),
            o.thrust_n if o else math.nan, *(o.torque_n_m if o else nan3),
            *(o.motor_thrust_n if o else (math.nan,) * 4), *pwm_cmd, *pwm_sent,
            1.0 if o else 0.0, 1.0 if o and o.saturation.any else 0.0,
            float(o.saturation.motors_at_limit) if o else 0.0, 1.0 if o and o.tilt_clamped else 0.0,
        ]  # fmt: skip
        self.logger.tick(values, time.time_ns())

    # ---- control socket --------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        s = self.last_state
        return {
            "ok": True,
            "state": self.state.value,
            "reason": self.state_reason,
            "not_ready": self.not_ready_reason or None,
            "failsafe": self.last_failsafe,
            "position_m": list(s.pos_m) if s else None,
            "euler_deg": [math.degrees(a) for a in s.euler_rad] if s else None,
            "trajectory": {"source": self.uploaded_source, "duration_s": self.uploaded.duration_s}
            if self.uploaded
            else None,
            "battery": self.battery or None,
            "link": self.link.health(),
            "loop": {
                "rate_hz": 1 / self.period_s,
                "ticks": self.ticks,
                "overruns": self.overruns,
                "last_lateness_ms": self.last_lateness_s * 1e3,
                "max_lateness_ms": self.max_lateness_s * 1e3,
                "paused_s": self.paused.total_s,  # left out of telemetry ages (PausedTime)
                "last_compute_ms": self.last_compute_s * 1e3,
                "gc_max_ms": self.gc_max_s * 1e3,
            },
            "pwm_us": list(self.last_pwm_sent),
            "log": str(self.log_path) if self.log_path else None,
            "dry_run": self.dry_run,
            "audit": self.audit_result,
        }

    # ---- the autopilot's setup -------------------------------------------------------

    async def run_audit(self) -> dict[str, Any]:
        """Read the autopilot's parameters and check them against the profile (``audit``).

        The result (also in ``status`` and, as an ``audit`` event, in the flight log):
        ``ok`` when nothing required is wrong, ``error`` when the parameters could not be
        read, and every finding.
        """
        async with self._audit_lock:  # an arm waits for the audit already running
            t = round(self._t(), 3)
            try:
                if not self._receiver_read:
                    try:
                        self._receiver_rc_us = await read_rc_inputs(self.link)
                    finally:
                        self._receiver_read = True  # overrides may go out now
                values = await read_audit_params(
                    self.param_reader, self.config, self._absent_params
                )
            except NoAnswer as exc:
                result: dict[str, Any] = {"ok": False, "t_s": t, "error": str(exc), "findings": []}
            else:
                findings = full_audit(self.config, values, self._receiver_rc_us)
                result = {"ok": first_problem(findings) is None, "t_s": t, "error": None,
                          "findings": [f.as_dict() for f in findings]}  # fmt: skip
        result["mode"] = self.config.daemon.audit
        self.audit_result = result
        self.event("audit", ok=result["ok"], error=result["error"], findings=result["findings"])
        return result

    async def _audit_quietly(self) -> None:
        with contextlib.suppress(Exception):  # logged as the audit event; arm audits again
            await self.run_audit()

    def _audit_refusal(self, result: dict[str, Any]) -> str | None:
        """Why the audit stops this arm, or None (it passed, or the config says warn)."""
        if result["error"]:
            problem = f"cannot read the autopilot's parameters: {result['error']}"
        else:
            first = first_problem([Finding(**f) for f in result["findings"]])
            if first is None:
                return None
            problem = f"autopilot setup: {first.text()}"
        if self.config.daemon.audit == "warn":
            self.event("audit", message=f"arming anyway (audit: warn): {problem}")
            return None
        return f"{problem} (`quadctl preflight` lists every mismatch; audit: warn arms anyway)"

    async def handle_request(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req["cmd"]
        handler = getattr(self, f"_cmd_{cmd}", None)
        if handler is None:
            return {"ok": False, "error": f"unknown command {cmd!r}"}
        try:
            reply: dict[str, Any] = await handler(req)
        except Exception as exc:  # a bug in a handler must not take the daemon down
            log.exception("command %s failed", cmd)
            reply = {"ok": False, "error": f"internal error: {exc}"}
        if cmd != "status":
            self.event("command", cmd=cmd, ok=reply.get("ok", False), error=reply.get("error"))
        return reply

    def _current(self) -> State:
        """The state now (after an await, when a handler's earlier check may be stale)."""
        return self.state

    @staticmethod
    def _refuse(text: str) -> dict[str, Any]:
        return {"ok": False, "error": text}

    async def _cmd_status(self, req: dict[str, Any]) -> dict[str, Any]:
        return self.status()

    async def _cmd_preflight(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.state == State.DISCONNECTED:
            return self._refuse(f"no autopilot: {self.not_ready_reason}")
        return {"ok": True, "audit": await self.run_audit(), "profile": self.profile.name}

    async def _cmd_arm(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.state != State.READY:
            why = f": {self.not_ready_reason}" if self.not_ready_reason else ""
            return self._refuse(f"cannot arm in state {self.state.value}{why}")
        if self.stop_requested:
            return self._refuse("daemon is stopping")
        refusal = self._audit_refusal(await self.run_audit())
        if refusal is not None:
            return self._refuse(refusal)
        if self._current() != State.READY:  # the audit took a moment
            return self._refuse(f"state changed to {self.state.value} during the audit")
        problem = self._open_log()
        if problem is not None:
            if self.config.daemon.log_required:
                return self._refuse(f"{problem} (log_required is true)")
            self.event("log", message=f"flying without a log: {problem}")
        t_ask = time.monotonic()
        self.arming = True
        try:
            return await self._arm(t_ask)
        finally:
            self.arming = False

    async def _arm(self, t_ask: float) -> dict[str, Any]:
        try:
            result: int | None = await self.link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        except TimeoutError:
            # Every ACK may be lost while the command itself got through: the autopilot can be
            # armed now. Its heartbeat says which; never leave it armed with nobody flying it.
            result = None
        if result is not None and result != MAV.MAV_RESULT_ACCEPTED:
            self._close_log()
            # ArduPilot reports every failing check, one STATUSTEXT each.
            texts = [t for ts, t in self.statustexts if ts >= t_ask - 0.1]
            detail = f": {'; '.join(texts)}" if texts else ""
            return self._refuse(f"autopilot refused to arm (MAV_RESULT {result}){detail}")
        # Heartbeats may come at 1 Hz: allow for a few lost on a bad link (as heartbeat_timeout_s).
        deadline = time.monotonic() + self.config.daemon.failsafe.heartbeat_timeout_s
        while time.monotonic() < deadline:
            hb = self.link.autopilot_heartbeat
            if hb is not None and hb.received_s > t_ask:
                if hb.value.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED:
                    break
                if result is None:  # no ACK and a heartbeat after the ask shows it disarmed
                    self._close_log()
                    return self._refuse("autopilot did not answer the arm command")
            await asyncio.sleep(0.02)
        else:
            self._close_log()
            self._request_disarm(force=False)  # it may be armed after all: undo, never leave it so
            if result is None:
                return self._refuse(
                    "autopilot did not answer the arm command, nor send a heartbeat; disarming"
                )
            return self._refuse(
                "autopilot acknowledged arming but its heartbeat does not show armed"
            )
        if result is None:
            self.event("link", message="arm: no COMMAND_ACK, but the heartbeat shows armed")
        fresh, why = self.telemetry_verdict  # the latest tick's (ticks ran while we waited)
        if not fresh:  # readiness lapsed while the autopilot was arming: undo it
            self._close_log()
            self._request_disarm(force=False)
            return self._refuse(f"not ready any more ({why}); disarming")
        hb = self.link.autopilot_heartbeat
        assert hb is not None
        self.armed_mode = int(hb.value.custom_mode)
        self.armed_confirmed = True
        self.transition(State.ARMED, "armed by request")
        return {"ok": True, "state": self.state.value, "log": str(self.log_path)}

    async def _cmd_disarm(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.state not in ARMED_STATES:
            return {"ok": True, "state": self.state.value}
        if self.state != State.ARMED and not self.landed and self.failsafe_action != "cut":
            return self._refuse(
                f"vehicle is flying ({self.state.value}): use land, or kill in an emergency"
            )
        self.kill_requested = True  # motors to minimum before the autopilot disarms
        self._request_disarm(force=False)
        return {"ok": True, "state": self.state.value}

    async def _cmd_takeoff(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.state != State.ARMED:
            return self._refuse(f"take-off needs state armed, not {self.state.value}")
        alt = req.get("alt_m", self.config.daemon.flight.takeoff_alt_m)
        if (
            isinstance(alt, bool)
            or not isinstance(alt, int | float)
            or not math.isfinite(alt)
            or alt <= 0
        ):
            return self._refuse(f"alt_m must be a positive number, got {alt!r}")
        state = self.last_state
        if state is None:
            return self._refuse("no telemetry")
        top_z = state.pos_m[2] + float(alt)
        if not self.limits.fence_min_m[2] <= top_z <= self.limits.fence_max_m[2]:
            return self._refuse(f"take-off to z = {top_z:.2f} m would leave the geofence")
        self.ground_z = state.pos_m[2]
        duration = max(1.0, 1.875 * float(alt) / self.config.daemon.flight.climb_speed_m_s)
        now = time.monotonic()
        self.active = takeoff(state.pos_m, float(alt), duration, state.euler_rad[2])
        self.active_t0 = now
        # The vehicle rests on the ground: the observer starts as if the motors carried the weight
        # (ground reaction and thrust together do), so d̂ starts at zero.
        self.controller.reset(state, thrust_n=self.config.vehicle.weight_n)
        # Exactly what the controller was reset with, so replay can re-run it bit for bit.
        self.event("controller_reset", state=asdict(state), thrust_n=self.config.vehicle.weight_n)
        self.transition(State.TAKEOFF, f"take-off to {float(alt):g} m")
        return {"ok": True, "state": self.state.value, "duration_s": duration}

    async def _cmd_upload(self, req: dict[str, Any]) -> dict[str, Any]:
        source = str(req.get("source", "upload"))
        if "trajectory" not in req:
            return self._refuse('upload needs a "trajectory" (YAML text or mapping)')
        if self.state == State.TRACKING:
            return self._refuse("cannot replace the trajectory being flown: hold first")
        try:
            traj = trajectory_from_any(req["trajectory"], source)
            await validate_async(traj, self.limits, source)
        except TrajectoryError as exc:
            return self._refuse(str(exc))
        if self._current() == State.TRACKING:  # started while we were checking
            return self._refuse("cannot replace the trajectory being flown: hold first")
        self.uploaded = traj
        self.uploaded_source = source
        return {"ok": True, "duration_s": traj.duration_s}

    async def _cmd_start(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.state != State.HOLD:
            return self._refuse(f"start needs state hold (after take-off), not {self.state.value}")
        if self.uploaded is None:
            return self._refuse("no trajectory uploaded")
        here, yaw = self._here()
        first = self.uploaded.sample(0.0)
        dist = math.dist(here, first.pos_m)
        # A gentle transfer: peak speed a quarter of the limit (min-jerk peaks at 1.875× the mean).
        duration = max(2.0, 1.875 * dist / (0.25 * self.config.daemon.flight.max_speed_m_s))
        # Arrive with the trajectory's own velocity and acceleration: no step at the join.
        transfer = Quintic(
            here, first.pos_m, first.vel_m_s, first.acc_m_s2, duration, yaw, first.yaw_rad
        )
        try:  # the uploaded part was checked at upload; the transfer is new
            await validate_async(transfer, self.limits, "transfer to the trajectory's start")
        except TrajectoryError as exc:
            return self._refuse(str(exc))
        if self._current() != State.HOLD:
            return self._refuse(f"state changed to {self.state.value} during the check")
        plan = TrajectorySequence([transfer, self.uploaded])
        self.active = plan
        self.active_t0 = time.monotonic()
        self.transition(State.TRACKING, f"start {self.uploaded_source} ({duration:.1f} s transfer)")
        return {
            "ok": True,
            "state": self.state.value,
            "transfer_s": duration,
            "duration_s": plan.duration_s,
        }

    async def _cmd_hold(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.state not in (State.TAKEOFF, State.TRACKING, State.LANDING, State.HOLD):
            return self._refuse(f"hold needs a flying state, not {self.state.value}")
        self._begin_hold(time.monotonic())
        self.transition(State.HOLD, "hold by request")
        return {"ok": True, "state": self.state.value}

    async def _cmd_land(self, req: dict[str, Any]) -> dict[str, Any]:
        allowed = self.state in FLYING_STATES or (
            self.state == State.FAILSAFE and self.failsafe_action == "hold"
        )
        if self.state == State.LANDING or (
            self.state == State.FAILSAFE and self.failsafe_action == "land"
        ):
            return {"ok": True, "state": self.state.value}
        if not allowed:
            return self._refuse(f"land needs a flying state, not {self.state.value}")
        self._begin_landing(time.monotonic())
        if self.state == State.FAILSAFE:
            self.failsafe_action = "land"
            self.event("failsafe", reason="land by request", action="land")
        else:
            self.transition(State.LANDING, "land by request")
        return {"ok": True, "state": self.state.value}

    async def _cmd_kill(self, req: dict[str, Any]) -> dict[str, Any]:
        self.kill_requested = True  # the very next tick sends the minimum
        if self.state in ARMED_STATES:
            self.failsafe("cut", "kill requested")
        return {"ok": True, "state": self.state.value}

    # ---- lifecycle -------------------------------------------------------------------

    def request_stop(self, signame: str) -> None:
        """SIGTERM/SIGINT: land (or the configured action) if flying, then exit."""
        if self.stop_requested:
            return
        self.stop_requested = True
        self.event("stop", signal=signame)
        self.notifier.stopping()
        if self.state in FLYING_STATES or self.state == State.FAILSAFE:
            self.failsafe(
                self.config.daemon.failsafe.on_stop_request, f"stop requested ({signame})"
            )
        elif self.state == State.ARMED:
            self.failsafe("cut", f"stop requested ({signame})")

    async def _stopper(self) -> None:
        """Exit once a stop was asked and the motors are safe (disarmed) or time ran out."""
        fs = self.config.daemon.failsafe
        while True:
            await asyncio.sleep(0.05)
            if not self.stop_requested:
                continue
            started = time.monotonic()
            while (
                self.state in ARMED_STATES and time.monotonic() - started < fs.land_timeout_s + 5.0
            ):
                await asyncio.sleep(0.05)
            # a few more ticks of minimum PWM, so the last thing the autopilot heard is a stop
            await asyncio.sleep(5 * self.period_s)
            self.exit_event.set()
            return

    async def run(self) -> None:
        await self.server.start()
        try:
            await self.link.start()
        except OSError as exc:
            await self.server.close()
            raise LinkSetupError(
                f"cannot open the MAVLink link {self.link.endpoint}: {exc.strerror or exc}"
            ) from exc
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop, sig.name)
        self.event(
            "started",
            version=quadctl.__version__,
            link=str(self.link.endpoint),
            socket=str(self.server.path),
            profile=self.profile.name,
            dry_run=self.dry_run,
        )
        self.notifier.ready(f"{self.state.value}: {self.state_reason}")
        # The cyclic garbage collector would otherwise run whenever allocations cross its
        # threshold — inside a tick, for 1–10 ms (measured). Everything allocated so far lives
        # as long as the daemon (freeze it out of every scan), and the loop collects itself
        # where it has slack (``_collect_garbage``). Per-tick values have no cycles and are
        # freed by reference counting as before.
        gc.collect()
        gc.freeze()
        gc.disable()
        control = asyncio.create_task(self._control_loop(), name="control loop")
        stopper = asyncio.create_task(self._stopper(), name="stopper")
        try:
            await self.exit_event.wait()
        finally:
            control.cancel()
            stopper.cancel()
            for t in (control, stopper, *self._tasks):
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            # the last word to the motors is the minimum
            for _ in range(3):
                self._send(self.pwm_min)
            self._close_log()
            for t in self._tasks:  # the log's writer finishing its file
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            await self.link.close()
            await self.server.close()
            self.event("exited")
