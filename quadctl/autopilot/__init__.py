"""What quadctl knows of the autopilots: the output profiles (what each sends to put pulse
widths or an attitude target on the motors), the set-up rules each profile needs of
ArduPilot's or PX4's parameters (``audit``), reading them over a link (``preflight``), and
parameter files (``parm``: MAVProxy's ``.parm``, QGroundControl's ``.params``).

Imports ``quadctl.core``, ``quadctl.settings``, ``quadctl.mavlink`` and ``quadctl.autopilot``
only: the daemon, the CLI and the simulators use it, it uses none of them.
"""
