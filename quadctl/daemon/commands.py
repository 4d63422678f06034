"""The control socket's commands: each request checked against the flight's state, then
turned into what the flight should do.

A handler may await (the audit, the autopilot's answer, a trajectory's check); the
control loop ticks meanwhile, so a handler looks at the state again after each await
before it acts.

Size: one handler per control-socket command, each with its checks and its awaits;
the guards of the flight's intents live in ``flight``.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.autopilot import motor_test, profiles
from quadctl.autopilot.profiles import OutputProfile
from quadctl.core.trajectory import Quintic, Trajectory, TrajectorySequence
from quadctl.daemon.autopilot_audit import AutopilotAudit
from quadctl.daemon.flight import Flight, State
from quadctl.daemon.flightlog import FlightRecording
from quadctl.daemon.loop import FixedRateLoop
from quadctl.daemon.supervisor import Supervisor
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.param_protocol import NoAnswer
from quadctl.settings import Config
from quadctl.trajectory_file import (
    Limits,
    TrajectoryError,
    trajectory_from_any,
    validate_async,
)

log = logging.getLogger("quadctl.daemon")
MAV = mavlink2


PREARM_WAIT_S = 2.0  # a new mode's pre-arm verdict (PX4 re-runs its checks at ~2 Hz)
ARM_RETRY_S = 0.25  # between arms PX4 answered TEMPORARILY_REJECTED, for PREARM_WAIT_S


def mode_name(profile: OutputProfile) -> str:
    """The profile's flight mode as its autopilot's ground stations name it."""
    mode = profile.flight_mode
    return "none" if mode is None else profiles.mode_name(profile.autopilot, mode)


def _refuse(text: str) -> dict[str, Any]:
    return {"ok": False, "error": text}


class Daemon(Protocol):
    """What a command may touch of the daemon, and nothing else: the flight it steers, the
    trajectory it uploads, the autopilot's link, audit and last words, the log it opens,
    the loop whose slack it waits for. ``FlightDaemon`` is one; a command cannot reach the
    tick, the output stage or the socket server."""

    config: Config
    clock: Callable[[], float]
    flight: Flight
    supervisor: Supervisor
    profile: OutputProfile
    limits: Limits
    link: MavlinkLink
    audit: AutopilotAudit
    log: FlightRecording
    loop: FixedRateLoop
    uploaded: Trajectory | None
    uploaded_source: str
    stop_requested: bool
    statustexts: list[tuple[float, str]]
    events: list[dict[str, Any]]
    prearm: tuple[float, bool | None] | None
    telemetry_verdict: tuple[bool, str]

    def event(self, kind: str, **fields: Any) -> None: ...

    def close_log(self) -> None: ...

    def status(self) -> dict[str, Any]: ...


class Commands:
    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.flight = daemon.flight
        self._testing: motor_test.MotorCheck | None = None  # the motor a test spins now

    async def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        await self.daemon.loop.after_tick()  # in the tick's slack, never just before a deadline
        cmd = req["cmd"]
        handler = getattr(self, f"_cmd_{cmd}", None)
        if handler is None:
            return {"ok": False, "error": f"unknown command {cmd!r}"}
        try:
            reply: dict[str, Any] = await handler(req)
        except asyncio.CancelledError:  # its client hung up (control_socket): not done, ever
            self.daemon.event("command", cmd=cmd, ok=False, error="abandoned by its client")
            raise
        except Exception as exc:  # a bug in a handler must not take the daemon down
            log.exception("command %s failed", cmd)
            reply = {"ok": False, "error": f"internal error: {exc}"}
        if cmd != "status":
            self.daemon.event(
                "command", cmd=cmd, ok=reply.get("ok", False), error=reply.get("error")
            )
        return reply

    def _autopilot_said(self, t_ask: float) -> str:
        """ ": text; text" of the autopilot's STATUSTEXTs since ``t_ask`` (each once), or ""."""
        texts = [t for ts, t in self.daemon.statustexts if ts >= t_ask - 0.1]
        return f": {'; '.join(dict.fromkeys(texts))}" if texts else ""

    def _state(self) -> State:
        """The state now (after an await, when a handler's earlier check may be stale)."""
        return self.flight.state

    async def _cmd_status(self, req: dict[str, Any]) -> dict[str, Any]:
        return self.daemon.status()

    async def _cmd_preflight(self, req: dict[str, Any]) -> dict[str, Any]:
        if self.flight.state == State.DISCONNECTED:
            return _refuse(f"no autopilot: {self.daemon.supervisor.not_ready_reason}")
        return {"ok": True, "audit": await self.daemon.audit.run(fresh=True),
                "profile": self.daemon.profile.name,
                "config": str(self.daemon.config.source)}  # fmt: skip

    async def _cmd_arm(self, req: dict[str, Any]) -> dict[str, Any]:
        daemon = self.daemon
        if self.flight.state != State.READY:
            reason = daemon.supervisor.not_ready_reason
            why = f": {reason}" if reason else ""
            return _refuse(f"cannot arm in state {self.flight.state.value}{why}")
        if daemon.stop_requested:
            return _refuse("daemon is stopping")
        if self.flight.motor_testing:
            return _refuse("a motor test is running")
        refusal = daemon.audit.refusal(await daemon.audit.run())
        if refusal is not None:
            return _refuse(refusal)
        if self._state() != State.READY:  # the audit took a moment
            return _refuse(f"state changed to {self.flight.state.value} during the audit")
        problem = daemon.log.start(daemon.events)
        if problem is not None:
            if daemon.config.daemon.log_required:
                return _refuse(f"{problem} (log_required is true)")
            daemon.event("log", message=f"flying without a log: {problem}")
        t_ask = self.daemon.clock()
        with self.flight.arm_in_progress():
            try:
                return await self._arm(t_ask)
            except asyncio.CancelledError:
                # The client hung up (control_socket): it was told the arm failed, so undo
                # what the arm got to. The disarm goes out directly (not as the flight's
                # pending disarm): if the autopilot never armed, it is a no-op.
                daemon.close_log()
                self.flight.on_disarm(False)
                raise

    async def _enter_mode(self, t_ask: float) -> str | None:
        """The profile's flight mode, before arming (why it failed, or None).

        ArduPilot: GUIDED_NOGPS by MAV_CMD_DO_SET_MODE(1, 20). PX4: OFFBOARD by
        MAV_CMD_DO_SET_MODE(1, 6, 0), which it grants only while our setpoints already
        stream (the output stage sends them from the connection on)."""
        daemon = self.daemon
        mode = daemon.profile.flight_mode
        hb = daemon.link.autopilot_heartbeat
        if mode is None or (hb is not None and int(hb.value.custom_mode) == mode):
            return None
        params = (1.0, float(mode >> 16), float((mode >> 24) & 0xFF)) if mode >= 1 << 16 else (
            1.0, float(mode))  # fmt: skip
        try:
            result = await daemon.link.command(MAV.MAV_CMD_DO_SET_MODE, *params)
        except TimeoutError:
            return f"the autopilot did not answer the mode change to {mode_name(daemon.profile)}"
        if result != MAV.MAV_RESULT_ACCEPTED:
            texts = [t for ts, t in daemon.statustexts if ts >= t_ask - 0.1]
            detail = f": {'; '.join(texts)}" if texts else ""
            return (
                f"the autopilot refused {mode_name(daemon.profile)} (MAV_RESULT {result}){detail}"
            )
        deadline = self.daemon.clock() + daemon.config.daemon.failsafe.heartbeat_timeout_s
        while self.daemon.clock() < deadline:  # arm only once the heartbeat shows the mode
            hb = daemon.link.autopilot_heartbeat
            if hb is not None and hb.received_s > t_ask and int(hb.value.custom_mode) == mode:
                daemon.event("link", message=f"autopilot in {mode_name(daemon.profile)}")
                await self._prearm_in_mode(self.daemon.clock())
                return None
            await asyncio.sleep(0.02)
        return (
            f"the autopilot accepted {mode_name(daemon.profile)} but its heartbeat does not show it"
        )

    async def _prearm_in_mode(self, since_s: float) -> None:
        """After a mode change, until the autopilot's pre-arm verdict for the new mode is
        in (a SYS_STATUS after it, pre-arm bit healthy), at most PREARM_WAIT_S. PX4 judges
        its checks per mode, a few times a second: an arm sent right after OFFBOARD was
        granted met "Resolve system health failures first" on PX4 SIH (1 time in 4), the
        checks passing 0.1 s later. Past the wait, the arm goes and the autopilot decides."""
        daemon = self.daemon
        deadline = since_s + PREARM_WAIT_S
        while self.daemon.clock() < deadline:
            seen = daemon.prearm
            if seen is None or (seen[0] > since_s and seen[1] is not False):
                return  # no verdict reported at all, or a passing (or absent) one since
            await asyncio.sleep(0.02)

    async def _arm(self, t_ask: float) -> dict[str, Any]:
        daemon = self.daemon
        link = daemon.link
        problem = await self._enter_mode(t_ask)
        if problem is not None:
            daemon.close_log()
            return _refuse(problem)
        retry_until = self.daemon.clock() + PREARM_WAIT_S
        while True:
            try:
                result: int | None = await link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            except TimeoutError:
                # Every ACK may be lost while the command itself got through: the autopilot
                # can be armed now. Its heartbeat says which; never leave it armed with
                # nobody flying it.
                result = None
            # TEMPORARILY_REJECTED is MAVLink's "valid, retry later": PX4's answer while its
            # checks for a mode just entered are not re-run yet. On PX4 SIH the SYS_STATUS
            # after OFFBOARD said ready and the arm 0.2 s later was still refused (2 of 4
            # tier runs); its checks pass within a second. A refusal it keeps is final.
            if result != MAV.MAV_RESULT_TEMPORARILY_REJECTED or self.daemon.clock() > retry_until:
                break
            await asyncio.sleep(ARM_RETRY_S)
        if result is not None and result != MAV.MAV_RESULT_ACCEPTED:
            daemon.close_log()
            # ArduPilot reports every failing check, one STATUSTEXT each; PX4 in EVENTs.
            detail = self._autopilot_said(t_ask)
            return _refuse(f"autopilot refused to arm (MAV_RESULT {result}){detail}")
        # Heartbeats may come at 1 Hz: allow for a few lost on a bad link (as heartbeat_timeout_s).
        deadline = self.daemon.clock() + daemon.config.daemon.failsafe.heartbeat_timeout_s
        while self.daemon.clock() < deadline:
            hb = link.autopilot_heartbeat
            if hb is not None and hb.received_s > t_ask:
                if hb.value.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED:
                    break
                if result is None:  # no ACK and a heartbeat after the ask shows it disarmed
                    daemon.close_log()
                    return _refuse("autopilot did not answer the arm command")
            await asyncio.sleep(0.02)
        else:
            daemon.close_log()
            self.flight.request_disarm(force=False)  # it may be armed after all: undo it
            if result is None:
                return _refuse(
                    "autopilot did not answer the arm command, nor send a heartbeat; disarming"
                )
            return _refuse("autopilot acknowledged arming but its heartbeat does not show armed")
        if result is None:
            daemon.event("link", message="arm: no COMMAND_ACK, but the heartbeat shows armed")
        fresh, why = daemon.telemetry_verdict  # the latest tick's (ticks ran while we waited)
        if not fresh:  # readiness lapsed while the autopilot was arming: undo it
            daemon.close_log()
            self.flight.request_disarm(force=False)
            return _refuse(f"not ready any more ({why}); disarming")
        hb = link.autopilot_heartbeat
        assert hb is not None
        self.flight.confirm_armed(int(hb.value.custom_mode), hb.received_s)
        return {"ok": True, "state": self.flight.state.value, "log": str(daemon.log.path)}

    async def _cmd_disarm(self, req: dict[str, Any]) -> dict[str, Any]:
        f = self.flight
        if (refused := f.request_disarm_on_ground()) is not None:
            return _refuse(refused)
        return {"ok": True, "state": f.state.value}

    async def _cmd_takeoff(self, req: dict[str, Any]) -> dict[str, Any]:
        f, limits = self.flight, self.daemon.limits
        if f.state != State.ARMED:
            return _refuse(f"take-off needs state armed, not {f.state.value}")
        alt = req.get("alt_m", self.daemon.config.daemon.flight.takeoff_alt_m)
        if (
            isinstance(alt, bool)
            or not isinstance(alt, int | float)
            or not math.isfinite(alt)
            or alt <= 0
        ):
            return _refuse(f"alt_m must be a positive number, got {alt!r}")
        # Until the autopilot passes thrust to the motors, a climb's reference would only
        # wind the position loop up against the ground: wait for it.
        delay_s = self.daemon.profile.motor_start_delay_s
        wait_s = f.armed_at_s + delay_s - self.daemon.clock()
        if wait_s > 0:
            self.daemon.event("link", message=f"take-off in {wait_s:.1f} s: the autopilot starts "
                                         f"its motors {delay_s:g} s after the arm")  # fmt: skip
            await asyncio.sleep(wait_s)
            if self._state() != State.ARMED:  # changed while we waited
                return _refuse(f"take-off needs state armed, not {f.state.value}")
        state = f.last_state
        if state is None:
            return _refuse("no telemetry")
        top_z = state.pos_m[2] + float(alt)
        if not limits.fence_min_m[2] <= top_z <= limits.fence_max_m[2]:
            return _refuse(f"take-off to z = {top_z:.2f} m would leave the geofence")
        duration = f.begin_takeoff(self.daemon.clock(), state, float(alt))
        return {"ok": True, "state": f.state.value, "duration_s": duration,
                "waited_s": round(max(wait_s, 0.0), 3)}  # fmt: skip

    async def _cmd_upload(self, req: dict[str, Any]) -> dict[str, Any]:
        daemon = self.daemon
        source = str(req.get("source", "upload"))
        if "trajectory" not in req:
            return _refuse('upload needs a "trajectory" (YAML text or mapping)')
        if self.flight.state == State.TRACKING:
            return _refuse("cannot replace the trajectory being flown: hold first")
        try:
            traj = trajectory_from_any(req["trajectory"], source)
            await validate_async(traj, daemon.limits, source)
        except TrajectoryError as exc:
            return _refuse(str(exc))
        if self._state() == State.TRACKING:  # started while we were checking
            return _refuse("cannot replace the trajectory being flown: hold first")
        daemon.uploaded = traj
        daemon.uploaded_source = source
        return {"ok": True, "duration_s": traj.duration_s}

    async def _cmd_start(self, req: dict[str, Any]) -> dict[str, Any]:
        daemon, f = self.daemon, self.flight
        if f.state != State.HOLD:
            return _refuse(f"start needs state hold (after take-off), not {f.state.value}")
        if daemon.uploaded is None:
            return _refuse("no trajectory uploaded")
        here, yaw = f.here()
        first = daemon.uploaded.sample(0.0)
        dist = math.dist(here, first.pos_m)
        # A gentle transfer: peak speed a quarter of the limit (min-jerk peaks at 1.875× the mean).
        duration = max(2.0, 1.875 * dist / (0.25 * daemon.config.daemon.flight.max_speed_m_s))
        # Arrive with the trajectory's own velocity and acceleration: no step at the join.
        transfer = Quintic(
            here, first.pos_m, first.vel_m_s, first.acc_m_s2, duration, yaw, first.yaw_rad
        )
        try:  # the uploaded part was checked at upload; the transfer is new
            await validate_async(transfer, daemon.limits, "transfer to the trajectory's start")
        except TrajectoryError as exc:
            return _refuse(str(exc))
        if self._state() != State.HOLD:
            return _refuse(f"state changed to {f.state.value} during the check")
        plan = TrajectorySequence([transfer, daemon.uploaded])
        f.begin_tracking(
            self.daemon.clock(), plan, f"start {daemon.uploaded_source} ({duration:.1f} s transfer)"
        )
        return {
            "ok": True,
            "state": f.state.value,
            "transfer_s": duration,
            "duration_s": plan.duration_s,
        }

    async def _cmd_hold(self, req: dict[str, Any]) -> dict[str, Any]:
        f = self.flight
        if (refused := f.request_hold(self.daemon.clock())) is not None:
            return _refuse(refused)
        return {"ok": True, "state": f.state.value}

    async def _cmd_land(self, req: dict[str, Any]) -> dict[str, Any]:
        f = self.flight
        if (refused := f.request_land(self.daemon.clock())) is not None:
            return _refuse(refused)
        return {"ok": True, "state": f.state.value}

    async def _cmd_motor_test(self, req: dict[str, Any]) -> dict[str, Any]:
        """Props off, on the ground: without ``motor`` the plan (each of the autopilot's
        motors, where it should be and which way it should turn); with ``motor`` m, the
        autopilot's own motor test spins Motor m at ``throttle_pct`` for ``seconds``, and the
        reply comes once it has stopped. Refused unless ready (connected, disarmed, quadctl
        not flying) and ``props_off`` is true."""
        daemon, f = self.daemon, self.flight
        if req.get("props_off") is not True:
            return _refuse("motor test: take the propellers off, then confirm with props_off")
        if not daemon.profile.facts.motor_test:
            return _refuse(f"motor test: profile {daemon.profile.name} has no autopilot")
        if f.state != State.READY:
            why = (
                f": {daemon.supervisor.not_ready_reason}"
                if daemon.supervisor.not_ready_reason
                else ""
            )
            return _refuse(f"motor test needs state ready, not {f.state.value}{why}")
        try:
            throttle = float(req.get("throttle_pct", 10.0))
            seconds = float(req.get("seconds", 2.0))
        except (TypeError, ValueError):
            return _refuse("motor test: throttle_pct and seconds must be numbers")
        if not 0.0 < throttle <= motor_test.MAX_THROTTLE_PCT:
            return _refuse(f"motor test: throttle_pct {throttle:g} outside (0, "
                           f"{motor_test.MAX_THROTTLE_PCT:g}] %")  # fmt: skip
        if not 0.0 < seconds <= motor_test.MAX_SPIN_S:
            return _refuse(
                f"motor test: seconds {seconds:g} outside (0, {motor_test.MAX_SPIN_S:g}]"
            )
        try:
            plan = await self._motor_plan()
        except (ValueError, NoAnswer) as exc:
            return _refuse(f"motor test: {exc}")
        lines = [c.line() for c in plan]
        motor = req.get("motor")
        if motor is None:
            return {"ok": True, "plan": lines}
        if isinstance(motor, bool) or not isinstance(motor, int) or not 1 <= motor <= len(plan):
            return _refuse(f"motor test: motor {motor!r} is not one of 1..{len(plan)}")
        if self._state() != State.READY:  # the parameter reads took a moment
            return _refuse(f"state changed to {f.state.value} during the motor test's set-up")
        check = plan[motor - 1]
        self._testing = check
        with f.motor_test_in_progress():
            try:
                return await self._spin(check, throttle, seconds)
            finally:
                self._testing = None

    async def _spin(self, check: motor_test.MotorCheck, throttle: float, seconds: float
                    ) -> dict[str, Any]:  # fmt: skip
        """The autopilot's motor test of ``check``'s motor, until it answers it stopped."""
        daemon, motor = self.daemon, check.motor
        t_ask = daemon.clock()
        command, params = motor_test.command(daemon.profile.autopilot, check, throttle, seconds)
        try:
            result = await daemon.link.command(command, *params)
        except TimeoutError:
            return _refuse(f"motor test: the autopilot did not answer command {command}")
        if result != MAV.MAV_RESULT_ACCEPTED:
            detail = self._autopilot_said(t_ask)
            return _refuse(f"motor test: the autopilot refused (MAV_RESULT {result}){detail}")
        daemon.event("motor_test", motor=motor, where=check.where, spin=check.spin,
                throttle_pct=throttle, seconds=seconds)  # fmt: skip
        # ArduPilot arms its motors for the test (its heartbeat shows armed meanwhile):
        # done at a heartbeat after the test's time that shows it disarmed again.
        end = t_ask + seconds
        deadline = end + daemon.config.daemon.failsafe.heartbeat_timeout_s
        while daemon.clock() < deadline:
            hb = daemon.link.autopilot_heartbeat
            if hb is not None and hb.received_s >= end and not daemon.link.autopilot_armed():
                return {"ok": True, "motor": motor, "line": check.line()}
            await asyncio.sleep(0.05)
        return _refuse("motor test: no disarmed heartbeat from the autopilot after the test")

    async def _motor_plan(self) -> list[motor_test.MotorCheck]:
        daemon = self.daemon
        names = motor_test.plan_params(daemon.profile.autopilot)
        return motor_test.plan(
            daemon.profile.autopilot, daemon.config, await daemon.audit.reader.read(names)
        )

    async def _cmd_kill(self, req: dict[str, Any]) -> dict[str, Any]:
        f = self.flight
        f.request_kill(self.daemon.clock())  # the very next tick sends the minimum
        if self._testing is not None:  # the autopilot's own motor test: it stops it now
            command, params = motor_test.stop_command(self.daemon.profile.autopilot, self._testing)
            link = self.daemon.link  # sent, not awaited: a kill answers at once
            link.send(MAV.MAVLink_command_long_message(
                link.target_system or 1, link.target_component, command, 0, *params))  # fmt: skip
            self.daemon.event("motor_test", motor=self._testing.motor, stopped="kill requested")
        return {"ok": True, "state": f.state.value}
