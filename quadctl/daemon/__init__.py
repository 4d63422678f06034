"""The flight daemon, the flight path's process: the fixed-rate loop, the supervisor's
failsafe rules, the flight's states and phases, the output stage, the control socket's
commands, the autopilot audit, the flight log's lifecycle, systemd's notify protocol and
real-time scheduling; one module per part (docs/pages/layout.md says which owns what).

Imports ``quadctl.core``, ``quadctl.settings``, ``quadctl.mavlink``, ``quadctl.autopilot`` and
the shared top-level modules (``config``, ``recorder``, ``control_socket``,
``trajectory_file``); only the CLI imports it (tests/test_architecture.py).
"""

from quadctl.daemon.daemon import (
    ControlLoopFailed,
    FlightDaemon,
    LinkSetupError,
)
from quadctl.daemon.flight import State
from quadctl.daemon.loop import PausedTime

__all__ = [
    "ControlLoopFailed",
    "FlightDaemon",
    "LinkSetupError",
    "PausedTime",
    "State",
]
