"""The simulators: the plant (quaternion rigid body, motors, disturbances), the in-process
scenarios and their link timing (``scenario``), the simulated autopilot over real MAVLink
(``peer``, with ArduCopter's and PX4's rules in ``ardupilot`` and ``px4``, what the two
share in ``autopilot_rules``, and their inner loops in ``inner_loop``; free listening ports
in ``ports``), and the real firmware's harness (``sitl``: ArduCopter SITL and PX4 SIH in a
private network namespace).

Imports ``quadctl.core``, ``quadctl.settings``, ``quadctl.mavlink``, ``quadctl.autopilot`` and
``quadctl.sim``; never the daemon (what it simulates is the daemon's counterpart, not the
daemon).
"""
