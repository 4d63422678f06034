"""The output stage: the one place that decides what may reach the motors, and the
profile that turns it into MAVLink.

Motor safety: nothing above the minimum unless the autopilot reports armed and the flight
is in an armed state; nothing above idle unless a controller is flying; a kill and every
stop send the minimum on every motor and keep sending it until the autopilot is disarmed
(never a release to the RC receiver). One exception, configured: when ArduPilot disarms
itself in the air on a failsafe that it names (it believed the vehicle landed), the
passthrough outputs still obey us, and the flight lands before it stops
(``on_autopilot_failsafe_disarm``).
"""

from __future__ import annotations

from quadctl.autopilot.profiles import (
    ArduPilotPassthrough,
    NoOutput,
    OutputProfile,
    ardupilot_guided,
    px4_offboard,
)
from quadctl.core.allocation import PwmMap
from quadctl.core.params import ATTITUDE_TARGET_PROFILES, Config
from quadctl.core.types import ControlOutput
from quadctl.daemon.flight import ARMED_STATES, Flight, Motors, State
from quadctl.mavlink.link import MavlinkLink


def profile_for(config: Config, dry_run: bool) -> OutputProfile:
    d, v = config.daemon, config.vehicle
    if dry_run or d.link.profile == "none":
        return NoOutput(system_id=d.link.system_id)
    if d.link.profile == "ardupilot-guided":
        return ardupilot_guided(v.pwm_min_us, v.pwm_max_us, PwmMap(v.pwm), d.link.system_id)
    if d.link.profile == "px4-offboard":
        return px4_offboard(v.pwm_min_us, v.pwm_max_us, PwmMap(v.pwm), d.link.system_id)
    return ArduPilotPassthrough(
        tuple(m.output_channel for m in v.motors), v.pwm_min_us, v.pwm_max_us, d.link.system_id
    )


def gate(config: Config, flight: Flight, pwm_us: Motors, autopilot_armed: bool) -> Motors:
    """What may reach the motors of what the flight commands (µs, motor order)."""
    if (
        flight.kill_requested
        or not (autopilot_armed or flight.landing_after_autopilot_disarm)
        or not flight.armed_confirmed
        or flight.state not in ARMED_STATES
    ):
        return flight.pwm_min
    lo, hi = config.vehicle.pwm_min_us, config.vehicle.pwm_max_us
    if flight.state == State.ARMED:
        hi = config.daemon.flight.idle_pwm_us
    return tuple(min(max(p, lo), hi) for p in pwm_us)


class OutputStage:
    """Sends the gated pulse widths to the autopilot through the profile."""

    def __init__(self, link: MavlinkLink, profile: OutputProfile) -> None:
        self.link = link
        self.profile = profile
        # An attitude target reaches no motor by itself (the autopilot flies it, in its own
        # mode only), and PX4 enters OFFBOARD only with the stream already running: those
        # profiles stream from the connection on. Passthrough waits for the receiver read.
        self.streams_always = profile.name in ATTITUDE_TARGET_PROFILES
        # The receiver on our motor channels, read once per connection before our first
        # override masks it: what the outputs fall back to when our overrides expire.
        self.receiver_read = False
        self.receiver_rc_us: dict[int, int] | None = None

    def send(
        self,
        pwm_us: Motors,
        state: State,
        out: ControlOutput | None = None,
        yaw_rad: float = 0.0,
    ) -> None:
        """``out``: the controller's output this tick (None: it did not fly it);
        ``yaw_rad``: the vehicle's yaw, for a level attitude target."""
        if self.link.target_system is None:
            return
        if not self.receiver_read and state not in ARMED_STATES and not self.streams_always:
            # Until the receiver's RC 9..12 are read (a round trip after connecting): the
            # outputs follow the receiver meanwhile, as they did before the daemon started.
            return
        for msg in self.profile.motor_messages(
            pwm_us, self.link.target_system, self.link.target_component, out, yaw_rad
        ):
            self.link.send(msg)
