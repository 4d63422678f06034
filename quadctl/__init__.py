"""quadctl: MAVLink offboard flight control with the NDO + backstepping + sliding-mode law."""

__version__ = "0.8.0"
