"""The gate (``daemon.output.gate``), rule by rule: what may reach the motors of what the
flight commands. Every way to be "not flying under our control" gives the motors' minimum,
armed on the ground gives at most idle, and flying clamps to the vehicle's range.
``scripts/mutation_check.py`` found that no test saw the first two rules break."""

from __future__ import annotations

from typing import Any

import pytest

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import ndo_controller
from quadctl.core.types import VehicleState
from quadctl.daemon.decide import decide
from quadctl.daemon.flight import Flight, State
from quadctl.daemon.output import gate
from quadctl.daemon.supervisor import Observation, Supervisor
from quadctl.trajectory_file import Limits
from tests.conftest import DEFAULT_CONFIG

CONFIG = load_config(DEFAULT_CONFIG)
V = CONFIG.vehicle
MIN, MAX, IDLE = V.pwm_min_us, V.pwm_max_us, CONFIG.daemon.flight.idle_pwm_us
CLIMB = (1700.0, 1650.0, 1720.0, 1680.0)  # a controller's command in flight


def _flight(state: State, armed_confirmed: bool = True, kill_requested: bool = False) -> Flight:
    """A flight in ``state``, armed by request and confirmed unless told not, killed if
    told so (through the flight's own intents, then put in ``state``)."""
    mixer = Mixer(V)
    flight = Flight(CONFIG, ndo_controller(V, CONFIG.gains, mixer), mixer, t0_s=0.0,
                    emit=lambda kind, **f: f, on_disarm=lambda force: None)  # fmt: skip
    if armed_confirmed:
        flight.confirm_armed(mode=20, at_s=0.0)
    if kill_requested:
        flight.request_kill(0.0)
    flight.state = state  # the state under test, whatever the intents moved it to
    return flight


def test_flying_under_control_passes_the_command() -> None:
    assert gate(CONFIG, _flight(State.TRACKING), CLIMB, autopilot_armed=True) == CLIMB


@pytest.mark.parametrize(
    ("why", "state", "flags", "autopilot_armed"),
    [
        ("the arm not confirmed by the autopilot's heartbeat", State.TRACKING,
         {"armed_confirmed": False}, True),
        ("a kill requested", State.TRACKING, {"kill_requested": True}, True),
        ("the autopilot disarmed", State.TRACKING, {}, False),
        ("not in an armed state", State.READY, {}, True),
        ("disarmed", State.DISARMED, {}, True),
        ("the autopilot flies the vehicle itself", State.AUTOPILOT, {}, True),
    ],
)  # fmt: skip
def test_every_way_out_of_control_sends_the_motor_minimum(
    why: str, state: State, flags: dict[str, Any], autopilot_armed: bool
) -> None:
    flight = _flight(state, **flags)
    assert gate(CONFIG, flight, CLIMB, autopilot_armed) == (MIN,) * 4, why


def test_armed_on_the_ground_is_capped_at_idle() -> None:
    assert gate(CONFIG, _flight(State.ARMED), CLIMB, autopilot_armed=True) == (IDLE,) * 4
    below = (MIN + 10.0,) * 4
    assert gate(CONFIG, _flight(State.ARMED), below, autopilot_armed=True) == below


def test_in_flight_the_command_is_clamped_to_the_vehicles_range() -> None:
    wild = (MAX + 300.0, MIN - 300.0, MAX, MIN)
    assert gate(CONFIG, _flight(State.HOLD), wild, autopilot_armed=True) == (MAX, MIN, MAX, MIN)


def test_the_gate_has_the_last_word_in_a_tick() -> None:
    """``decide`` (a tick's order): whatever the flight commands, what is sent is what the
    gate allows. The flight here is made to command a climb while the vehicle is not armed
    by us (a flight bug the gate is there to contain)."""
    flight = _flight(State.TAKEOFF, armed_confirmed=False)
    flight.command = lambda *args: (CLIMB, None, None)  # type: ignore[method-assign]
    level = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    obs = Observation(now_s=10.0, state=level, fresh=True, why_not_fresh="",
                      heartbeat_age_s=0.1, autopilot_armed=True, autopilot_mode=0,
                      statustexts=[])  # fmt: skip
    supervisor = Supervisor(CONFIG, Limits.of(CONFIG))
    decision = decide(CONFIG, flight, supervisor, obs, 1.0 / CONFIG.loop.rate_hz, None)
    assert decision.pwm_cmd_us == CLIMB and decision.pwm_us == (MIN,) * 4
