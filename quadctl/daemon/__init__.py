"""The flight daemon, in its parts (the README's layout section says which owns what)."""

from quadctl.daemon.daemon import FlightDaemon, LinkSetupError, trajectory_limits
from quadctl.daemon.flight import State
from quadctl.daemon.loop import PausedTime

__all__ = ["FlightDaemon", "LinkSetupError", "PausedTime", "State", "trajectory_limits"]
