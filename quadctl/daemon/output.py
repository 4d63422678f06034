"""The output stage: the one place that decides what may reach the motors, and the
profile that turns it into MAVLink.

Motor safety: nothing above the minimum unless the autopilot reports armed and the flight
is in an armed state; nothing above idle unless a controller is flying; a kill and every
stop send the minimum on every motor and keep sending it until the autopilot is disarmed
(never a release to the RC receiver). Nothing at all while the autopilot flies the vehicle
itself (``State.AUTOPILOT``: its failover, its failsafe or a pilot's mode) or is armed
without this daemon having armed it (a daemon restarted in flight): a command of ours could
then only fight it, or fly a vehicle whose mode someone switched back.
"""

from __future__ import annotations

from quadctl.autopilot.profiles import OutputProfile
from quadctl.core.types import ControlOutput
from quadctl.daemon.flight import ARMED_STATES, FLOWN_STATES, Flight, PulseWidths, State
from quadctl.mavlink.link import MavlinkLink
from quadctl.settings import Config


def gate(config: Config, flight: Flight, pwm_us: PulseWidths, autopilot_armed: bool) -> PulseWidths:
    """What may reach the motors of what the flight commands (µs, motor order)."""
    if (
        flight.kill_requested
        or not autopilot_armed
        or not flight.armed_confirmed
        or flight.state not in FLOWN_STATES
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
        # PX4 enters OFFBOARD only with the setpoint stream already running: the attitude
        # targets stream from the connection on, while the autopilot is disarmed. Pulse
        # widths go out only once this daemon armed the vehicle.
        self.streams_disarmed = profile.facts.attitude_targets

    def send(
        self,
        pwm_us: PulseWidths,
        state: State,
        out: ControlOutput | None = None,
        yaw_rad: float = 0.0,
        autopilot_armed: bool = False,
    ) -> None:
        """``out``: the controller's output this tick (None: it did not fly it);
        ``yaw_rad``: the vehicle's yaw, for a level attitude target; ``autopilot_armed``:
        what its latest heartbeat says."""
        if self.link.target_system is None or state == State.AUTOPILOT:
            return
        if state not in ARMED_STATES and (autopilot_armed or not self.streams_disarmed):
            return
        # One write for the tick's messages (passthrough: pulse widths and attitude target):
        # a daemon frozen between them would send the second one after waking, stale.
        self.link.send_all(
            self.profile.motor_messages(
                pwm_us, self.link.target_system, self.link.target_component, out, yaw_rad
            )
        )
