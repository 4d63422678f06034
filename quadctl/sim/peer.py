"""``quadctl sim``: a simulated ArduPilot Copter (or PX4) on the far end of real MAVLink links.

It flies ``sim.plant.Plant`` in real time and behaves, as far as quadctl can tell, like
ArduCopter with ArduCopter's default parameters (``sim.ardupilot``: its arming checks,
land detector, auto-disarm, crash check, radio failsafe, RC input and servo outputs).
``--params FILE`` loads a ``.parm`` at start, as a ground station's ``param load`` would;
the motors' ESCs are on outputs ``esc_outputs`` (1..4), so with ArduPilot's defaults
(Motor1..4 there) quadctl's overrides reach no motor, as on the vehicle:

* HEARTBEAT as MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_ARDUPILOTMEGA with the armed flag and
  the custom mode; modes STABILIZE 0, ALT_HOLD 2, GUIDED 4, LAND 9, GUIDED_NOGPS 20 by
  MAV_CMD_DO_SET_MODE or SET_MODE, each answered by COMMAND_ACK (SET_MODE's ACK carries
  command = 11, the message id, as ArduPilot does).
* Arming by MAV_CMD_COMPONENT_ARM_DISARM with ArduCopter's checks plus EKF settle time
  and battery, each failure a STATUSTEXT in ArduPilot's words; 21196 in param2 forces. A
  MAVLink disarm is refused while ArduPilot's land detector says flying, unless forced.
* Streams by MAV_CMD_SET_MESSAGE_INTERVAL per link (ATTITUDE, LOCAL_POSITION_NED,
  SYS_STATUS, SERVO_OUTPUT_RAW; faster than 250 Hz is denied), TIMESYNC answers, and
  the parameter protocol for every parameter the rules read (MAV_GCS_SYSID,
  RC_OVERRIDE_TIME, SERVOn_FUNCTION, DISARM_DELAY, …) and the SIM_* ones, settable live.
* RC_CHANNELS_OVERRIDE with ArduPilot's rules: only from MAV_GCS_SYSID; UINT16_MAX leaves
  a channel alone (0 too on channels 9..18); 0 releases channels 1..8 (UINT16_MAX − 1 the
  others) back to the receiver; each channel's override expires after RC_OVERRIDE_TIME
  (0 disables overrides, −1 never expires), and the expiry is logged (ArduPilot says
  nothing over MAVLink).
* **Passthrough ignores arming**, as on real ArduPilot: the motors follow the overrides
  whether armed or not, unless ``refuse_disarmed_motors`` is set.

* SET_ATTITUDE_TARGET flown by the autopilot's own attitude and rate loops
  (``sim.inner_loop``): as ArduCopter in GUIDED / GUIDED_NOGPS only, its thrust a climb rate
  unless GUID_OPTIONS bit 3, GUID_TIMEOUT → level and hold altitude; ``autopilot="px4"``
  gives PX4's rules instead (``sim.px4``: its modes, OFFBOARD entry and loss, arming,
  auto-disarm, motors on outputs 1..4).

Several endpoints can be open at once (the daemon and a ground station), each with its
own stream rates, like an autopilot's serial ports.

Size: still one class for both autopilots' endpoint (the MAVLink server, the parameter
protocol, the streams, the latency queue, the real-time runner), with ArduCopter's and
PX4's rules in objects of their own (``ArduCopterRules``, ``Px4Rules``); splitting the
endpoint from one personality per firmware is open work.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import gc
import heapq
import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.autopilot import px4_facts
from quadctl.autopilot.ardupilot_facts import (
    ARMING_DELAY_S,
    GUIDED_THRUST_AS_THRUST,
    MOTOR1,
    QUAD_MOTORS,
    RC_OPTION_IGNORE_OVERRIDES,
    SERVO_OUTPUTS,
)
from quadctl.autopilot.ardupilot_facts import LAND as LAND_MODE
from quadctl.autopilot.audit import ardupilot_motor_layout
from quadctl.autopilot.failover import REPORT_NAME, SCRIPT_VERSION
from quadctl.autopilot.motor_test import clockwise_rank
from quadctl.autopilot.parm import load_param_file
from quadctl.autopilot.px4_facts import ACTUATOR_TEST_MAX_S as PX4_ACTUATOR_TEST_MAX_S
from quadctl.core.attitude_target import AttitudeTarget, ThrottleMap
from quadctl.core.frames import euler_from_quat
from quadctl.mavlink import px4_events
from quadctl.mavlink.codec import (
    FORCE_ARM_DISARM,
    RC_OVERRIDE_RELEASE_HIGH,
    RC_OVERRIDE_UNCHANGED,
    attitude_fields,
    attitude_target_from_fields,
    position_fields,
)
from quadctl.mavlink.link import reset_parser
from quadctl.mavlink.param_protocol import decode_param, encode_param
from quadctl.mavlink.signing import advance_timestamp, enable_signing
from quadctl.mavlink.transport import Transport, make_transport, parse_endpoint
from quadctl.settings import Config
from quadctl.sim import px4
from quadctl.sim.airframe import Airframe
from quadctl.sim.ardupilot import (
    DEFAULT_PARAMS,
    LAND_DETECTOR_TRIGGER_S,
    LAND_SPEED_M_S,
    MODE_NAMES,
    RECEIVER_PARAMS,
    ArduCopterRules,
    FailoverScript,
)
from quadctl.sim.autopilot_rules import Disarm, SetpointArrivals
from quadctl.sim.inner_loop import ARDUCOPTER_GAINS, PX4_GAINS, HoldStandIn, InnerLoop
from quadctl.sim.options import PeerOptions

log = logging.getLogger("quadctl.sim")
MAV = mavlink2

MODES = {name: number for number, name in MODE_NAMES.items()}
MAX_STREAM_HZ = 250.0  # ArduPilot's practical ceiling at its default 400 Hz loop
DEFAULT_STREAMS_HZ = {
    "ATTITUDE": 4.0,
    "LOCAL_POSITION_NED": 4.0,
    "SYS_STATUS": 1.0,
    "SERVO_OUTPUT_RAW": 2.0,
}
# PX4 streams its land detector's verdict to an onboard link at 5 Hz (mavlink_main.cpp,
# the Onboard mode's EXTENDED_SYS_STATE); the sim's ArduPilot sends none.
PX4_EXTENDED_SYS_STATE_HZ = 5.0
STREAMABLE = {*DEFAULT_STREAMS_HZ, "EXTENDED_SYS_STATE"}


@dataclass(frozen=True)
class _RawFrame:
    """A message pymavlink lacks (PX4's EVENT), packed as a pymavlink message packs."""

    event: px4_events.Event

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        assert not force_mavlink1, "EVENT (id 410) has no MAVLink 1 frame"
        event = dataclasses.replace(self.event, system_id=mav.srcSystem,
                                    component_id=mav.srcComponent)  # fmt: skip
        return px4_events.encode_frame(mav.seq, event)


@dataclass
class _Link:
    """One endpoint: its transport, parser and stream schedule."""

    transport: Transport
    mav: Any
    intervals_s: dict[str, float] = field(default_factory=dict)
    next_due_s: dict[str, float] = field(default_factory=dict)
    bad_packets: int = 0


class SimulatedAutopilot:
    def __init__(
        self,
        config: Config,
        options: PeerOptions,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``clock``: monotonic seconds (a virtual clock in tests/virtual.py)."""
        self.config = config
        self.clock = clock
        self.options = options
        self.rng = np.random.default_rng(options.seed)
        if options.autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"autopilot must be ardupilot or px4, got {options.autopilot!r}")
        self.px4 = options.autopilot == "px4"
        own = (
            {**px4.DEFAULT_PARAMS, "MAV_SYS_ID": float(options.system_id)}
            if self.px4
            else {**DEFAULT_PARAMS, "MAV_SYSID": float(options.system_id)}
        )
        self.params: dict[str, float] = {
            **own,
            "BATT_ARM_VOLT": 10.5,
            **RECEIVER_PARAMS,
            "SIM_WIND_SPD": options.wind_speed_m_s,
            "SIM_WIND_DIR": options.wind_dir_deg,
            "SIM_WIND_TURB": options.turbulence_m_s,
            # Fault injection (set by PARAM_SET from any endpoint), like SITL's SIM_ params:
            "SIM_TELEM_OFF": 0.0,  # 1: stop ATTITUDE and LOCAL_POSITION_NED
            "SIM_NAN_ATT": 0.0,  # 1: send NaN roll in every ATTITUDE
            "SIM_HB_OFF": 0.0,  # 1: stop heartbeats
            "SIM_DISARM": 0.0,  # write 1: the autopilot disarms on its own at once
            "SIM_POS_OFS_X": 0.0,  # m added to the reported x (an EKF position jump)
            "SIM_POS_OFS_Z": 0.0,  # m added to the reported height (a barometer's drift)
        }
        self.unknown_params: list[str] = []  # in the .parm, not in this sim: skipped
        if options.param_file is not None:
            loaded = {n: v for n, (v, _) in load_param_file(options.param_file).items()}
            for name, value in loaded.items():
                if name in self.params:
                    self.params[name] = value
                else:
                    self.unknown_params.append(name)
        if not all(1 <= n <= SERVO_OUTPUTS for n in options.esc_outputs):
            raise ValueError(f"ESC outputs must be in 1..{SERVO_OUTPUTS}: {options.esc_outputs}")
        # PX4's rules live in this class (px4.py has its constants); ArduCopter's in theirs,
        # which for PX4 only model the receiver (on a private table: PX4 has no such names).
        self.rules = ArduCopterRules(
            {**DEFAULT_PARAMS, **RECEIVER_PARAMS} if self.px4 else self.params
        )
        self.script: FailoverScript | None = None
        self._boot_scripting()
        self._script_report_due_s = 0.0
        self._land_ground_s = 0.0  # ArduCopter LAND: on the ground this long
        # How the vehicle moves under what this autopilot puts on its ESCs (airframe.py).
        self.airframe = Airframe(
            config, start_pos_m=options.start_pos_m, paper_gust=options.paper_gust,
            battery_capacity_mah=options.battery_capacity_mah,
            battery_start_fraction=options.battery_start_fraction, seed=options.seed,
            truth_mcap=options.truth_mcap,
        )  # fmt: skip
        self.plant = self.airframe.plant
        self.mixer = self.airframe.mixer  # its motors, as this autopilot's own loops mix for them
        self._apply_wind()
        self.links: list[_Link] = []
        self.armed = False
        # A props-off motor test running: (Motor m, pulse width µs, until when, clock s).
        self.motor_test: tuple[int, int, float] | None = None
        self.mode = px4.BOOT_MODE if self.px4 else MODES["STABILIZE"]
        # The autopilot's own attitude and rate loops, for SET_ATTITUDE_TARGET (and the
        # holds of its failsafes), on the same plant.
        v = config.vehicle
        spin = (
            px4_facts.SPIN
            if self.px4
            else (self.params["MOT_SPIN_MIN"], self.params["MOT_SPIN_MAX"])
        )
        self.throttle_map = ThrottleMap(v.pwm_min_us, v.pwm_max_us, *spin)
        self.inner = InnerLoop(
            PX4_GAINS if self.px4 else ARDUCOPTER_GAINS, self.mixer, self.throttle_map
        )
        self.target: AttitudeTarget | None = None  # the last SET_ATTITUDE_TARGET, as taken
        self.target_climb_m_s: float | None = None  # ArduPilot without GUID_OPTIONS bit 3
        self.setpoints = SetpointArrivals()  # the companion's setpoints (monotonic s)
        # PX4's commander and land detector (its rules); ArduCopter's are self.rules
        self.px4_rules = px4.Px4Rules(self.params, self.setpoints) if self.px4 else None
        self.hold: HoldStandIn | None = None  # the autopilot flying itself (failsafe, timeout)
        self._climb: HoldStandIn | None = None  # its z controller (thrust as a climb rate)
        self._step_s = 1.0 / config.sim.rate_hz
        self._inner_clock_s = 0.0
        self._armed_s = 0.0
        self._spool_from_s: float | None = None  # ArduCopter: its spool-up began (guided)
        self._spooled = False
        self._last_target: AttitudeTarget | None = None  # what the inner loop flew last
        self.boot_s = self.clock()
        self._skipped_s = 0.0  # wall time the plant skipped (dropped backlogs)
        self._delayed: list[tuple[float, int, int, bytes]] = []
        self._seq = 0
        self._px4_event_seq = 0
        self._events_after_ack: list[_RawFrame] = []
        self.events: list[str] = []  # what the log also says, for tests in process

    # ---- parameters and wind ---------------------------------------------------------

    def _apply_wind(self) -> None:
        p = self.params
        self.airframe.set_wind(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"], p["SIM_WIND_TURB"])

    def _event(
        self, text: str, severity: int = MAV.MAV_SEVERITY_INFO, statustext: bool = True
    ) -> None:
        log.info("%s", text)
        self.events.append(text)
        if statustext:
            self._broadcast(MAV.MAVLink_statustext_message(severity, text[:50].encode()))

    # ---- lifecycle -------------------------------------------------------------------

    async def start(self) -> None:
        for url in self.options.endpoints:
            await self.attach(make_transport(parse_endpoint(url)))
        self.boot_s = self.clock()
        self._event(
            f"sim: {'PX4' if self.px4 else 'ArduCopter'} peer up on "
            f"{', '.join(self.options.endpoints)}"
            + (f", parameters from {self.options.param_file}" if self.options.param_file else "")
            + f"; ESCs on outputs {', '.join(map(str, self.options.esc_outputs))}",
            statustext=False,
        )
        if self.unknown_params:
            self._event(
                f"sim: skipped {len(self.unknown_params)} parameters it does not have: "
                + ", ".join(self.unknown_params),
                statustext=False,
            )

    async def attach(self, transport: Transport) -> None:
        """Serve one more endpoint on ``transport`` (``start`` attaches the options' URLs)."""
        mav = MAV.MAVLink(
            None, srcSystem=self.options.system_id, srcComponent=self.options.component_id
        )
        mav.robust_parsing = True
        if self.options.signing_key is not None:
            enable_signing(mav, self.options.signing_key)
        link = _Link(transport, mav, dict.fromkeys(DEFAULT_STREAMS_HZ, 0.0))
        for name, hz in DEFAULT_STREAMS_HZ.items():
            link.intervals_s[name] = 1.0 / hz
        link.intervals_s["HEARTBEAT"] = 1.0
        if self.px4:
            link.intervals_s["EXTENDED_SYS_STATE"] = 1.0 / PX4_EXTENDED_SYS_STATE_HZ
        await transport.open(functools.partial(self._on_bytes, link))
        self.links.append(link)

    def close(self) -> None:
        for link in self.links:
            link.transport.close()
        self.airframe.close()

    async def run(self, duration_s: float | None = None) -> None:
        """Fly in real time until cancelled or ``duration_s`` passes."""
        step = 1.0 / self.config.sim.rate_hz
        start = self.clock()
        next_t = start
        last_gc_s = last_full_gc_s = start
        while duration_s is None or self.clock() - start < duration_s:
            now = self.clock()
            steps = 0
            while next_t <= now and steps < 100:
                self.step(step)
                next_t += step
                steps += 1
            if steps == 100:  # more than 0.1 s behind: drop the backlog instead of spiralling
                self._skipped_s += now + step - next_t
                next_t = now + step
            self.service(now)
            if next_t - self.clock() > GC_SLACK_S and now - last_gc_s > 1.0:
                # the young generations every second in the slack, all of them every minute,
                # as the daemon's FixedRateLoop does (the sim may not import the daemon)
                last_gc_s = now
                full = now - last_full_gc_s > 60.0
                gc.collect(2 if full else 1)
                if full:
                    last_full_gc_s = now
            await asyncio.sleep(max(0.0, next_t - self.clock()))

    # ---- physics ---------------------------------------------------------------------

    def _testing_motor(self) -> tuple[int, int] | None:
        """(Motor m, its pulse width) while a motor test runs."""
        test = self.motor_test
        if test is None or self.clock() >= test[2]:
            return None
        return test[0], test[1]

    def _servo_output(self, n: int) -> int:
        testing = None if self.armed else self._testing_motor()
        if self.px4:  # PX4 drives its motors on outputs 1..4, nothing passes through
            if n > 4:
                return 0
            if testing is not None and testing[0] == n:  # PWM_MAIN_FUNCn is Motor n
                return testing[1]
            if not self.armed:
                return px4.DISARMED_US
            assert self.px4_rules is not None
            mix = self.px4_rules.mixer_pwm_us
            return round(mix[n - 1]) if mix is not None else int(px4.OUTPUT_RANGE_US[0])
        func = int(self.params[f"SERVO{n}_FUNCTION"])
        if testing is not None and MOTOR1 <= func < MOTOR1 + QUAD_MOTORS:
            # ArduPilot's motor test: the motor at its pulse width, the others at their minimum
            return (
                testing[1] if func - MOTOR1 + 1 == testing[0] else int(self.params["MOT_PWM_MIN"])
            )
        us = self.rules.servo_output(n, self.armed)
        if self.options.refuse_disarmed_motors and not self.armed and us:
            return int(self.params["MOT_PWM_MIN"])
        return us

    @property
    def servo_out_us(self) -> list[int]:
        """SERVO1..16 now (µs, 0 = no pulses)."""
        return [self._servo_output(n) for n in range(1, SERVO_OUTPUTS + 1)]

    def _expire_overrides(self, now: float) -> None:
        if self.px4:
            return
        expired = self.rules.expire_overrides(now)
        if expired:
            # ArduPilot says nothing over MAVLink; the outputs fall back to the receiver.
            self._event(
                f"RC override timeout ({self.params['RC_OVERRIDE_TIME']:g} s) on RC "
                + ", ".join(map(str, sorted(expired)))
                + ": back to the receiver ("
                + ", ".join(f"RC{ch} {self.rules.radio_in(ch)} us" for ch in sorted(expired))
                + ")",
                MAV.MAV_SEVERITY_WARNING,
                statustext=False,
            )

    def step(self, dt: float) -> None:
        """``dt`` of the autopilot's loop and the airframe under it: overrides expire, its own
        attitude loops fly, the ESCs' pulse widths move the airframe, its rules judge
        (``run`` calls it at ``sim.rate_hz``; tests/virtual.py on a virtual clock)."""
        now = self.clock()
        self._expire_overrides(now)
        if self.script is not None:
            said = self.script.update(now, self.armed, self.mode)
            self.rules.script_pwm_us = self.script.pwm_us
            if said is not None:
                self._event(said, MAV.MAV_SEVERITY_CRITICAL)
                self._set_mode(LAND_MODE)
        self._fly_inner(dt, now)
        # Only the outputs wired to ESCs every step; all sixteen when reported (servo_out_us).
        esc = tuple(float(self._servo_output(n)) for n in self.options.esc_outputs)
        self.airframe.step(esc, dt)
        t = self.plant.truth()
        if self.px4_rules is not None:
            verdict, said = self.px4_rules.update(
                dt, now, self.armed, self.mode, self._throttle_out, t.vel_m_s[2], t.on_ground
            )
            if said is not None:
                self._event(said, MAV.MAV_SEVERITY_CRITICAL)
        else:
            flown = self.target if self._guided() and self.hold is None else None
            own_throttle = self._guided() or self.mode == LAND_MODE
            verdict = self.rules.update(
                dt, self.armed, self.mode, t.vel_m_s, t.quat,
                autopilot_throttle=self._throttle_out if own_throttle else None,
                target_euler=flown.euler_rad if flown is not None else None,
            )  # fmt: skip
            if verdict is None:
                verdict = self._land_complete(dt, t.on_ground)
        if isinstance(verdict, Disarm):
            self.disarm(verdict)
        elif verdict is not None:
            self._event("Radio Failsafe", MAV.MAV_SEVERITY_WARNING)
            self._set_mode(verdict)
        if self.airframe.truth_due(now):
            self.airframe.record_truth(now, self.servo_out_us, self.armed)

    # ---- the autopilot's own attitude loops (attitude targets) -------------------------

    def _guided(self) -> bool:
        return not self.px4 and self.mode in (MODES["GUIDED"], MODES["GUIDED_NOGPS"])

    def _land_complete(self, dt: float, on_ground: bool) -> Disarm | None:
        """ArduCopter LAND: disarmed once the land detector has had the vehicle on the
        ground for its trigger time (ModeLand::run, land_detector.cpp)."""
        if not self.armed or self.mode != LAND_MODE or not on_ground:
            self._land_ground_s = 0.0
            return None
        self._land_ground_s += dt
        return Disarm(None, "LANDED") if self._land_ground_s >= LAND_DETECTOR_TRIGGER_S else None

    @property
    def _throttle_out(self) -> float:
        return self._last_target.throttle if self._last_target is not None else 0.0

    def _flown_target(self, now: float) -> AttitudeTarget | None:
        """What the autopilot's attitude loop flies now, or None (it does not fly one)."""
        ardupilot_land = not self.px4 and self.mode == LAND_MODE
        if not self.armed or not (self.px4 or self._guided() or ardupilot_land):
            return None  # (ArduPilot outside its own flying modes: before any work, every step)
        t = self.plant.truth()
        yaw = euler_from_quat(t.quat)[2]
        if ardupilot_land:
            return None if self.hold is None else self.hold.target(t.pos_m, t.vel_m_s, yaw,
                                                                   self._step_s)  # fmt: skip
        if self.px4:
            if self.mode == px4_facts.OFFBOARD and self.target is not None:
                return self.target
            if self.hold is not None:
                return self.hold.target(t.pos_m, t.vel_m_s, yaw, self._step_s)
            return AttitudeTarget((0.0, 0.0, yaw), (0.0, 0.0, 0.0), 0.0)  # Stabilized, stick down
        last = self.setpoints.last_s()
        timeout = self.params["GUID_TIMEOUT"]
        if self.target is None or last is None or now - last > timeout:
            if self.hold is None and self.target is not None:  # ModeGuided: angle timeout
                self._event(f"sim: guided attitude target older than {timeout:g} s: level, "
                            "climb rate 0", statustext=False)  # fmt: skip
                self.hold = self._hold_here(horizontal=False)
            if self.hold is None:
                return None
            return self.hold.target(t.pos_m, t.vel_m_s, yaw, self._step_s)
        self.hold = None
        target = self.target
        if self.target_climb_m_s is not None:  # thrust is a climb rate: ArduPilot's z controller
            if self._climb is None:
                self._climb = self._hold_here(horizontal=False)
                self._climb.hold_z = False
            self._climb.climb_m_s = self.target_climb_m_s
            z = self._climb.target(t.pos_m, t.vel_m_s, yaw, self._step_s)
            target = AttitudeTarget(target.euler_rad, target.body_rate_rad_s, z.throttle)
        else:
            self._climb = None
        if not self._motors_started(now, target.throttle):
            return AttitudeTarget(target.euler_rad, target.body_rate_rad_s, 0.0)
        if self.params["ATC_ANGLE_BOOST"] != 0:  # get_throttle_boosted: 1/cos(tilt)
            cos_tilt = math.cos(target.euler_rad[0]) * math.cos(target.euler_rad[1])
            boosted = target.throttle / min(max(cos_tilt, 0.1), 1.0)
            target = AttitudeTarget(target.euler_rad, target.body_rate_rad_s, boosted)
        return target

    def _motors_started(self, now: float, throttle: float) -> bool:
        """ArduCopter passes a guided thrust to the motors only ARMING_DELAY_SEC (2 s) after
        the arm (Copter::motors_output: interlock off) and then after a spool-up of
        MOT_SPOOL_TIME that a positive thrust starts (ModeGuided::angle_control_run, landed)."""
        if self._spooled:
            return True
        if now - self._armed_s < ARMING_DELAY_S or throttle <= 0.0:
            return False
        if self._spool_from_s is None:
            self._spool_from_s = now
        self._spooled = now - self._spool_from_s >= self.params["MOT_SPOOL_TIME"]
        return self._spooled

    def _hold_here(self, horizontal: bool, land_speed_m_s: float = 0.0) -> HoldStandIn:
        v = self.config.vehicle
        return HoldStandIn(self.throttle_map, self.mixer.pwm, v.mass_kg, v.gravity_m_s2,
                           self.plant.truth().pos_m, horizontal, land_speed_m_s)  # fmt: skip

    def _fly_inner(self, dt: float, now: float) -> None:
        target = self._flown_target(now)
        self._last_target = target
        # whose mixer this is: PX4's rules, or ArduCopter's (its Motor outputs)
        own: px4.Px4Rules | ArduCopterRules = self.px4_rules or self.rules
        if target is None:
            if own.mixer_pwm_us is not None:  # the loop stops: start afresh next time
                own.mixer_pwm_us = None
                self.inner.reset()
            return
        self._inner_clock_s += dt
        if (
            own.mixer_pwm_us is not None
            and self._inner_clock_s < 1.0 / self.inner.gains.loop_hz - 1e-9
        ):
            return
        t = self.plant.truth()
        landed = t.on_ground and target.throttle < 0.05
        self.inner.thrust_expo = 0.0 if self.px4 else self.params["MOT_THST_EXPO"]
        own.mixer_pwm_us = self.inner.step(
            max(self._inner_clock_s, dt), t.quat, t.rate_body_rad_s, target, landed
        )
        self._inner_clock_s = 0.0

    def _on_set_attitude_target(self, link: _Link, msg: Any) -> None:
        now = self.clock()
        q = tuple(float(v) for v in msg.q)
        values = (*q, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust)
        if not all(math.isfinite(v) for v in values) or abs(sum(c * c for c in q) - 1.0) > 1e-3:
            return  # both autopilots drop a setpoint they cannot use
        rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
        if self.px4:
            # mavlink_receiver: an attitude with its thrust (thrust_body z = −thrust); the
            # roll/pitch rates are not used with an attitude (the inner loop's rate_ff).
            self.setpoints.received(now)
            self.target = attitude_target_from_fields(q, rates, min(max(msg.thrust, 0.0), 1.0))  # type: ignore[arg-type]
            return
        if self.script is not None:
            self.script.command(msg.get_srcSystem(), msg.get_srcComponent(), now, None)
        if not self._guided():
            return  # GCS_MAVLINK_Copter: only in a guided mode
        if int(self.params["GUID_OPTIONS"]) & GUIDED_THRUST_AS_THRUST:
            throttle, climb = min(max(msg.thrust, -1.0), 1.0), None
        else:  # thrust 0..1 is a climb rate: 0.5 holds, above climbs at up to WPNAV_SPEED_UP
            t = min(max(msg.thrust, 0.0), 1.0)
            up, down = self.params["WPNAV_SPEED_UP"] / 100, self.params["WPNAV_SPEED_DN"] / 100
            climb = (t - 0.5) * 2.0 * (up if t > 0.5 else down)
            throttle = 0.0
        self.setpoints.received(now)
        self.target = attitude_target_from_fields(q, rates, max(throttle, 0.0))  # type: ignore[arg-type]
        self.target_climb_m_s = climb

    # ---- PX4 ---------------------------------------------------------------------------

    # ---- telemetry -------------------------------------------------------------------

    def _time_boot_ms(self) -> int:
        return int((self.clock() - self.boot_s) * 1000) & 0xFFFFFFFF

    def _sample_ms(self) -> int:
        """time_boot_ms of the plant's present state: when it was "measured".

        Like PX4's (the estimate's own timestamp) and unlike the send time: the plant
        advances in 1 ms steps, catching up in bursts, so the send time would misplace
        the state by a millisecond or more. Time skipped by a dropped backlog counts.
        """
        return round((self.plant.t_s + self._skipped_s) * 1000) & 0xFFFFFFFF

    def _telemetry(self, name: str) -> Any:
        t = self.plant.truth()
        o = self.options
        if name == "ATTITUDE":
            euler = euler_from_quat(t.quat)
            rates = t.rate_body_rad_s
            if o.noise_att_rad > 0 or o.noise_rate_rad_s > 0:
                euler = tuple(e + o.noise_att_rad * self.rng.standard_normal() for e in euler)  # type: ignore[assignment]
                rates = tuple(r + o.noise_rate_rad_s * self.rng.standard_normal() for r in rates)  # type: ignore[assignment]
            f = attitude_fields(euler, rates)
            if self.params["SIM_NAN_ATT"] != 0:
                f["roll"] = math.nan
            return MAV.MAVLink_attitude_message(
                self._sample_ms(),
                f["roll"],
                f["pitch"],
                f["yaw"],
                f["rollspeed"],
                f["pitchspeed"],
                f["yawspeed"],
            )
        if name == "LOCAL_POSITION_NED":
            pos, vel = t.pos_m, t.vel_m_s
            if o.noise_pos_m > 0:
                pos = tuple(p + o.noise_pos_m * self.rng.standard_normal() for p in pos)  # type: ignore[assignment]
                vel = tuple(v + 2 * o.noise_pos_m * self.rng.standard_normal() for v in vel)  # type: ignore[assignment]
            if self.params["SIM_POS_OFS_X"] != 0 or self.params["SIM_POS_OFS_Z"] != 0:
                ofs_x, ofs_z = self.params["SIM_POS_OFS_X"], self.params["SIM_POS_OFS_Z"]
                pos = (pos[0] + ofs_x, pos[1], pos[2] + ofs_z)
            f = position_fields(pos, vel)
            return MAV.MAVLink_local_position_ned_message(
                self._sample_ms(), f["x"], f["y"], f["z"], f["vx"], f["vy"], f["vz"]
            )
        if name == "SYS_STATUS":
            a = self.airframe
            # Both autopilots report their pre-arm verdict as a sensor bit, present and
            # enabled always, healthy while an arm in the current mode would pass.
            sensors = 0x3F | MAV.MAV_SYS_STATUS_PREARM_CHECK
            healthy = sensors if self.armed or not self.arming_failures() else 0x3F
            return MAV.MAVLink_sys_status_message(
                sensors, sensors, healthy, 100, int(a.battery_voltage_v() * 1000),
                int(a.current_a * 100), int(a.battery_remaining * 100), 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        if name == "EXTENDED_SYS_STATE":
            on_ground = not self.armed or (self.px4_rules is not None and self.px4_rules.landed)
            landed = MAV.MAV_LANDED_STATE_ON_GROUND if on_ground else MAV.MAV_LANDED_STATE_IN_AIR
            return MAV.MAVLink_extended_sys_state_message(MAV.MAV_VTOL_STATE_UNDEFINED, landed)
        if name == "SERVO_OUTPUT_RAW":
            return MAV.MAVLink_servo_output_raw_message(
                int((self.clock() - self.boot_s) * 1e6) & 0xFFFFFFFF, 0, *self.servo_out_us
            )
        if name == "HEARTBEAT":
            base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
            # ArduCopter arms its motors for a motor test, and its heartbeat says so
            if self.armed or (not self.px4 and self._testing_motor() is not None):
                base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
            if self.px4:
                status = MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY
                return MAV.MAVLink_heartbeat_message(
                    MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, base, self.mode, status, 3
                )
            if self.mode in (MODES["GUIDED"], MODES["GUIDED_NOGPS"]):
                base |= MAV.MAV_MODE_FLAG_GUIDED_ENABLED
            status = MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY
            return MAV.MAVLink_heartbeat_message(
                MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status, 3
            )
        raise KeyError(name)

    def _suppressed(self, name: str) -> bool:
        if name == "HEARTBEAT":
            return self.params["SIM_HB_OFF"] != 0
        return name in ("ATTITUDE", "LOCAL_POSITION_NED") and self.params["SIM_TELEM_OFF"] != 0

    def _send(self, link: _Link, msg: Any) -> None:
        if self.options.signing_key is not None:
            advance_timestamp(link.mav)
        mavlink1 = not self.px4 and self.params["SERIAL0_PROTOCOL"] == 1
        buf = msg.pack(link.mav, force_mavlink1=mavlink1)
        link.mav.seq = (link.mav.seq + 1) % 256
        if self.options.latency_s > 0:
            self._seq += 1
            heapq.heappush(
                self._delayed,
                (self.clock() + self.options.latency_s, self._seq, self.links.index(link), buf),
            )
        else:
            link.transport.write(buf)

    def _px4_event(self, name: str, level: int, arguments: bytes = b"") -> None:
        """A PX4 EVENT (``mavlink.px4_events``): how PX4 1.15 reports its refusals."""
        self._px4_event_seq = (self._px4_event_seq + 1) % 65536
        event = px4_events.Event(px4_events.event_id(name), self._time_boot_ms(),
                                 self._px4_event_seq, level << 4 | level,
                                 arguments.ljust(40, b"\0"))  # fmt: skip
        self._events_after_ack.append(_RawFrame(event))

    def _send_events(self) -> None:
        """PX4 answers a command with its COMMAND_ACK first and the EVENTs after it."""
        frames, self._events_after_ack = self._events_after_ack, []
        for frame in frames:
            self._broadcast(frame)

    def _broadcast(self, msg: Any) -> None:
        for link in self.links:
            self._send(link, msg)

    def service(self, now: float) -> None:
        """What the autopilot sends at ``now``: every stream that is due, events, delayed
        datagrams."""
        self._send_events()  # one raised outside a command's answer goes out now, not later
        if self.script is not None and now >= self._script_report_due_s:
            self._script_report_due_s = now + 1.0  # the script reports once a second
            self._broadcast(MAV.MAVLink_named_value_float_message(
                self._time_boot_ms(), REPORT_NAME.encode(), float(SCRIPT_VERSION)))  # fmt: skip
        for link in self.links:
            if not link.transport.connected:
                continue
            for name, interval in link.intervals_s.items():
                if interval <= 0 or self._suppressed(name):
                    continue
                due = link.next_due_s.get(name, 0.0)
                if now >= due:
                    self._send(link, self._telemetry(name))
                    # Keep the schedule on its grid; restart it after a stall.
                    link.next_due_s[name] = (
                        due + interval if now - due < interval else _next_slot(now, interval)
                    )
        while self._delayed and self._delayed[0][0] <= now:
            _, _, index, buf = heapq.heappop(self._delayed)
            self.links[index].transport.write(buf)

    # ---- intake ----------------------------------------------------------------------

    def _on_bytes(self, link: _Link, data: bytes) -> None:
        try:
            msgs = link.mav.parse_buffer(data) or []
            # A truncated frame left over from a datagram would swallow the next one.
            broken = link.transport.datagrams and link.mav.buf_len() > 0
        except Exception:  # pymavlink can raise on pathological input even when robust
            msgs, broken = [], True
        if broken:
            link.bad_packets += 1
            reset_parser(link.mav)
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN_"):
                link.bad_packets += 1
                continue
            target = getattr(msg, "target_system", None)
            if target not in (None, 0, self.options.system_id):
                continue  # routed to another system
            handler = getattr(self, f"_on_{mtype.lower()}", None)
            if handler is not None:
                handler(link, msg)

    def _ack(self, link: _Link, command: int, result: int, request: Any) -> None:
        self._send(
            link,
            MAV.MAVLink_command_ack_message(
                command, result, 0, 0, request.get_srcSystem(), request.get_srcComponent()
            ),
        )

    def _on_command_long(self, link: _Link, msg: Any) -> None:
        cmd = int(msg.command)
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(msg.param1 == 1.0, int(msg.param2) == FORCE_ARM_DISARM)
            self._ack(link, cmd, result, msg)
        elif cmd == MAV.MAV_CMD_DO_SET_MODE:
            mode = (
                px4_facts.custom_mode(int(msg.param2), int(msg.param3))
                if self.px4
                else int(msg.param2)
            )
            self._ack(link, cmd, self._set_mode(mode), msg)
        elif cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(link, cmd, self._set_interval(link, int(msg.param1), float(msg.param2)), msg)
        elif (
            cmd == MAV.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == MAV.MAVLINK_MSG_ID_RC_CHANNELS
        ):
            # GCS_MAVLINK::send_rc_channels: every channel's radio_in, overrides included.
            self._send(link, self._rc_channels())
            self._ack(link, cmd, MAV.MAV_RESULT_ACCEPTED, msg)
        elif cmd == MAV.MAV_CMD_DO_MOTOR_TEST and not self.px4:  # PX4: UNSUPPORTED (1.15)
            self._ack(link, cmd, self._ardupilot_motor_test(msg), msg)
        elif cmd == MAV.MAV_CMD_ACTUATOR_TEST and self.px4:
            self._ack(link, cmd, self._px4_actuator_test(msg), msg)
        elif cmd == MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and not self.px4 and msg.param1 == 1:
            self._ack(link, cmd, self._reboot(), msg)
        else:
            self._ack(link, cmd, MAV.MAV_RESULT_UNSUPPORTED, msg)
        self._send_events()

    def _ardupilot_motor_test(self, msg: Any) -> int:
        """ArduCopter's motor_test.cpp, throttle in percent: refused unless landed and
        disarmed; param1 is the motor's place in the frame's test order (clockwise from the
        nose), the pulse width MOT_PWM_MIN + (MAX − MIN) · percent."""
        if self.armed or not self.plant.on_ground:
            self._event("Motor Test: vehicle not landed", MAV.MAV_SEVERITY_CRITICAL)
            return int(MAV.MAV_RESULT_FAILED)
        layout = ardupilot_motor_layout(int(self.params["FRAME_TYPE"]))
        if layout is None or int(msg.param2) != MAV.MOTOR_TEST_THROTTLE_PERCENT:
            return int(MAV.MAV_RESULT_FAILED)
        rank = clockwise_rank([bearing for bearing, _ in layout])
        place = int(msg.param1)
        if place not in rank or not 0 <= msg.param3 <= 100:
            return int(MAV.MAV_RESULT_FAILED)
        lo, hi = self.params["MOT_PWM_MIN"], self.params["MOT_PWM_MAX"]
        pwm = round(lo + (hi - lo) * float(msg.param3) / 100.0)
        self.motor_test = (rank.index(place) + 1, pwm, self.clock() + float(msg.param4))
        self._event("starting motor test")
        return int(MAV.MAV_RESULT_ACCEPTED)

    def _px4_actuator_test(self, msg: Any) -> int:
        """PX4's actuator test of a motor (commander: disarmed only, at most 3 s): the value
        -1..1 onto the motor's PWM range, 0 idle."""
        function = int(msg.param5)
        if self.armed or not 1 <= function <= 4 or not -1.0 <= msg.param1 <= 1.0:
            return int(MAV.MAV_RESULT_DENIED)
        lo, hi = px4.OUTPUT_RANGE_US
        pwm = round(lo + (hi - lo) * max(0.0, float(msg.param1)))
        timeout_s = min(float(msg.param2), PX4_ACTUATOR_TEST_MAX_S)
        self.motor_test = (function, pwm, self.clock() + timeout_s)
        return int(MAV.MAV_RESULT_ACCEPTED)

    def _reboot(self) -> int:
        """ArduPilot's reboot (GCS_MAVLINK::handle_preflight_reboot), refused while armed. Of
        a reboot only what the sim models as read at boot takes effect: scripting starts
        when SCR_ENABLE is 1 (the vehicle stays where it is, its parameters are kept)."""
        if self.armed:
            return int(MAV.MAV_RESULT_FAILED)
        self._boot_scripting()
        running = ", failover script running" if self.script is not None else ""
        self._event(f"sim: rebooted{running}", statustext=False)
        return int(MAV.MAV_RESULT_ACCEPTED)

    def _boot_scripting(self) -> None:
        """ArduPilot starts scripting at boot, when SCR_ENABLE is 1; the script reads its
        companion's system id as it loads."""
        runs = not self.px4 and self.options.failover_script and self.params["SCR_ENABLE"] == 1
        self.script = FailoverScript(int(self.params["MAV_GCS_SYSID"])) if runs else None
        self.rules.script_pwm_us = None

    def _rc_channels(self) -> Any:
        count = int(self.params["SIM_RC_CHANCOUNT"]) if self.rules.has_receiver() else 0
        return MAV.MAVLink_rc_channels_message(
            self._time_boot_ms(), count, *(self.rules.radio_in(ch) for ch in range(1, 19)), 255
        )

    def _on_set_mode(self, link: _Link, msg: Any) -> None:
        self._ack(link, MAV.MAVLINK_MSG_ID_SET_MODE, self._set_mode(int(msg.custom_mode)), msg)
        self._send_events()

    def _set_mode(self, mode: int) -> int:
        if self.px4:
            return self._px4_set_mode(mode)
        if mode not in MODES.values():
            self._event(f"No such mode {mode}", MAV.MAV_SEVERITY_WARNING)  # Copter::set_mode
            return int(MAV.MAV_RESULT_FAILED)
        if mode != self.mode:
            self.mode = mode
            self.target, self.hold = None, None  # a guided mode starts from no target
            if mode == LAND_MODE:  # ArduPilot's own controllers land it
                self.hold = self._hold_here(horizontal=True, land_speed_m_s=LAND_SPEED_M_S)
            name = next(k for k, v in MODES.items() if v == mode)
            self._event(f"mode {name}", statustext=False)
        return int(MAV.MAV_RESULT_ACCEPTED)

    def _px4_set_mode(self, mode: int) -> int:
        name = px4.MODE_NAMES.get(mode)
        if name is None:  # PX4 1.15 SITL: accepted, and nothing changes
            self._event(f"mode {mode:#x} is not a mode: ignored", statustext=False)
            return int(MAV.MAV_RESULT_ACCEPTED)
        if (
            mode == px4_facts.OFFBOARD
            and self.armed  # disarmed, PX4 grants any mode (its arm checks then refuse)
            and not (self.px4_rules is not None and self.px4_rules.streaming(self.clock()))
        ):
            self._event("Switching to Offboard is currently not possible", statustext=False)
            self._px4_event("commander_modeswitch_not_avail", px4.EVENT_CRITICAL,
                            struct.pack("<IB", 0, px4.EVENT_MODE_OFFBOARD))  # fmt: skip
            return int(MAV.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode != self.mode:
            self.mode = mode
            # The modes PX4 then flies by itself (its failsafes' targets).
            self.hold = None
            if mode in (px4.POSCTL, px4.HOLD):
                self.hold = self._hold_here(horizontal=True)
            elif mode == px4.ALTCTL:
                self.hold = self._hold_here(horizontal=False)
            elif mode == px4.LAND:
                self.hold = self._hold_here(horizontal=True, land_speed_m_s=0.7)
            self._event(f"mode {name}", statustext=False)
        return int(MAV.MAV_RESULT_ACCEPTED)

    def arming_failures(self) -> list[str]:
        """Every reason ArduCopter would give now, PreArm ones first (it reports them all)."""
        if self.px4:
            return self._px4_arming_failures()
        failures = []
        if self.clock() - self.boot_s < self.options.ekf_settle_s:
            failures.append("PreArm: EKF attitude is bad")
        if self.airframe.battery_voltage_v() < self.params["BATT_ARM_VOLT"]:
            failures.append("PreArm: Battery below minimum arming voltage")
        failures += self.rules.prearm_failures()
        if failures:
            return failures
        euler = euler_from_quat(self.plant.truth().quat)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(euler[0]) * math.cos(euler[1]))))
        return self.rules.arm_failures(self.mode, tilt)

    def _px4_arming_failures(self) -> list[str]:
        failures = []
        if self.clock() - self.boot_s < self.options.ekf_settle_s:
            failures.append("Preflight Fail: ekf2 not ready")
        if self.airframe.battery_voltage_v() < self.params["BATT_ARM_VOLT"]:
            failures.append("Preflight Fail: low battery")
        assert self.px4_rules is not None
        return failures + self.px4_rules.mode_arming_failures(self.mode, self.clock())

    def _arm_disarm(self, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return int(MAV.MAV_RESULT_ACCEPTED)
            reasons = [] if force else self.arming_failures()
            if reasons and self.px4:
                # PX4 1.15 says it in one EVENT and no STATUSTEXT (tests/data/firmware).
                for reason in reasons:
                    self._event(reason, statustext=False)
                self._px4_event("commander_arm_denied_resolve_failures", px4.EVENT_CRITICAL)
                return int(MAV.MAV_RESULT_TEMPORARILY_REJECTED)
            for reason in reasons:
                self._event(reason, MAV.MAV_SEVERITY_CRITICAL)
            if reasons:
                return int(MAV.MAV_RESULT_FAILED)
            self.armed = True
            self.rules.on_armed()
            if self.px4_rules is not None:
                self.px4_rules.on_armed(self.clock())
            self._armed_s, self._spool_from_s, self._spooled = self.clock(), None, False
            self._event("Arming motors" + (" (forced)" if force else ""))
            return int(MAV.MAV_RESULT_ACCEPTED)
        if not self.armed:
            return int(MAV.MAV_RESULT_ACCEPTED)
        allowed = self.px4_rules.landed if self.px4_rules else self.rules.gcs_disarm_allowed()
        if not force and not allowed:
            self._event("MAVLink disarm refused: the land detector says flying", statustext=False)
            return int(MAV.MAV_RESULT_FAILED)
        self.disarm(Disarm(None, "MAVLINK" + (" (forced)" if force else "")))
        return int(MAV.MAV_RESULT_ACCEPTED)

    def disarm(self, why: Disarm) -> None:
        """The autopilot disarms, saying ``why.text`` first if it says anything (its
        failsafes do; a pilot's switch does not)."""
        if why.text is not None:
            self._event(why.text, MAV.MAV_SEVERITY_EMERGENCY if "Crash" in why.text else
                        MAV.MAV_SEVERITY_WARNING)  # fmt: skip
        self.armed = False
        self._event(f"disarmed by {why.method}", statustext=False)
        self._event("Disarming motors")  # what ArduPilot's SITL sends on every disarm

    def disarm_now(self) -> None:
        """Fault injection: the autopilot disarms on its own, unexplained (like a pilot's
        disarm switch or another ground station: no STATUSTEXT on real hardware)."""
        self.disarm(Disarm(None, "SIM_DISARM"))

    def _set_interval(self, link: _Link, msg_id: int, interval_us: float) -> int:
        name = {getattr(MAV, f"MAVLINK_MSG_ID_{n}"): n for n in [*STREAMABLE, "HEARTBEAT"]}.get(
            msg_id
        )
        if name is None:
            return int(MAV.MAV_RESULT_UNSUPPORTED)
        if self.px4 and name == "HEARTBEAT":
            return int(MAV.MAV_RESULT_FAILED)  # PX4 1.15 SITL: its heartbeat stays at 1 Hz
        if interval_us == 0:
            link.intervals_s[name] = 1.0 / DEFAULT_STREAMS_HZ.get(name, 1.0)
        elif interval_us < 0:
            link.intervals_s[name] = 0.0
        elif 1e6 / interval_us > MAX_STREAM_HZ * 1.001:
            return int(MAV.MAV_RESULT_DENIED)
        else:
            link.intervals_s[name] = interval_us / 1e6
        if self.px4 and name in px4.PUBLISH_HZ:
            link.intervals_s[name] = max(link.intervals_s[name], 1.0 / px4.PUBLISH_HZ[name])
        interval = link.intervals_s[name]
        link.next_due_s[name] = _next_slot(self.clock(), interval) if interval > 0 else 0.0
        return int(MAV.MAV_RESULT_ACCEPTED)

    def _on_rc_channels_override(self, link: _Link, msg: Any) -> None:
        if self.px4:
            return  # not modelled for PX4 (it takes overrides as manual control input only)
        now = self.clock()
        if self.script is not None:  # scripting sees every message (GCS_MAVLINK::packetReceived)
            rc9_12 = tuple(int(getattr(msg, f"chan{ch}_raw")) for ch in range(9, 13))
            self.script.command(msg.get_srcSystem(), msg.get_srcComponent(), now, rc9_12)
        if msg.get_srcSystem() != int(self.params["MAV_GCS_SYSID"]):
            return  # ArduPilot ignores overrides from anyone but its GCS, silently
        if self.params["RC_OVERRIDE_TIME"] == 0:
            return  # overrides disabled
        if int(self.params["RC_OPTIONS"]) & RC_OPTION_IGNORE_OVERRIDES:
            return  # RC_Channels::gcs_overrides_enabled: not even recorded
        for ch in range(1, 19):
            value = int(getattr(msg, f"chan{ch}_raw"))
            if value == RC_OVERRIDE_UNCHANGED or (ch > 8 and value == 0):
                continue  # leave this channel alone
            if (ch <= 8 and value == 0) or (ch > 8 and value == RC_OVERRIDE_RELEASE_HIGH):
                self.rules.overrides.pop(ch, None)  # release to the receiver
                continue
            self.rules.overrides[ch] = (value, now)
            self.rules.had_override = True

    def _on_timesync(self, link: _Link, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send(link, MAV.MAVLink_timesync_message(round(self.clock() * 1e9), msg.ts1))

    def _param_type(self, name: str) -> int:
        if self.px4 and name in px4.INT32_PARAMS:
            return int(MAV.MAV_PARAM_TYPE_INT32)
        return int(MAV.MAV_PARAM_TYPE_REAL32)  # ArduPilot's are cast to float; so are ours

    def _param_value(self, link: _Link, name: str) -> None:
        names = list(self.params)
        ptype = self._param_type(name)
        value = encode_param(self.params[name], ptype, bytewise=self.px4)
        self._send(
            link,
            MAV.MAVLink_param_value_message(
                name.encode(), value, ptype, len(names), names.index(name)
            ),
        )

    def _on_param_request_list(self, link: _Link, msg: Any) -> None:
        for name in self.params:
            self._param_value(link, name)

    def _on_param_request_read(self, link: _Link, msg: Any) -> None:
        names = list(self.params)
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else str(msg.param_id)
        if msg.param_index >= 0 and msg.param_index < len(names):
            pid = names[msg.param_index]
        if pid in self.params:
            self._param_value(link, pid)

    def _on_param_set(self, link: _Link, msg: Any) -> None:
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else str(msg.param_id)
        if pid not in self.params:
            return  # ArduPilot and PX4 answer nothing for an unknown parameter
        ptype = self._param_type(pid)
        if self.px4 and int(msg.param_type) != ptype:
            return  # PX4 ignores a PARAM_SET of another type than the parameter's
        value = decode_param(msg.param_value, ptype, bytewise=self.px4)
        if not math.isfinite(value):
            return
        self.params[pid] = value
        if pid.startswith("SIM_WIND"):
            self._apply_wind()
        if pid == "SIM_DISARM" and value != 0:
            self.params[pid] = 0.0
            self.disarm_now()
        self._event(f"param {pid} = {value:g}", statustext=False)
        # ArduPilot announces an accepted set on every link (GCS::send_parameter_value), so
        # a companion on another port sees a station's change.
        for each in self.links:
            self._param_value(each, pid)


def _next_slot(now_s: float, interval_s: float) -> float:
    """The next multiple of ``interval_s`` on the sim's clock: streams of one rate go out
    together, as ArduPilot sends each due message in the same slot of its 400 Hz loop (on
    ArduCopter SITL, ATTITUDE and LOCAL_POSITION_NED asked at one rate carry the same
    time_boot_ms), not each on a phase of its own set by when it was asked for."""
    return (math.floor(now_s / interval_s) + 1) * interval_s


GC_REPORT_S = 0.02  # a garbage collection this long in the sim is logged (a stream gap)
# Collections run between physics steps with at least this left before the next: at the
# interpreter's own moments (every 700 allocations) one delayed 1 % of the 250 Hz sends by
# 0.5 ms or more, and an autopilot's stream is steadier than that.
GC_SLACK_S = 0.0005


def _watch_gc() -> None:
    """Everything allocated at start lives as long as the sim: out of every collection's
    scan (gc.freeze), as the daemon does; the rest is collected in the slack of ``run``. A
    collection that still takes GC_REPORT_S or more is logged, since it stops every stream
    for that long (the daemon's telemetry timeout is 0.1 s: a full-suite flight saw a 0.12 s
    gap on the sim's side)."""
    gc.collect()
    gc.freeze()
    gc.disable()  # collected in the slack between physics steps (SimulatedAutopilot.run)
    started: list[float] = []

    def callback(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            started[:] = [time.monotonic()]
        elif started and (took := time.monotonic() - started[0]) >= GC_REPORT_S:
            log.warning("sim: garbage collection (generation %d) took %.0f ms",
                        info["generation"], took * 1e3)  # fmt: skip

    gc.callbacks.append(callback)


async def run_peer(config: Config, options: PeerOptions, duration_s: float | None = None) -> None:
    peer = SimulatedAutopilot(config, options)
    await peer.start()
    _watch_gc()
    try:
        await peer.run(duration_s)
    finally:
        with contextlib.suppress(Exception):
            peer.close()
