"""The flight path's link to the autopilot: transports (UDP, TCP, serial), the link (parse,
check, stamp each sample on our clock, streams, commands, heartbeats), the codec (the only
code that knows NED and FRD), the lean telemetry decoder, signing, parameter reads and
PX4's event texts.

Owns MAVLink as bytes and messages, not what an autopilot means by them (that is
``quadctl.autopilot``). Imports ``quadctl.core``, ``quadctl.settings`` and ``quadctl.mavlink``
only.
"""
