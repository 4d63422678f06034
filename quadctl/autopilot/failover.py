"""What quadctl knows of the autopilot's failover: what lands the vehicle when quadctl
itself goes silent (killed, frozen, its link cut).

ArduPilot (both profiles): the shipped Lua script ``config/ardupilot/scripts/
quadctl_failover.lua``. It reports itself once a second on every link as
NAMED_VALUE_FLOAT ``REPORT_NAME`` = its version; the audit refuses to arm unless a report
of ``SCRIPT_VERSION`` came within ``REPORT_FRESH_S``. PX4: COM_OF_LOSS_T and
COM_OBL_RC_ACT (Land), its parameters.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SCRIPT_VERSION = 1  # the script's VERSION (tests hold the two equal)
REPORT_NAME = "QCFO_VER"  # its NAMED_VALUE_FLOAT
REPORT_FRESH_S = 3.0  # it reports at 1 Hz: three in a row lost is no script (before an arm)
# In flight, gone only after this long: at 30 % loss three reports in a row are lost every
# half minute or so, ten in a row about once a day of flight.
REPORT_LOST_S = 10.0
# The component the script takes commands from (MAV_COMP_ID_ONBOARD_COMPUTER): a ground
# station with the same system id (255) sends as another component.
COMPANION_COMPONENT = 191
SCRIPT_FIRST_CHANNEL = 9  # the script puts RC 8 + k on Motor k (its FIRST_CHANNEL)
# How long the script waits, quadctl silent, before LAND (its SILENT_MS), and how long a
# pulse width of ours stays on the outputs (HOLD_MS).
SCRIPT_SILENT_S = 0.3
SCRIPT_HOLD_S = 0.1
SCRIPT_PATH = (
    Path(__file__).resolve().parents[2]
    / "config"
    / "ardupilot"
    / "scripts"
    / ("quadctl_failover.lua")
)


class ScriptReport:
    """The latest report of the failover script seen on a link (``seen(msg, now_s)`` for
    each NAMED_VALUE_FLOAT from the autopilot)."""

    def __init__(self) -> None:
        self.version: float | None = None
        self.received_s: float | None = None

    def seen(self, msg: Any, now_s: float) -> None:
        name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
        if name.rstrip("\x00") == REPORT_NAME:
            self.version = float(msg.value)
            self.received_s = now_s

    def fresh_version(self, now_s: float, within_s: float = REPORT_FRESH_S) -> float | None:
        """The version it reported within ``within_s``, or None (no script runs)."""
        if self.received_s is None or now_s - self.received_s > within_s:
            return None
        return self.version
