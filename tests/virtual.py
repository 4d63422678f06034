"""The daemon's flight logic in virtual time, much faster than real time, without sockets.

The parts the daemon ticks (``LoopHealth``, ``PausedTime``, ``telemetry_verdict`` and the
daemon's own ``decide``: ``Supervisor``, ``Flight``, ``gate`` in its order), against the
in-process plant. Telemetry reaches them as a MAVLink link delivers it (``LinkTiming``: sampled on
the autopilot's clock, late, out of step with the loop); the autopilot arms, beats at
4 Hz, and disarms a round trip after it is asked. The loop keeps absolute deadlines and
skips the periods it overran, as ``FixedRateLoop`` does; ``stalls`` are stretches of
virtual time in which the daemon does not run (a stopped process) and ``slow_ticks``
ticks that take long (a starved one), while the plant flies on with the last command held.

What this leaves to the real-time tests: the link (parsing, sequence, signing), the
socket, the log writer, processes and their signals.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import ndo_controller
from quadctl.core.params import Config
from quadctl.core.trajectory import Quintic, Trajectory, TrajectorySequence
from quadctl.core.types import SampleTimes, VehicleState
from quadctl.daemon.daemon import trajectory_limits
from quadctl.daemon.decide import decide
from quadctl.daemon.flight import ARMED_STATES, Flight, State, tilt_rad
from quadctl.daemon.loop import LoopHealth, PausedTime, tick_interval_s
from quadctl.daemon.supervisor import Observation, Supervisor, telemetry_verdict
from quadctl.sim.disturbance import Disturbance, NoDisturbance, PaperGust
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import LinkTiming, TelemetryStream
from tests.conftest import DEFAULT_CONFIG

T0_S = 100.0  # the virtual monotonic clock at the start (the daemon's t0 is never zero)
HEARTBEAT_PERIOD_S = 0.25  # daemon.link.heartbeat_rate_hz = 4
COMMAND_ROUND_TRIP_S = 0.02  # a disarm command and its effect
STABILIZE = 0


@dataclass
class Tick:
    t_s: float  # since T0_S
    state: State
    pos_m: tuple[float, float, float]  # the plant's truth
    tilt_rad: float
    seen_tilt_rad: float | None  # in the fresh telemetry the tick used (None: not fresh)
    pwm_us: tuple[float, ...]
    controlled: bool


@dataclass
class VirtualFlight:
    config: Config = field(default_factory=lambda: load_config(DEFAULT_CONFIG))
    timing: LinkTiming = field(default_factory=LinkTiming)
    gust: bool = False
    # (from, to) seconds since T0_S: the daemon does not run (its ticks wait)
    stalls: list[tuple[float, float]] = field(default_factory=list)
    # (from, to): the autopilot sends no ATTITUDE / LOCAL_POSITION_NED, no heartbeat
    telemetry_off: list[tuple[float, float]] = field(default_factory=list)
    heartbeat_off: list[tuple[float, float]] = field(default_factory=list)
    # (from, to, s): each tick in the span takes this long (a process that gets a fraction
    # of a CPU); its command reaches the plant when it ends, and it may overrun
    slow_ticks: list[tuple[float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        c = self.config
        self.period_s = 1.0 / c.loop.rate_hz
        self.mixer = Mixer(c.vehicle)
        self.events: list[dict[str, Any]] = []
        self.flight = Flight(
            c,
            ndo_controller(c.vehicle, c.gains, self.mixer),
            self.mixer,
            t0_s=T0_S,
            emit=self._emit,
            on_disarm=self._on_disarm,
        )
        self.supervisor = Supervisor(c, trajectory_limits(c))
        self.health = LoopHealth(self.period_s, c.daemon.failsafe.loop_min_rate_fraction)
        self.paused = PausedTime(self.period_s)
        disturbance: Disturbance = PaperGust() if self.gust else NoDisturbance()
        self.plant = Plant(c.vehicle, c.sim, disturbance, self.mixer)
        self.plant.reset(pos_m=(0.0, 0.0, 0.0))
        rng = np.random.default_rng(self.timing.seed)
        rate = self.timing.rate_hz
        self.pos_stream = TelemetryStream(self.timing, 0.5 / rate, rng)
        self.att_stream = TelemetryStream(self.timing, 0.0, rng)
        for s in (self.pos_stream, self.att_stream):
            s.sample(0.0, self.plant.measure(), delay=False)
        self.pos_offset_m = (0.0, 0.0, 0.0)  # added to the reported position (an EKF jump)
        self.autopilot_armed = False
        self.autopilot_mode = STABILIZE
        self.statustexts: list[tuple[float, str]] = []
        self._disarm_at: float | None = None
        self.pwm_us: tuple[float, ...] = self.flight.pwm_min
        self.ticks: list[Tick] = []
        self.deadline_s = T0_S + self.period_s
        self._last_tick_t_s: float | None = None
        self.overruns = 0

    # ---- the world -------------------------------------------------------------------

    @property
    def now(self) -> float:
        return T0_S + self.plant.t_s

    def _emit(self, kind: str, **fields: Any) -> dict[str, Any]:
        record = {"kind": kind, "t_s": round(self.now - T0_S, 4), **fields}
        self.events.append(record)
        return record

    def _on_disarm(self, force: bool) -> None:
        # ArduPilot refuses a plain disarm in the air; the daemon then insists with force.
        self._disarm_at = self.now + (COMMAND_ROUND_TRIP_S if force else 2 * COMMAND_ROUND_TRIP_S)

    @staticmethod
    def _inside(t: float, spans: list[tuple[float, float]]) -> bool:
        return any(a <= t < b for a, b in spans)

    def _advance_to(self, t_abs: float) -> None:
        """Fly the plant to ``t_abs`` with the last pulse widths held (1 kHz steps)."""
        step = self.plant.step_s
        while self.now + 0.5 * step < t_abs:
            self.plant.command_pwm(self.pwm_us)  # type: ignore[arg-type]
            self.plant.advance(step)
            t = self.plant.t_s
            if self._disarm_at is not None and self.now >= self._disarm_at:
                self.autopilot_armed = False
                self._disarm_at = None
            if not self._inside(t, self.telemetry_off):
                for s in (self.pos_stream, self.att_stream):
                    if s.due(t):
                        s.sample(t, self.plant.measure())

    # ---- the daemon ------------------------------------------------------------------

    def _observe(self, now: float, loop_starved: str | None) -> Observation:
        t = now - T0_S
        t_pos, pos = self.pos_stream.receive(t)
        t_att, att = self.att_stream.receive(t)
        off = self.pos_offset_m
        shown = tuple(p + o for p, o in zip(pos.pos_m, off, strict=True))
        state = VehicleState(shown, pos.vel_m_s, att.euler_rad, att.euler_rate_rad_s)  # type: ignore[arg-type]
        fresh, why = telemetry_verdict(
            self.config.daemon.failsafe,
            state,
            self.paused.age_s("ATTITUDE", T0_S + self.att_stream.latest_read_s, now),
            self.paused.age_s("LOCAL_POSITION_NED", T0_S + self.pos_stream.latest_read_s, now),
            [
                ("ATTITUDE", float(len(self.att_stream.reads_s))),
                ("LOCAL_POSITION_NED", float(len(self.pos_stream.reads_s))),
            ],
            0,
        )
        self._times = SampleTimes(t, t_pos, t_att)
        hb_off = [span for span in self.heartbeat_off if span[0] <= t]
        hb_age = t % HEARTBEAT_PERIOD_S
        if hb_off and t < hb_off[-1][1]:
            hb_age = t - hb_off[-1][0]
        return Observation(
            now_s=now,
            state=state,
            fresh=fresh,
            why_not_fresh=why,
            heartbeat_age_s=hb_age,
            autopilot_armed=self.autopilot_armed,
            autopilot_mode=self.autopilot_mode,
            statustexts=self.statustexts,
            loop_starved=loop_starved if self.flight.state in ARMED_STATES else None,
        )

    def _tick(self, now: float, lateness_s: float) -> None:
        """``FlightDaemon._tick``, with the plant in place of the link: the same
        ``decide`` (rules, flight, gate, in that order) on this harness's observation."""
        t_s = now - T0_S
        dt_s = tick_interval_s(self._last_tick_t_s, t_s, self.period_s)
        self._last_tick_t_s = t_s
        self.paused.tick(now)
        obs = self._observe(now, self.health.tick(now, lateness_s))
        decision = decide(self.config, self.flight, self.supervisor, obs, dt_s, self._times)
        self.pwm_us = decision.pwm_us
        truth = self.plant.measure()
        seen = tilt_rad(obs.state) if obs.fresh and obs.state is not None else None
        self.ticks.append(Tick(t_s, self.flight.state, truth.pos_m, tilt_rad(truth), seen,
                               self.pwm_us, decision.out is not None))  # fmt: skip

    def run(self, duration_s: float) -> None:
        self.run_until(lambda: False, duration_s, must=False)

    def run_until(self, done: Callable[[], bool], timeout_s: float, must: bool = True) -> float:
        """Tick until ``done()``; returns the virtual seconds it took."""
        start = self.now
        while not done():
            if self.now - start > timeout_s:
                assert not must, (
                    f"not done after {timeout_s} s: {self.flight.state} {self.events[-3:]}"
                )
                break
            t = self.deadline_s
            for a, b in self.stalls:  # the daemon runs again at the end of a stall
                if a <= t - T0_S < b:
                    t = T0_S + b
            self._advance_to(t)
            held = self.pwm_us
            self._tick(self.now, self.now - self.deadline_s)
            cost = sum(c for a, b, c in self.slow_ticks if a <= self.now - T0_S < b)
            if cost > 0:
                sent, self.pwm_us = self.pwm_us, held
                self._advance_to(self.now + cost)
                self.pwm_us = sent
            self.deadline_s += self.period_s
            if self.now > self.deadline_s:  # overran into the next period: skip, never burst
                self.overruns += 1
                skipped = math.ceil((self.now - self.deadline_s) / self.period_s)
                self.deadline_s += skipped * self.period_s
        return self.now - start

    # ---- what an operator does (the checks of ``commands`` are theirs to test) --------

    def arm(self) -> None:
        self.run_until(lambda: self.flight.state == State.READY, 2.0)
        self.autopilot_armed = True
        self.flight.confirm_armed(self.autopilot_mode, self.now)

    def take_off(self, alt_m: float = 1.0) -> None:
        assert self.flight.last_state is not None
        self.flight.begin_takeoff(self.now, self.flight.last_state, alt_m)

    def fly_to_hold(self, alt_m: float = 1.0) -> None:
        self.arm()
        self.run(0.5)
        self.take_off(alt_m)
        self.run_until(lambda: self.flight.state == State.HOLD, 10.0)

    def track(self, trajectory: Trajectory) -> None:
        here, yaw = self.flight.here()
        first = trajectory.sample(0.0)
        transfer = Quintic(
            here, first.pos_m, first.vel_m_s, first.acc_m_s2, 2.0, yaw, first.yaw_rad
        )
        plan = TrajectorySequence([transfer, trajectory])
        self.flight.begin_tracking(self.now, plan, "start (virtual)")

    def land(self) -> None:
        self.flight.begin_landing(self.now)
        self.flight.transition(State.LANDING, "land by request")

    # ---- what happened ---------------------------------------------------------------

    def failsafes(self) -> list[tuple[str, str]]:
        return [(e["reason"], e["action"]) for e in self.events if e["kind"] == "failsafe"]

    def transitions(self) -> list[tuple[str, str]]:
        return [(e["from"], e["to"]) for e in self.events if e["kind"] == "transition"]

    def max_tilt_deg(self, from_s: float = 0.0) -> float:
        return math.degrees(max(t.tilt_rad for t in self.ticks if t.t_s >= from_s))

    def on_ground_disarmed(self) -> bool:
        return (
            self.flight.state in (State.DISARMED, State.READY, State.CONNECTED)
            and not self.autopilot_armed
            and self.plant.on_ground
        )
