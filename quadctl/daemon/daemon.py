"""The flight daemon: wires the link, the loop, the supervisor, the flight, the output stage,
the log and the control socket together. One asyncio process.

A tick, in order (``_tick``)::

    link (drained before the tick) → observation (telemetry verdict, heartbeat)
    → ``decide``: supervisor (failsafe rules) → flight (phase, reference, controller)
      → gate → output (profile) → link;  everything → the flight log

Each part lives in its own module of this package: ``loop`` (the clock), ``supervisor``
(the rules), ``flight`` (states and phases), ``decide`` (their order in a tick, shared
with the virtual-time tests), ``output`` (gating), ``motors`` (chatter and saturation
watched in flight), ``commands`` (the control socket), ``audit`` (the autopilot's setup),
``flightlog`` (the MCAP's lifecycle).

Size: the wiring, the tick and what happens when the tick fails (handover, cut, exit),
around parts that each live in a module of their own.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import math
import signal
import time
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

import quadctl
from quadctl.autopilot import profiles
from quadctl.autopilot.failover import REPORT_LOST_S, REPORT_NAME, ScriptReport
from quadctl.control_socket import ControlServer
from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import ndo_controller, position_controller
from quadctl.core.trajectory import Trajectory
from quadctl.core.types import SampleTimes, VehicleState
from quadctl.daemon.autopilot_audit import AutopilotAudit
from quadctl.daemon.commands import Commands
from quadctl.daemon.decide import Decision, decide
from quadctl.daemon.flight import ARMED_STATES, FLYING_STATES, Flight, State
from quadctl.daemon.flightlog import STATE_INDEX, FlightRecording, tick_record
from quadctl.daemon.loop import (
    PHASE_RATE_SPAN_S,
    FixedRateLoop,
    LoopHealth,
    PausedTime,
    StageClock,
    StreamPhase,
    tick_interval_s,
)
from quadctl.daemon.motors import MotorWatch
from quadctl.daemon.output import OutputStage
from quadctl.daemon.sdnotify import Notifier
from quadctl.daemon.supervisor import Observation, Supervisor, telemetry_verdict
from quadctl.live import LiveFeed
from quadctl.mavlink import px4_events
from quadctl.mavlink.codec import FORCE_ARM_DISARM, vehicle_state
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.signing import load_key
from quadctl.recorder.layout import TimingRecord
from quadctl.settings import Config
from quadctl.trajectory_file import Limits

log = logging.getLogger("quadctl.daemon")
MAV = mavlink2
# The autopilot's land detector (EXTENDED_SYS_STATE: PX4 sends it at 5 Hz to an onboard
# link) counts while its latest report is this young.
LANDED_STATE_FRESH_S = 1.0
STATUSTEXT_KEEP = 32  # the autopilot's latest texts (STATUSTEXT, PX4's EVENTs)
EVENT_LEVELS_KEPT = ("emergency", "alert", "critical", "error", "warning")
EVENTS_KEEP = 200
TELEMETRY_STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED")  # the events before an arm go into its log
# A tick that took this many periods was stopped in the middle (the process frozen, the
# machine in a swap storm): the autopilot may have taken over meanwhile, and what the tick
# decided is that old. It sends nothing; the next tick judges afresh.
STALE_TICK_PERIODS = 10


class LinkSetupError(RuntimeError):
    """The MAVLink endpoint cannot be opened (no such serial device, port in use, …)."""


class ControlLoopFailed(RuntimeError):
    """A tick raised: the daemon handed the vehicle over (or, on the ground, cut) and exited."""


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
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Keyword arguments override the config's daemon section (``socket_group=None``:
        service user only; the default ``""`` keeps the configured group). ``clock``: the
        monotonic seconds every part of the daemon reads (tests/virtual.py runs it on a
        virtual one)."""
        self.config = config
        self.clock = clock
        settings = config.daemon
        self.period_s = 1.0 / config.loop.rate_hz
        self.dry_run = dry_run
        self.t0 = clock()  # the flight clock's zero: event and log times count from it
        key = load_key(settings.link.signing_key_file) if settings.link.signing_key_file else None
        rate = settings.link.telemetry_rate_hz
        # Heartbeats carry armed state and mode. At the autopilot's default 1 Hz, 30 % loss
        # loses four in a row (a 5 s gap) every three minutes or so; 4 Hz rides through.
        streams = {"ATTITUDE": rate, "LOCAL_POSITION_NED": rate}
        if settings.link.heartbeat_rate_hz > 1.0:
            streams["HEARTBEAT"] = settings.link.heartbeat_rate_hz
        self.link = MavlinkLink(
            link_url or settings.link.url,
            system_id=settings.link.system_id,
            component_id=settings.link.component_id,
            streams=streams,
            signing_key=key,
            clock=clock,
        )
        self.link.subscribe(self._on_message)
        self.profile = profiles.for_config(config, dry_run)
        flies = profiles.facts(settings.link.profile)  # the controller it needs (a dry run's too)
        self.output = OutputStage(self.link, self.profile)
        self.script = ScriptReport()  # ArduPilot's failover script, as it reports itself
        self.audit = AutopilotAudit(config, self.link, self.script, self._t, self.event)
        self.limits = Limits.of(config)
        self.mixer = Mixer(config.vehicle)
        self.flight = Flight(
            config,
            (
                position_controller(config.vehicle, config.gains_for(flies.name), self.mixer)
                if flies.attitude_targets
                else ndo_controller(config.vehicle, config.gains, self.mixer)
            ),
            self.mixer,
            t0_s=self.t0,
            emit=self.event,
            on_disarm=self._send_disarm,
            on_transition=self._on_transition,
        )
        self.supervisor = Supervisor(config, self.limits)
        self.commands = Commands(self)
        group = settings.socket_group if socket_group == "" else socket_group
        self.server = ControlServer(
            socket_path or settings.socket_path, group, self.commands.handle
        )
        self.notifier = Notifier()
        self.phase = StreamPhase(
            self.period_s, self._newest_arrival, self._stream_rates_hz, self.link.wait_readable
        )
        self._driver_said: str | None = None
        self.loop = FixedRateLoop(
            self.period_s,
            self.tick,
            self.tick_done,
            self.notifier.watchdog if self.notifier.watchdog_s else None,
            self.notifier.watchdog_s or 0.0,
            self.phase,
        )
        self.paused = PausedTime(self.period_s)
        self.stages = StageClock()
        self.health = LoopHealth(self.period_s, settings.failsafe.loop_min_rate_fraction)
        self.log = FlightRecording(
            Path(log_dir or settings.log_dir),
            config,
            self.profile.name,
            dry_run,
            self._spawn,
            self.event,
        )
        self.uploaded: Trajectory | None = None
        self.uploaded_source = ""
        self.stop_requested = False
        self._stop_event = asyncio.Event()  # wakes the stopper: no polling it
        self.exit_event = asyncio.Event()
        self.statustexts: list[tuple[float, str]] = []
        self.battery: dict[str, float] = {}
        # The autopilot's own pre-arm verdict (SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK):
        # (received s, True = passing; None = it does not report one).
        self.prearm: tuple[float, bool | None] | None = None
        # EXTENDED_SYS_STATE's landed state (MAV_LANDED_STATE) and when it came
        self.landed_state: tuple[float, int] = (-math.inf, mavlink2.MAV_LANDED_STATE_UNDEFINED)
        self.events: list[dict[str, Any]] = []
        self.telemetry_verdict = (False, "no telemetry yet")  # (fresh, why not) at the last tick
        # The take-off point in the autopilot's local frame (z up): where the vehicle rests,
        # followed until it arms and held until it disarms. Trajectories, the take-off height
        # and the geofence are relative to it (a real vehicle seldom arms at its EKF origin:
        # PX4 SIH's estimate was 2 m off at "ready"), so the daemon's states are too.
        self.origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.last_pwm_sent: tuple[float, ...] = self.flight.pwm_min
        # A gain schedule's state (core.control.schedule; None without one), and whether it
        # flies its noisy set: it starts there (_watch_gains).
        self._schedule = getattr(self.flight.controller, "schedule", None)
        self._gains_noisy = True
        self.last_decision: Decision | None = None  # the latest tick's
        self.last_observation: Observation | None = None  # the latest tick's
        self.motor_watch = MotorWatch(config.vehicle.pwm_min_us, config.vehicle.pwm_max_us)
        self._last_tick_t_s: float | None = None
        self._last_link_log = 0.0
        self._tasks: list[asyncio.Task[Any]] = []
        self.live: LiveFeed | None = None  # started by run() when daemon.live is on

    # ---- events ----------------------------------------------------------------------

    def _t(self) -> float:
        return self.clock() - self.t0

    def event(self, kind: str, **fields: Any) -> None:
        record = {"kind": kind, "t_s": round(self._t(), 4), **fields}
        self.events.append(record)
        del self.events[:-EVENTS_KEEP]
        log.info("%s", json.dumps(record))
        self.log.event(record)
        if self.live is not None:
            self.live.event(record)

    def _gains_status(self) -> dict[str, Any] | None:
        """Which of a gain schedule's sets flies (core.control.schedule); None without one."""
        sched = self._schedule
        if sched is None:
            return None
        return {"noisy_share": round(sched.alpha, 3),
                "position_noise_mm": round(sched.noise_m * 1e3, 3)}  # fmt: skip

    def _watch_gains(self) -> None:
        """An event when a gain schedule passes half-way, either way: a pilot sees in the
        log which set flew when (the quiet one is the stiffer)."""
        sched = self._schedule
        if sched is None:
            return
        noisy = sched.alpha >= 0.5
        if noisy != self._gains_noisy:
            self._gains_noisy = noisy
            which = "the noisy vehicle's" if noisy else "the quiet vehicle's"
            said = f"position gains: {which} set (position noise {sched.noise_m * 1e3:.2f} mm)"
            self.event("gains", message=said, **(self._gains_status() or {}))

    def _on_transition(self, old: State, new: State) -> None:
        self.notifier.status(f"{new.value}: {self.flight.state_reason}")
        if old == State.DISCONNECTED:  # an autopilot (again, maybe rebooted): check its setup
            self.audit.connected()
            self._spawn(self.audit.run_quietly())
        elif new == State.DISCONNECTED:
            self.audit.forget()
        if new == State.ARMED:
            self.health.restart()  # judge the loop from the arm on

    def _on_message(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self._autopilot_says(text)
        elif mtype == "EVENT":
            self._on_px4_event(msg.event)
        elif mtype == "NAMED_VALUE_FLOAT" and msg.get_srcSystem() == self.link.target_system:
            self.script.seen(msg, self.clock())
        elif mtype == "EXTENDED_SYS_STATE" and msg.get_srcSystem() == self.link.target_system:
            self.landed_state = (self.clock(), int(msg.landed_state))
        elif mtype == "SYS_STATUS":
            bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            passing = bool(msg.onboard_control_sensors_health & bit)
            reported = bool(msg.onboard_control_sensors_present & bit)
            self.prearm = (self.clock(), passing if reported else None)
            self.battery = {
                "voltage_v": msg.voltage_battery / 1000.0,
                "current_a": msg.current_battery / 100.0,
                "remaining_pct": float(msg.battery_remaining),
            }

    def _autopilot_says(self, text: str, **fields: Any) -> None:
        self.statustexts.append((self.clock(), text))
        del self.statustexts[:-STATUSTEXT_KEEP]
        self.event("autopilot", text=text, **fields)

    def _on_px4_event(self, event: px4_events.Event) -> None:
        """PX4's reports (px4_events): a refusal's reasons come this way, not as STATUSTEXT.
        Kept, as a STATUSTEXT is, when PX4 ranks it warning or worse for a ground station
        and, for a per-mode check, when it concerns the mode the daemon flies in; its check
        summaries (bitfields for QGC's panel), info-level reports and other modes' checks
        are not what a pilot reads."""
        if event.system_id != self.link.target_system or event.level not in EVENT_LEVELS_KEPT:
            return
        name = px4_events.event_name(event)
        if name is not None and name.endswith("_summary"):
            return
        # A per-mode check counts for the mode we fly in (OFFBOARD), else the one PX4 is in.
        hb = self.link.autopilot_heartbeat
        mode = self.profile.flight_mode or (None if hb is None else int(hb.value.custom_mode))
        if mode is not None and not px4_events.concerns(event, mode):
            return
        self._autopilot_says(px4_events.describe(event), px4_event=name or str(event.id),
                             level=event.level)  # fmt: skip

    # ---- the tick --------------------------------------------------------------------

    def tick(self, now: float, lateness_s: float) -> None:
        """One control tick starting at ``now`` (monotonic s), ``lateness_s`` after its
        deadline: what ``FixedRateLoop`` calls each period (and tests/virtual.py, on a
        virtual clock)."""
        stages = self.stages
        stages.start()
        self.link.poll()
        stages.lap("link")
        t_s = now - self.t0
        dt_s = tick_interval_s(self._last_tick_t_s, t_s, self.period_s)
        self._last_tick_t_s = t_s
        self._note_pause(self.paused.tick(now))
        obs = self._observe(now, self.health.tick(now, lateness_s))
        self.last_observation = obs
        landed_s, landed = self.landed_state
        fresh_landed = now - landed_s < LANDED_STATE_FRESH_S
        self.flight.autopilot_on_ground = fresh_landed and landed == MAV.MAV_LANDED_STATE_ON_GROUND
        # A flight the autopilot disarmed on an earlier tick: its log closes before the rules
        # make the connection ready again (``decide`` observes first, which moves no state).
        self._close_log_if_disarmed()
        decision = decide(
            self.config, self.flight, self.supervisor, obs, dt_s, self._sample_times(now),
            stages.lap,
        )  # fmt: skip
        self.last_decision = decision
        pwm, out = decision.pwm_us, decision.out
        yaw_rad = obs.state.euler_rad[2] if obs.state is not None else 0.0
        took_s = self.clock() - now
        if took_s <= STALE_TICK_PERIODS * self.period_s:
            self.output.send(pwm, self.flight.state, out, yaw_rad, obs.autopilot_armed)
        else:  # stopped mid-tick (SIGSTOP, a swap storm): what it decided is old news
            self.event("loop", reason=f"a tick took {took_s * 1e3:.0f} ms: its commands not sent")
        self.last_pwm_sent = pwm
        if self.flight.state in FLYING_STATES and out is not None:
            if (said := self.motor_watch.tick(now, pwm)) is not None:
                self.event("motors", message=said, **self.motor_watch.status())
            self._watch_gains()
        else:
            self.motor_watch.restart()
        stages.lap("output")
        loop = self.loop
        live = self.live is not None and self.live.due(loop.ticks)
        if self.log.open or live:
            timing = TimingRecord(
                t_s, loop.ticks, lateness_s, loop.last_compute_s, loop.overruns, obs.att_age_s,
                obs.pos_age_s, STATE_INDEX[self.flight.state], dt_s,
            )  # fmt: skip
            cdr = tick_record(timing, obs, decision, self.t0).pack()
            log_time_ns = time.time_ns()
            self.log.tick(cdr, log_time_ns)
            if live and self.live is not None:
                self.live.tick(cdr, log_time_ns)
        stages.lap("log")

    def _close_log_if_disarmed(self) -> None:
        if self.flight.state == State.DISARMED:
            self.close_log()

    def _note_pause(self, paused_s: float) -> None:
        if paused_s > self.config.daemon.failsafe.telemetry_timeout_s / 4:
            self.event(
                "loop",
                reason=f"no tick for {(paused_s + self.period_s) * 1e3:.0f} ms: the daemon was "
                "not running; telemetry ages leave that time out",
            )

    def _observe(self, now: float, loop_starved: str | None) -> Observation:
        link = self.link
        att, pos = link.attitude, link.position
        state: VehicleState | None = None
        nan = math.nan
        if att is None or pos is None:
            fresh, why = False, "no telemetry yet"
            # Not judged yet: their ages as they stand (the pause accounting starts with
            # the first tick that judges a pair, as it always did).
            att_age_s = nan if att is None else now - att.received_s
            pos_age_s = nan if pos is None else now - pos.received_s
        else:
            att_age_s = self.paused.age_s("ATTITUDE", att.received_s, now)
            pos_age_s = self.paused.age_s("LOCAL_POSITION_NED", pos.received_s, now)
            state = self._from_takeoff_point(vehicle_state(att.value, pos.value))
            fresh, why = telemetry_verdict(
                self.config.daemon.failsafe,
                state,
                att_age_s,
                pos_age_s,
                [(name, link.streams[name].rate_hz(now)) for name in TELEMETRY_STREAMS],
                link.counters.invalid_telemetry,
            )
        self.telemetry_verdict = fresh, why
        hb = link.autopilot_heartbeat
        return Observation(
            now_s=now,
            state=state,
            fresh=fresh,
            why_not_fresh=why,
            heartbeat_age_s=link.heartbeat_age_s(),
            autopilot_armed=link.autopilot_armed(),
            autopilot_mode=int(hb.value.custom_mode) if hb is not None else None,
            statustexts=self.statustexts,
            loop_starved=loop_starved if self.flight.state in ARMED_STATES else None,
            failover_lost=self._failover_lost(now),
            link_hint=link.silence_hint() if hb is None else "",
            att_age_s=att_age_s,
            pos_age_s=pos_age_s,
            att_measured_s=nan if att is None else att.measured_s,
            pos_measured_s=nan if pos is None else pos.measured_s,
        )

    def _failover_lost(self, now: float) -> str | None:
        """ArduPilot, armed by us: why its failover script is not there (its reports stopped
        for REPORT_LOST_S), or None."""
        if not self.profile.facts.failover_script or not self.flight.armed_confirmed:
            return None
        if self.script.fresh_version(now, REPORT_LOST_S) is not None:
            return None
        return (
            f"the autopilot's failover script stopped reporting ({REPORT_NAME} older than "
            f"{REPORT_LOST_S:g} s): nothing would land the vehicle if quadctl failed"
        )

    def _from_takeoff_point(self, raw: VehicleState) -> VehicleState:
        """``raw`` (the autopilot's local frame) with its position from the take-off point."""
        p = raw.pos_m
        if self.flight.state not in ARMED_STATES and all(map(math.isfinite, p)):
            self.origin_m = p
        o = self.origin_m
        return VehicleState((p[0] - o[0], p[1] - o[1], p[2] - o[2]), raw.vel_m_s,
                            raw.euler_rad, raw.euler_rate_rad_s)  # fmt: skip

    def _sample_times(self, now: float) -> SampleTimes | None:
        """This tick and the measurement times of the telemetry in use, on the flight clock."""
        att, pos = self.link.attitude, self.link.position
        if att is None or pos is None:
            return None
        return SampleTimes(now - self.t0, pos.measured_s - self.t0, att.measured_s - self.t0)

    def _newest_arrival(self) -> float | None:
        """When the newer of the attitude and position samples in use arrived (StreamPhase)."""
        att, pos = self.link.attitude, self.link.position
        return None if att is None or pos is None else max(att.received_s, pos.received_s)

    def _stream_rates_hz(self) -> list[float | None]:
        """The telemetry streams' rates as the link counts them (StreamPhase)."""
        now = self.clock()
        return [
            self.link.streams[name].span_rate_hz(now, PHASE_RATE_SPAN_S)
            for name in TELEMETRY_STREAMS
        ]

    def _say_driver(self, now: float) -> None:
        """A ``loop`` event when what sets the ticks' phase changes (StreamPhase)."""
        driver = self.phase.driver
        if driver == self._driver_said or not self.phase.judged:
            return
        self._driver_said = driver
        if driver == "telemetry":
            why = "ticks follow the telemetry's arrivals (tick on arrival)"
        else:
            rates = ", ".join(
                f"{name} {self.link.streams[name].rate_hz(now):.0f} Hz"
                for name in TELEMETRY_STREAMS
            )
            why = (
                f"ticks on the loop's own clock: the telemetry is not in step with its "
                f"{1 / self.period_s:g} Hz ({rates})"
            )
        self.event("loop", driven_by=driver, reason=why)

    def tick_done(self, end: float) -> None:
        """After each tick, in its slack: what changes at most once a second or so (what
        drives the tick's phase, the link's health in the log)."""
        self._say_driver(end)
        if end - self._last_link_log > 1.0 and (self.log.open or self.live is not None):
            self._last_link_log = end
            health = self.link.health()
            for line in self.log.link_health(health):
                self.event("log", message=line)
            if self.live is not None:
                self.live.link(health)

    # ---- to the autopilot ------------------------------------------------------------

    def _send_disarm(self, force: bool) -> None:
        async def go() -> None:
            for _ in range(5):
                try:
                    result = await self.link.command(
                        MAV.MAV_CMD_COMPONENT_ARM_DISARM,
                        0,
                        FORCE_ARM_DISARM if force else 0,
                        timeout_s=0.5,
                    )
                except TimeoutError:
                    continue
                if result == MAV.MAV_RESULT_ACCEPTED:
                    return
                # refused (e.g. "not landed"): the motors are stopped, insist
                await self.link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_DISARM)
                return

        self._spawn(go())

    @property
    def background_tasks(self) -> list[asyncio.Task[Any]]:
        """The daemon's jobs still running (a disarm's retries, the audit, the log's writer
        finishing its file)."""
        return [t for t in self._tasks if not t.done()]

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        """Run a background job of the daemon's; exit awaits those still running."""
        self._tasks = [t for t in self._tasks if not t.done()]
        self._tasks.append(asyncio.ensure_future(coro))

    def close_log(self) -> None:
        self.log.close(self._t())

    # ---- the control socket ----------------------------------------------------------

    async def handle_request(self, req: dict[str, Any]) -> dict[str, Any]:
        return await self.commands.handle(req)

    def status(self) -> dict[str, Any]:
        f, loop = self.flight, self.loop
        s = f.last_state
        phase_error_ms = self.phase.last_error_s * 1e3
        return {
            "ok": True,
            "state": f.state.value,
            "reason": f.state_reason,
            "not_ready": self.supervisor.not_ready_reason or None,
            "failsafe": f.last_failsafe,
            "position_m": list(s.pos_m) if s else None,  # from the take-off point
            "takeoff_point_m": list(self.origin_m),  # in the autopilot's local frame (z up)
            "euler_deg": [math.degrees(a) for a in s.euler_rad] if s else None,
            "trajectory": {"source": self.uploaded_source, "duration_s": self.uploaded.duration_s}
            if self.uploaded
            else None,
            "battery": self.battery or None,
            "link": self.link.health(),
            "loop": {
                "rate_hz": 1 / self.period_s,
                "driven_by": self.phase.driver,  # what sets the ticks' phase (StreamPhase)
                "phase_error_ms": phase_error_ms if math.isfinite(phase_error_ms) else None,
                "sample_waits": self.phase.waits,  # ticks that waited for a late sample
                "sample_wait_ms": self.phase.waited_s * 1e3,
                "ticks": loop.ticks,
                "overruns": loop.overruns,
                "last_lateness_ms": loop.last_lateness_s * 1e3,
                "max_lateness_ms": loop.max_lateness_s * 1e3,
                "paused_s": self.paused.total_s,  # left out of telemetry ages (PausedTime)
                "last_compute_ms": loop.last_compute_s * 1e3,
                "gc_max_ms": loop.gc_max_s * 1e3,
                "stages_us": self.stages.totals_us(),  # summed since start: see StageClock
            },
            "pwm_us": list(self.last_pwm_sent),
            "motors": self.motor_watch.status(),  # chatter and saturation in flight
            "gains": self._gains_status(),  # a gain schedule's blend (None: no schedule)
            "log": str(self.log.path) if self.log.path else None,
            "dry_run": self.dry_run,
            "live": self.live.status() if self.live is not None else None,
            "audit": self.audit.result,
            # ArduPilot's failover script as it reports itself (None: no report lately)
            "failover_script": self.script.fresh_version(self.clock()),
        }

    # ---- lifecycle -------------------------------------------------------------------

    def request_stop(self, signame: str) -> None:
        """SIGTERM/SIGINT: land (or the configured action) if flying, then exit."""
        if self.stop_requested:
            return
        self.stop_requested = True
        self._stop_event.set()
        self.event("stop", signal=signame)
        self.notifier.stopping()
        f, now = self.flight, self.clock()
        if f.state in FLYING_STATES or f.state == State.FAILSAFE:
            action = self.config.daemon.failsafe.on_stop_request
            f.failsafe(now, action, f"stop requested ({signame})")
        elif f.state == State.ARMED:
            f.failsafe(now, "cut", f"stop requested ({signame})")

    async def _stopper(self) -> None:
        """Exit once a stop was asked and the motors are safe (disarmed) or time ran out."""
        fs = self.config.daemon.failsafe
        await self._stop_event.wait()
        started = self.clock()
        while (
            self.flight.state in ARMED_STATES and self.clock() - started < fs.land_timeout_s + 5.0
        ):
            await asyncio.sleep(0.05)
        # a few more ticks of minimum PWM, so the last thing the autopilot heard is a stop
        await asyncio.sleep(5 * self.period_s)
        self.exit_event.set()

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
        if self.config.daemon.live.enabled:
            self.live = LiveFeed(
                self.config.daemon.live, 1.0 / self.period_s,
                lambda message: self.event("live", message=message),
            )  # fmt: skip
        self.event(
            "started",
            version=quadctl.__version__,
            link=str(self.link.endpoint),
            socket=str(self.server.path),
            profile=self.profile.name,
            dry_run=self.dry_run,
        )
        f = self.flight
        self.notifier.ready(f"{f.state.value}: {f.state_reason}")
        # The cyclic garbage collector would otherwise run whenever allocations cross its
        # threshold — inside a tick, for 1–10 ms (measured). Everything allocated so far lives
        # as long as the daemon (freeze it out of every scan), and the loop collects itself
        # where it has slack (``FixedRateLoop._collect_garbage``). Per-tick values have no
        # cycles and are freed by reference counting as before.
        gc.collect()
        gc.freeze()
        gc.disable()
        # From here the loop reads the link at each tick; arrivals no longer wake it.
        self.link.transport.tick_driven(True)
        control = asyncio.create_task(self.loop.run(self.exit_event), name="control loop")
        stopper = asyncio.create_task(self._stopper(), name="stopper")
        exiting = asyncio.create_task(self.exit_event.wait(), name="exit")
        failure: BaseException | None = None
        try:
            await asyncio.wait((control, exiting), return_when=asyncio.FIRST_COMPLETED)
            if control.done() and not control.cancelled():
                failure = control.exception()
            if failure is not None:
                self._control_loop_failed(failure)
        finally:
            control.cancel()
            stopper.cancel()
            exiting.cancel()
            self.link.transport.tick_driven(False)  # the last commands' replies: read them
            for t in (control, stopper, *self._tasks):
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            # The last word to the motors is the minimum (if they are ours at all; in state
            # autopilot the output stage sends nothing: the autopilot flies the vehicle down).
            armed = self.link.autopilot_armed()
            for _ in range(3):
                self.output.send(f.pwm_min, f.state, autopilot_armed=armed)
            self.close_log()
            for t in self._tasks:  # the log's writer finishing its file
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            await self.link.close()
            await self.server.close()
            self.event("exited")
            if self.live is not None:
                self.live.close()
        if failure is not None:
            raise ControlLoopFailed(f"the control loop failed: {failure!r}") from failure

    def _control_loop_failed(self, exc: BaseException) -> None:
        """A tick raised (a bug): nothing flies the vehicle from here. Armed, the daemon hands
        it to the autopilot, whose failover lands it (in the air: silent from here on), or
        cuts on the ground (the last word in ``run`` is then the minimum). The traceback
        goes to the journal, the failsafe to the flight's log; the daemon then exits 1, and
        systemd's restart finds the autopilot flying and stands by."""
        log.error("control loop failed", exc_info=exc)
        reason = f"control loop failed: {type(exc).__name__}: {exc}"
        if self.flight.state in ARMED_STATES:
            self.flight.failsafe(self.clock(), "handover", reason)
        else:
            self.event("loop", reason=reason)
