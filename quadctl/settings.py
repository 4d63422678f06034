"""quadctl's settings: everything one YAML file holds (``Config``) and the daemon's own
parts of it (the link, the failsafes, the flight's limits, the live view); frozen,
validated by ``quadctl.config``, units in names. The vehicle's and the controller's
parameters are core's (``quadctl.core.params``): the law needs nothing of the daemon.

Imports ``quadctl.core`` only: every part of the tree may read its settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from quadctl.core.params import Gains, LoopParams, SimParams, VehicleParams
from quadctl.core.vec import Vec3


class FailsafeAction(StrEnum):
    """What a failsafe does, weakest first: a stronger one overrides a weaker, never the
    other way (daemon.flight.Flight.failsafe)."""

    HOLD = "hold"  # hover where the vehicle is
    LAND = "land"  # quadctl's own landing
    # quadctl goes silent and the autopilot's failover lands the vehicle (the shipped
    # script on ArduPilot, COM_OBL_RC_ACT on PX4), flying on the autopilot's own sensors
    HANDOVER = "handover"
    CUT = "cut"  # the motors to their minimum and the autopilot disarmed


FAILSAFE_ACTIONS = tuple(a.value for a in FailsafeAction)  # what a config may name
# Keys of configs before the autopilots' failover (kept in old flight logs): read, no effect.
# The autopilot owns the motors in every profile now: its disarm stops them, and a mode
# change is its own flight (State.AUTOPILOT).
RETIRED_FAILSAFE_KEYS = (
    "on_autopilot_mode_change",
    "on_autopilot_disarm",
    "on_autopilot_failsafe_disarm",
)
AUDIT_MODES = ("refuse", "warn")


@dataclass(frozen=True)
class LinkParams:
    url: str  # MAVLink connection string (udpin:/udpout:/tcp:/serial:)
    profile: str  # ardupilot-passthrough | ardupilot-guided | px4-offboard | none
    system_id: int  # ours; ArduPilot takes overrides only from MAV_GCS_SYSID (default 255)
    component_id: int  # MAV_COMP_ID_ONBOARD_COMPUTER = 191
    telemetry_rate_hz: float  # ATTITUDE and LOCAL_POSITION_NED request rate
    heartbeat_rate_hz: float  # autopilot HEARTBEAT request rate (its default is 1 Hz)
    signing_key_file: str | None  # 32-byte key, mode 600; None = no signing


@dataclass(frozen=True)
class FailsafeParams:
    telemetry_timeout_s: float  # newest ATTITUDE or LOCAL_POSITION_NED older than this
    telemetry_min_rate_hz: float  # either stream slower than this (over the last second)
    heartbeat_timeout_s: float  # autopilot heartbeat older than this
    tilt_max_rad: float  # measured tilt beyond this
    land_timeout_s: float  # a landing that has not touched down by then cuts the motors
    on_telemetry_loss: FailsafeAction  # each: hold | land | handover | cut
    on_heartbeat_loss: FailsafeAction
    on_geofence: FailsafeAction
    # Beyond the fence by more than this (m) on any axis: cut, whatever on_geofence did
    # (a hard fence for a site where a fly-away is worse than a drop); None = never.
    fence_cut_margin_m: float | None
    on_tilt: FailsafeAction
    on_stop_request: FailsafeAction
    # The control loop's own health over the last second (daemon.loop.LoopHealth):
    loop_min_rate_fraction: float  # starved below this fraction of loop.rate_hz; 0 = off
    on_loop_starved: FailsafeAction  # hold | land | handover | cut


@dataclass(frozen=True)
class FlightParams:
    idle_pwm_us: float  # armed, on the ground, not flying: props turn slowly as a warning
    takeoff_alt_m: float  # default take-off height above the start point
    climb_speed_m_s: float
    descent_speed_m_s: float
    max_speed_m_s: float  # uploads faster than this are refused
    fence_min_m: Vec3  # geofence box, local z-up frame
    fence_max_m: Vec3


@dataclass(frozen=True)
class LiveParams:
    """The live view (quadctl.live): the flight log's channels served to Foxglove as they
    are made, from a process of its own."""

    enabled: bool
    host: str  # 127.0.0.1: this computer only; the field network's address to watch from it
    port: int  # Foxglove's default is 8765
    tick_rate_hz: float  # ticks served a second (at most the loop's rate); /tf at 50 Hz


LIVE_OFF = LiveParams(enabled=False, host="127.0.0.1", port=8765, tick_rate_hz=50.0)


@dataclass(frozen=True)
class DaemonParams:
    link: LinkParams
    failsafe: FailsafeParams
    flight: FlightParams
    socket_path: str  # control socket (Unix domain)
    socket_group: str | None  # group allowed on the socket besides the service user
    log_dir: str  # one MCAP per flight
    log_required: bool  # refuse to arm when the log cannot be written
    audit: str  # the autopilot's setup against the profile: refuse (arming) | warn
    live: LiveParams = LIVE_OFF  # a config without a ``live`` section: off


@dataclass(frozen=True)
class Config:
    """Everything one YAML file holds."""

    vehicle: VehicleParams
    gains: Gains
    loop: LoopParams
    sim: SimParams
    daemon: DaemonParams
    source: str  # the file it came from, for messages and logs
    # Per attitude-target profile, the gains with its ``attitude_target_gains`` over them:
    # the position subsystem's, tuned to that autopilot's attitude loop (slower than the SMC).
    attitude_target_gains: dict[str, Gains] = field(default_factory=dict)
    # The YAML that defines it whole: the file's text, or for a file with a ``base``, the
    # merged mapping (what a flight log attaches, so `replay --rerun` needs no other file).
    document: str = ""

    def gains_for(self, profile: str) -> Gains:
        """The gains ``profile`` flies with (``gains`` unless overridden for it)."""
        return self.attitude_target_gains.get(profile, self.gains)
