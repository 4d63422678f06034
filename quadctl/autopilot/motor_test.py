"""Commissioning with the props off: each motor in turn, spun low and briefly by the
autopilot's own motor test (MAV_CMD_DO_MOTOR_TEST), with where it should be on the frame
and which way it should turn.

ArduPilot spins a motor by MAV_CMD_DO_MOTOR_TEST (ArduCopter's motor_test.cpp: disarmed,
landed, safety off; it arms its motors for the test, and its heartbeat shows armed
meanwhile). PX4 answers that command UNSUPPORTED (1.15 SIH) and spins one by
MAV_CMD_ACTUATOR_TEST instead (disarmed; at most a few seconds).

The ESCs are the autopilot's motor outputs on every profile (ArduPilot's Motor1..4, PX4's
Motor 1..4), so its motor test drives the same outputs, at the same rate, that flight does;
a motor that spins in the wrong place or the wrong way is a wiring (or frame) fault that
would flip the vehicle at take-off. The positions are the autopilot's own frame (ArduPilot
FRAME_TYPE, PX4 CA_ROTORn_*): what its mixer, and the failover's landing, fly. With
passthrough, quadctl's own mixer drives RC 8 + k onto Motor k: each line also names the
quadctl motor on that output and where the config puts it, and says when the two differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as MAV

from quadctl.autopilot.ardupilot_facts import QUAD_MOTORS
from quadctl.autopilot.audit import (
    ardupilot_motor_layout,
    motor_bearing_deg,
    motor_is_at,
)
from quadctl.autopilot.failover import SCRIPT_FIRST_CHANNEL
from quadctl.autopilot.profiles import facts
from quadctl.autopilot.px4_facts import ACTUATOR_TEST_MAX_S
from quadctl.settings import Config

MAX_THROTTLE_PCT = 20.0  # a props-off check needs the motor to turn, nothing more
MAX_SPIN_S = ACTUATOR_TEST_MAX_S  # PX4's cap, the shorter of the two
# PX4's motor geometry parameters of rotor i (0-based: Motor i + 1), FRD body frame (m)
# and the moment coefficient, positive for a counter-clockwise rotor (control_allocator).
PX4_ROTOR_PARAMS = tuple(
    f"CA_ROTOR{i}_{field}" for i in range(QUAD_MOTORS) for field in ("PX", "PY", "KM")
)


@dataclass(frozen=True)
class MotorCheck:
    motor: int  # the autopilot's Motor m, 1-based
    test_instance: int  # ArduPilot: MAV_CMD_DO_MOTOR_TEST's param1 for it (its test order)
    where: str  # on the frame, seen from above, nose forward: "front-right"
    spin: int  # +1 counter-clockwise seen from above
    quadctl: str = ""  # passthrough: quadctl's motor on this output, and any disagreement

    def line(self) -> str:
        turn = "counter-clockwise" if self.spin > 0 else "clockwise"
        extra = f"; {self.quadctl}" if self.quadctl else ""
        return f"Motor {self.motor}: the {self.where} motor, turning {turn} seen from above{extra}"


def where_on_frame(bearing_deg: float) -> str:
    """A bearing from the nose (deg, positive to the right) as a pilot names the place."""
    names = ("front", "front-right", "right", "back-right", "back", "back-left", "left",
             "front-left")  # fmt: skip
    return names[round((bearing_deg % 360.0) / 45.0) % 8]


def clockwise_rank(bearings_deg: list[float]) -> list[int]:
    """Each motor's place (1-based) going clockwise from the nose: ArduPilot's motor-test
    order (AP_MotorsMatrix's testing order for the quad frames), what param1 names."""
    order = sorted(range(len(bearings_deg)), key=lambda i: bearings_deg[i] % 360.0)
    rank = [0] * len(bearings_deg)
    for place, i in enumerate(order, 1):
        rank[i] = place
    return rank


def ardupilot_plan(config: Config, frame_type: float | None) -> list[MotorCheck]:
    """Motor1..4 of ArduPilot's quad FRAME_TYPE, each with the test instance that spins it.
    Raises ValueError for a frame type whose layout quadctl does not know."""
    layout = ardupilot_motor_layout(int(frame_type)) if frame_type is not None else None
    if layout is None:
        raise ValueError(
            f"FRAME_TYPE {frame_type}: quadctl knows the motor test order of '+' (0) and "
            "X (1) only; use the ground station's motor test"
        )
    rank = clockwise_rank([bearing for bearing, _ in layout])
    passthrough = facts(config.daemon.link.profile).motors_on_overrides
    checks = []
    for m, (bearing, spin) in enumerate(layout, 1):
        note = _quadctl_motor(config, m, bearing, spin) if passthrough else ""
        checks.append(MotorCheck(m, rank[m - 1], where_on_frame(bearing), spin, note))
    return checks


def _quadctl_motor(config: Config, motor: int, bearing_deg: float, spin: int) -> str:
    channel = SCRIPT_FIRST_CHANNEL - 1 + motor
    for k, spec in enumerate(config.vehicle.motors, 1):
        if spec.output_channel != channel:
            continue
        if not motor_is_at(spec, bearing_deg, spin):
            turn = "counter-clockwise" if spec.spin > 0 else "clockwise"
            where = where_on_frame(motor_bearing_deg(spec))
            return (
                f"quadctl's motor {k} (RC {channel}) is {where} turning {turn} "
                "in the config: NOT this motor; fix vehicle.frame / output_channels or "
                "FRAME_TYPE before flying"
            )
        return f"quadctl's motor {k} (RC {channel})"
    return f"no quadctl motor on RC {channel}: fix vehicle.output_channels before flying"


def px4_plan(params: dict[str, float | None]) -> list[MotorCheck]:
    """PX4's Motor 1..4 from its CA_ROTORn geometry. PX4 numbers the motor test by motor.
    Raises ValueError when the geometry did not read."""
    checks = []
    for i in range(QUAD_MOTORS):
        px, py, km = (params.get(f"CA_ROTOR{i}_{f}") for f in ("PX", "PY", "KM"))
        if px is None or py is None or km is None:
            raise ValueError(f"PX4 did not answer CA_ROTOR{i}_PX/PY/KM: its motor geometry")
        bearing = math.degrees(math.atan2(py, px))  # FRD: y is right
        checks.append(MotorCheck(i + 1, i + 1, where_on_frame(bearing), 1 if km > 0 else -1))
    return checks


def plan_params(autopilot: str) -> list[str]:
    """The parameters ``plan`` needs of this autopilot: PX4's rotor geometry, ArduPilot's
    frame type."""
    return list(PX4_ROTOR_PARAMS) if autopilot == "px4" else ["FRAME_TYPE"]


def plan(autopilot: str, config: Config, params: dict[str, float | None]) -> list[MotorCheck]:
    """The autopilot's motors in test order, from ``plan_params``' values. Raises
    ValueError (the geometry did not read, a frame whose layout quadctl does not know)."""
    if autopilot == "px4":
        return px4_plan(params)
    return ardupilot_plan(config, params.get("FRAME_TYPE"))


def command(
    autopilot: str, check: MotorCheck, throttle_pct: float, seconds: float
) -> tuple[int, tuple[float, ...]]:
    """The COMMAND_LONG (command, params 1..7) that spins ``check``'s motor."""
    if autopilot == "px4":  # value -1..1 (0: idle), timeout, -, -, output function
        function = MAV.ACTUATOR_OUTPUT_FUNCTION_MOTOR1 + check.motor - 1
        return MAV.MAV_CMD_ACTUATOR_TEST, (throttle_pct / 100.0, seconds, 0.0, 0.0,
                                           float(function), 0.0, 0.0)  # fmt: skip
    # instance, throttle type, throttle, timeout, motor count, test order
    return MAV.MAV_CMD_DO_MOTOR_TEST, (
        float(check.test_instance), float(MAV.MOTOR_TEST_THROTTLE_PERCENT), throttle_pct,
        seconds, 1.0, float(MAV.MOTOR_TEST_ORDER_DEFAULT), 0.0,
    )  # fmt: skip


def stop_command(autopilot: str, check: MotorCheck) -> tuple[int, tuple[float, ...]]:
    """The COMMAND_LONG that ends ``check``'s test at once (a kill): the same test at 0 for
    0 s (ArduCopter stops the test at its next output; PX4 restores the output)."""
    return command(autopilot, check, 0.0, 0.0)
