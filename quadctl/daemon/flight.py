"""The flight: its states, the phases and the references they fly, touchdown, blind descent.

Pure: it steps with the times it is given (``time.monotonic`` seconds, from the daemon
or from a virtual clock in the tests) and owns no socket and no clock. It is told what
was observed; it answers what the motors should get, and asks, through ``on_disarm``,
for the autopilot to be disarmed.

States (every transition is an event with its reason)::

    DISCONNECTED → CONNECTED (heartbeat) → READY (fresh telemetry, checks pass)
    → ARMED (idle) → TAKEOFF → HOLD ⇄ TRACKING → LANDING → DISARMED → READY …
    plus FAILSAFE (hold, land or cut, with its reason) from any armed state, and AUTOPILOT
    from any armed state: the autopilot flies the vehicle (its failover lands it once quadctl
    goes silent, or its own failsafe or a pilot's mode took over); quadctl sends nothing and
    waits for the disarm, taking no command but a kill.

Size: the states, the phases and the intents that move them are one state machine;
apart, a guard would live away from the state it guards.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import asdict
from enum import StrEnum
from typing import Any

from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import Controller
from quadctl.core.trajectory import (
    Hover,
    Segment,
    Trajectory,
    TrajectorySequence,
    brake,
    takeoff,
)
from quadctl.core.types import ControlOutput, Reference, SampleTimes, VehicleState
from quadctl.settings import Config, FailsafeAction

BLIND_DESCENT_FRACTION = 0.9  # thrust/weight while descending without telemetry
BLIND_LIMIT_S = 5.0  # blind flight longer than this cuts the motors
TOUCHDOWN_HEIGHT_M = 0.05
TOUCHDOWN_SPEED_M_S = 0.15
TOUCHDOWN_HOLD_S = 0.3
# The autopilot's own land detector (EXTENDED_SYS_STATE on the ground) stands for "near the
# ground" while landing, as long as the estimate puts the vehicle at most this high: a
# barometer's drift moves the estimate's ground by tens of cm, the land detector reads the
# thrust and the motion. Above it, a false detection would drop the vehicle too far.
AUTOPILOT_LANDED_TRUSTED_M = 1.0
LAND_BELOW_GROUND_M = 0.2  # the landing reference ends this far below the ground: a firm touchdown
# A take-off is complete when the vehicle, not the reference, is near the top. A vehicle that
# has not climbed this share of the height by the end of the climb's reference plus the grace
# is not flying on its motors (outputs on the wrong channels, reaching no ESC): ArduPilot's
# take-off check and thrust-loss check look for the same. Then the motors are cut.
TAKEOFF_DONE_M = 0.15  # within this of the top height: take-off complete
TAKEOFF_GRACE_S = 3.0  # after the climb's reference ends
TAKEOFF_MIN_CLIMB_FRACTION = 0.25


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
    AUTOPILOT = "autopilot"
    DISARMED = "disarmed"


ARMED_STATES = {
    State.ARMED,
    State.TAKEOFF,
    State.TRACKING,
    State.HOLD,
    State.LANDING,
    State.FAILSAFE,
    State.AUTOPILOT,
}
# Armed, and this daemon's commands reach the motors (not the autopilot's own flight).
FLOWN_STATES = ARMED_STATES - {State.AUTOPILOT}
FLYING_STATES = {State.TAKEOFF, State.TRACKING, State.HOLD, State.LANDING}
# handover: go silent, and the autopilot's failover lands the vehicle (State.AUTOPILOT).
ACTION_RANK = {action: rank for rank, action in enumerate(FailsafeAction, 1)}
# Once the autopilot flies the vehicle itself (State.AUTOPILOT) quadctl takes no command but
# a kill: a pilot takes over with the autopilot's own modes, quadctl only after the disarm.
AUTOPILOT_FLIES = (
    "the autopilot flies the vehicle ({reason}): quadctl commands nothing until it disarms; "
    "a safety pilot takes over with the autopilot's modes, `quadctl kill` stops the motors"
)

Emit = Callable[..., Any]  # emit(kind, **fields): one event for the log and the journal
PulseWidths = tuple[float, ...]  # µs, one a motor, in motor order


class Flight:
    """What the vehicle is doing and what it should do next.

    ``emit`` records events; ``on_disarm(force)`` asks for the autopilot's disarm (the
    daemon sends the command); ``on_transition(old, new)`` lets the daemon react to
    connection changes (audit a new autopilot). ``t0_s`` is the flight clock's zero,
    for the times in ``last_failsafe``.

    What others may ask of it are its intents, each with its own guard: ``request_kill``,
    ``request_disarm_on_ground``, ``request_land``, ``request_hold`` (the pilot's; the
    guarded ones return why not, or None), ``confirm_armed`` and ``disarmed`` (what the
    autopilot said), ``failsafe`` (the rules' verdicts), ``arm_in_progress`` and
    ``motor_test_in_progress`` (while a command owns the state). Its flags are read-only.
    """

    def __init__(
        self,
        config: Config,
        controller: Controller,
        mixer: Mixer,
        *,
        t0_s: float,
        emit: Emit,
        on_disarm: Callable[[bool], None],
        on_transition: Callable[[State, State], None] | None = None,
    ) -> None:
        self.config = config
        self.controller = controller
        self.mixer = mixer
        self.t0_s = t0_s
        self.emit = emit
        self.on_disarm = on_disarm
        self.on_transition = on_transition
        v = config.vehicle
        self.period_s = 1.0 / config.loop.rate_hz
        self.pwm_min: PulseWidths = (v.pwm_min_us,) * 4
        self.pwm_idle: PulseWidths = (config.daemon.flight.idle_pwm_us,) * 4
        self.state = State.DISCONNECTED
        self.state_reason = "starting"
        self.failsafe_action: FailsafeAction | None = None
        self.failsafe_reason: str | None = None
        self.last_failsafe: dict[str, Any] | None = None
        self.last_state: VehicleState | None = None  # the last fresh one
        self.active: Trajectory | None = None
        self.active_t0 = 0.0
        self.hold_point = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        self.ground_z = 0.0
        self.touchdown_since: float | None = None
        self.landed = False
        # Whether the autopilot's land detector says the vehicle is on the ground (fresh):
        # set by the daemon each tick.
        self.autopilot_on_ground = False
        self.blind_since: float | None = None
        self.armed_mode: int | None = None
        self.armed_at_s = 0.0
        self._kill_requested = False
        self._armed_confirmed = False
        self._disarm_pending = False
        self._arming = False  # an arm request owns the state until the autopilot answers
        self._motor_testing = False  # a props-off motor test owns it until its motor stops

    # ---- flags, read-only: the intents below set them -----------------------------------

    @property
    def kill_requested(self) -> bool:
        """A kill was asked for: the minimum on every motor until the disarm."""
        return self._kill_requested

    @property
    def armed_confirmed(self) -> bool:
        """The autopilot's heartbeat showed it armed by this daemon's request."""
        return self._armed_confirmed

    @property
    def disarm_pending(self) -> bool:
        """This daemon asked the autopilot to disarm, and it has not yet."""
        return self._disarm_pending

    @property
    def arming(self) -> bool:
        return self._arming

    @property
    def motor_testing(self) -> bool:
        return self._motor_testing

    @contextlib.contextmanager
    def arm_in_progress(self) -> Iterator[None]:
        """While an arm request waits for the autopilot, it owns the state (the supervisor
        leaves the readiness alone)."""
        self._arming = True
        try:
            yield
        finally:
            self._arming = False

    @contextlib.contextmanager
    def motor_test_in_progress(self) -> Iterator[None]:
        """While the autopilot's motor test spins a motor, it owns the state."""
        self._motor_testing = True
        try:
            yield
        finally:
            self._motor_testing = False

    # ---- the pilot's intents ---------------------------------------------------------

    def request_kill(self, now: float) -> None:
        """The emergency stop: the minimum from the very next tick, whatever the state;
        armed, a cut failsafe (and the forced disarm)."""
        self._kill_requested = True
        if self.state in ARMED_STATES:
            self.failsafe(now, FailsafeAction.CUT, "kill requested")

    def request_disarm_on_ground(self) -> str | None:
        """A disarm on the ground (armed idle, landed, or after a cut): the minimum first,
        then the autopilot's disarm. Why not (in the air, or the autopilot flies), or None."""
        if self.state not in ARMED_STATES:
            return None
        if self.state == State.AUTOPILOT:
            return AUTOPILOT_FLIES.format(reason=self.state_reason)
        if (
            self.state != State.ARMED
            and not self.landed
            and self.failsafe_action != FailsafeAction.CUT
        ):
            return f"vehicle is flying ({self.state.value}): use land, or kill in an emergency"
        self._kill_requested = True  # motors to minimum before the autopilot disarms
        self.request_disarm(force=False)
        return None

    def request_hold(self, now: float) -> str | None:
        """Hover where the vehicle is, from a flying state. Why not, or None."""
        if self.state == State.AUTOPILOT:
            return AUTOPILOT_FLIES.format(reason=self.state_reason)
        if self.state not in FLYING_STATES:
            return f"hold needs a flying state, not {self.state.value}"
        self.begin_hold(now)
        self.transition(State.HOLD, "hold by request")
        return None

    def request_land(self, now: float) -> str | None:
        """Land from a flying state, or from a hold failsafe (the failsafe becomes a land).
        Already landing: nothing to do. Why not, or None."""
        in_failsafe = self.state == State.FAILSAFE
        if self.state == State.LANDING or (
            in_failsafe and self.failsafe_action == FailsafeAction.LAND
        ):
            return None
        if self.state == State.AUTOPILOT:
            return AUTOPILOT_FLIES.format(reason=self.state_reason)
        if not (
            self.state in FLYING_STATES
            or (in_failsafe and self.failsafe_action == FailsafeAction.HOLD)
        ):
            return f"land needs a flying state, not {self.state.value}"
        self.begin_landing(now)
        if in_failsafe:
            self.failsafe_action = FailsafeAction.LAND
            self.emit("failsafe", reason="land by request", action=FailsafeAction.LAND)
        else:
            self.transition(State.LANDING, "land by request")
        return None

    # ---- states ----------------------------------------------------------------------

    def transition(self, new: State, reason: str) -> None:
        if new == self.state:
            self.state_reason = reason  # the state's reason as it is now (no new event)
            return
        old = self.state
        self.state = new
        self.state_reason = reason
        self.emit("transition", **{"from": old.value, "to": new.value, "reason": reason})
        if self.on_transition is not None:
            self.on_transition(old, new)

    def failsafe(self, now: float, action: FailsafeAction | str, reason: str) -> None:
        """Act on a failsafe: the stronger action wins (hold < land < handover < cut), once
        each. Once the autopilot flies the vehicle only a cut (a kill) still acts."""
        action = FailsafeAction(action)
        if self.state == State.ARMED or self.landed:
            action = FailsafeAction.CUT  # on the ground the only safe reaction is to stop
        in_failsafe = self.state in (State.FAILSAFE, State.AUTOPILOT)
        current = ACTION_RANK[self.failsafe_action] if in_failsafe and self.failsafe_action else 0
        if ACTION_RANK[action] <= current:
            return
        self.failsafe_action = action
        self.failsafe_reason = reason
        self.last_failsafe = {"reason": reason, "action": action, "t_s": round(now - self.t0_s, 3)}
        self.emit("failsafe", reason=reason, action=action)
        if action == FailsafeAction.HANDOVER:
            # silent from now on: the autopilot flies the vehicle down
            self.transition(State.AUTOPILOT, reason)
            return
        self.transition(State.FAILSAFE, f"{reason}: {action}")
        if action == FailsafeAction.HOLD:
            self.begin_hold(now)
        elif action == FailsafeAction.LAND:
            self.begin_landing(now)
        else:
            self.request_disarm(force=True)

    def autopilot_took_over(self, now: float, reason: str) -> None:
        """The autopilot left our mode in flight: it flies (its failover, its failsafe or a
        pilot); quadctl goes silent until it disarms (on the ground, idle: a cut)."""
        self.failsafe(now, FailsafeAction.HANDOVER, reason)

    def request_disarm(self, force: bool) -> None:
        """Ask the autopilot to disarm (``force``: whatever it thinks of the landing)."""
        self._disarm_pending = True
        self.on_disarm(force)

    def confirm_armed(self, mode: int, at_s: float) -> None:
        """The autopilot's heartbeat shows armed, in ``mode``, since ``at_s`` (the flight
        clock): idle on the ground."""
        self.armed_mode = mode
        self.armed_at_s = at_s
        self._armed_confirmed = True
        self.transition(State.ARMED, "armed by request")

    def disarmed(self, reason: str) -> None:
        self.transition(State.DISARMED, reason)
        self.reset()

    def reset(self) -> None:
        self._armed_confirmed = False
        self.armed_mode = None
        self._disarm_pending = False
        self.landed = False
        self._kill_requested = False
        self.failsafe_action = None
        self.failsafe_reason = None
        self.active = None
        self.blind_since = None
        self.touchdown_since = None

    def landing(self) -> bool:
        return self.state == State.LANDING or self.failsafe_action == FailsafeAction.LAND

    def landing_overdue(self, now: float) -> bool:
        return (
            self.state in (State.LANDING, State.FAILSAFE)
            and bool(self.active_t0)
            and self.landing()
            and now - self.active_t0 > self.config.daemon.failsafe.land_timeout_s
        )

    # ---- phases ----------------------------------------------------------------------

    def here(self) -> tuple[tuple[float, float, float], float]:
        s = self.last_state
        if s is None:
            return (0.0, 0.0, 0.0), 0.0
        return s.pos_m, s.euler_rad[2]

    def begin_takeoff(self, now: float, state: VehicleState, alt_m: float) -> float:
        """Climb ``alt_m`` from where ``state`` rests; returns the climb's duration (s)."""
        self.ground_z = state.pos_m[2]
        duration = max(1.0, 1.875 * alt_m / self.config.daemon.flight.climb_speed_m_s)
        self.active = takeoff(state.pos_m, alt_m, duration, state.euler_rad[2])
        self.active_t0 = now
        # The vehicle rests on the ground: the observer starts as if the motors carried the weight
        # (ground reaction and thrust together do), so d̂ starts at zero.
        weight_n = self.config.vehicle.weight_n
        self.controller.reset(state, thrust_n=weight_n)
        # Exactly what the controller was reset with, so replay can re-run it bit for bit.
        self.emit("controller_reset", state=asdict(state), thrust_n=weight_n)
        self.transition(State.TAKEOFF, f"take-off to {alt_m:g} m")
        return duration

    def begin_tracking(self, now: float, plan: Trajectory, reason: str) -> None:
        self.active = plan
        self.active_t0 = now
        self.transition(State.TRACKING, reason)

    def begin_hold(self, now: float) -> None:
        self.hold_point, self.hold_yaw = self.here()
        self.active = Hover(self.hold_point, self.hold_yaw)
        self.active_t0 = now

    def begin_landing(self, now: float) -> None:
        pos, yaw = self.here()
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

    # ---- each tick -------------------------------------------------------------------

    def observe(self, state: VehicleState | None, fresh: bool) -> None:
        if fresh:
            self.last_state = state

    def command(
        self,
        now: float,
        state: VehicleState | None,
        fresh: bool,
        dt_s: float,
        times: SampleTimes | None,
    ) -> tuple[PulseWidths, ControlOutput | None, Reference | None]:
        """What the motors should get, the controller's output and the reference it used."""
        s = self.state
        controlled = s in FLYING_STATES or (
            s == State.FAILSAFE
            and self.failsafe_action in (FailsafeAction.HOLD, FailsafeAction.LAND)
        )
        if s == State.ARMED:
            return self.pwm_idle, None, None
        if not controlled or self.landed or self.kill_requested:
            return self.pwm_min, None, None
        if not fresh or state is None:
            return self._blind(now), None, None
        self.blind_since = None
        assert self.active is not None
        t = now - self.active_t0
        if self.landing() and self._touchdown(now, state):
            # On the ground: spool down to idle at once. Flying on, the controller would
            # fight the ground's reaction (the observers take it for a disturbance) and
            # thrash the motors until touchdown is confirmed.
            return self.pwm_idle, None, None
        ref = self.active.sample(t)
        out = self.controller.step(state, ref, dt_s, times)
        self._progress(now, t, state)
        return out.pwm_us, out, ref

    def _blind(self, now: float) -> PulseWidths:
        """No usable telemetry: level thrust, no torque. Hold hovers, land sinks, then cut."""
        if self.blind_since is None:
            self.blind_since = now
        if now - self.blind_since > BLIND_LIMIT_S or self.failsafe_action == FailsafeAction.CUT:
            if self.failsafe_action != FailsafeAction.CUT:
                self.failsafe(
                    now, FailsafeAction.CUT, f"no usable telemetry for {BLIND_LIMIT_S:g} s"
                )
            return self.pwm_min
        fraction = BLIND_DESCENT_FRACTION if self.failsafe_action == FailsafeAction.LAND else 1.0
        f = fraction * self.config.vehicle.weight_n / 4
        return (self.mixer.pwm.thrust_to_pwm_us(f),) * 4

    def _progress(self, now: float, t: float, state: VehicleState) -> None:
        """Finish take-off (on the vehicle's height) and trajectory (on time)."""
        assert self.active is not None
        if self.state == State.TAKEOFF and t >= self.active.duration_s:
            top_z = self.active.sample(self.active.duration_s).pos_m[2]
            climbed = state.pos_m[2] - self.ground_z
            if state.pos_m[2] < top_z - TAKEOFF_DONE_M:
                if t >= self.active.duration_s + TAKEOFF_GRACE_S:
                    height = top_z - self.ground_z
                    if climbed < TAKEOFF_MIN_CLIMB_FRACTION * height:
                        self.failsafe(now, FailsafeAction.CUT, (
                            f"take-off: climbed {climbed:.2f} m of {height:.2f} in {t:.1f} s: "
                            "the motor commands are not reaching the motors (check the "
                            "output channels and the autopilot's servo functions)"))  # fmt: skip
                    else:
                        self.failsafe(now, FailsafeAction.LAND, f"take-off: at {climbed:.2f} m of "
                                      f"{height:.2f} after {t:.1f} s")  # fmt: skip
                return  # the reference holds at the top meanwhile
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

    def _touchdown(self, now: float, state: VehicleState) -> bool:
        """True from the first tick near the ground and slow; landed (and disarm) after a hold.
        Near: by the estimate's height, or by the autopilot's land detector when the
        estimate is within AUTOPILOT_LANDED_TRUSTED_M of the ground."""
        height_m = state.pos_m[2] - self.ground_z
        near = height_m < TOUCHDOWN_HEIGHT_M or (
            self.autopilot_on_ground and height_m < AUTOPILOT_LANDED_TRUSTED_M
        )
        slow = abs(state.vel_m_s[2]) < TOUCHDOWN_SPEED_M_S
        if not (near and slow):
            self.touchdown_since = None
            return False
        if self.touchdown_since is None:
            self.touchdown_since = now
        elif now - self.touchdown_since > TOUCHDOWN_HOLD_S and not self.landed:
            self.landed = True
            self.emit(
                "landed",
                z_m=round(state.pos_m[2], 3),
                by="height" if height_m < TOUCHDOWN_HEIGHT_M else "autopilot",
            )
            self.request_disarm(force=False)
        return True


def tilt_rad(state: VehicleState) -> float:
    """The angle between the body's thrust axis and the vertical."""
    roll, pitch = state.euler_rad[0], state.euler_rad[1]
    return math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))
