"""One tick's decisions, in the one order that makes them safe.

The flight takes the observation, the failsafe rules judge it (and may change the flight's
state), the flight makes its command for the state it is now in, and the gate decides what
of that command may reach the motors. The daemon's tick runs this between reading the
link and sending; the virtual-time harness (``tests/virtual.py``) runs the same function
against its plant, so a step dropped or moved here fails the failsafe tests in virtual time
too (``scripts/mutation_check.py`` plants exactly that).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from quadctl.core.types import ControlOutput, Reference, SampleTimes
from quadctl.daemon.flight import Flight, PulseWidths
from quadctl.daemon.output import gate
from quadctl.daemon.supervisor import Observation, Supervisor
from quadctl.settings import Config


@dataclass(frozen=True)
class Decision:
    pwm_cmd_us: PulseWidths  # what the flight commanded
    pwm_us: PulseWidths  # what the gate lets through: what is sent
    out: ControlOutput | None  # the controller's output (None: not controlled)
    ref: Reference | None


def _no_lap(stage: str) -> None:
    pass


def decide(
    config: Config,
    flight: Flight,
    supervisor: Supervisor,
    obs: Observation,
    dt_s: float,
    times: SampleTimes | None,
    lap: Callable[[str], None] = _no_lap,
) -> Decision:
    """``lap(stage)`` after each stage (the daemon's stage clock). Values flow one way: the
    observation in, the decision out; nothing here calls back into the daemon."""
    flight.observe(obs.state, obs.fresh)
    lap("observe")
    supervisor.step(obs, flight)
    lap("supervise")
    pwm_cmd, out, ref = flight.command(obs.now_s, obs.state, obs.fresh, dt_s, times)
    lap("flight")
    return Decision(pwm_cmd, gate(config, flight, pwm_cmd, obs.autopilot_armed), out, ref)
