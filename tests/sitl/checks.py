"""What the tier's groups check alike, on a session's report."""

from __future__ import annotations

from typing import Any

import numpy as np

from quadctl.client import EXIT_MISMATCH, EXIT_REFUSED
from quadctl.summary import STATE_NAMES, summarize
from tests.conftest import A_WHOLE_FLIGHT


def assert_mistake_named_and_refused(report: dict[str, Any], name: str, finding: str) -> None:
    """The set-up mistake ``name``: `quadctl preflight` exits 7 naming ``finding``, and
    `quadctl arm` is refused (exit 5) with it as the reason."""
    case = next(c for c in report["mistakes"] if c["name"] == name)
    assert case["preflight"]["rc"] == EXIT_MISMATCH, case["preflight"]
    assert f"{finding}: found" in case["preflight"]["stdout"], case["preflight"]["stdout"]
    assert case["arm"]["rc"] == EXIT_REFUSED, case["arm"]
    assert finding in case["arm"]["stderr"], case["arm"]


def assert_flew_end_to_end(report: dict[str, Any], flight: Any) -> None:
    """Take-off, the circle, landing and disarm in that order, no failsafe, a complete log
    and a daemon that exited cleanly."""
    s = summarize(flight)
    assert flight.complete
    seen = [(t["from"], t["to"]) for t in s.transitions]
    assert [t for t in seen if t in A_WHOLE_FLIGHT] == A_WHOLE_FLIGHT, seen
    assert s.failsafes == []
    assert report["flight"]["end"]["state"] in ("disarmed", "ready")
    assert report["daemon_exit"] == 0


def touchdown_speed_m_s(flight: Any) -> float:
    """The largest vertical speed (estimate) in the last half second of the landing."""
    timing, state = flight.topic("/timing"), flight.topic("/state")
    n = min(len(timing), len(state))
    t = np.array([r["t_s"] for r in timing[:n]])
    code = np.array([r["state"] for r in timing[:n]])
    vz = np.array([r["vel_m_s"][2] for r in state[:n]])
    landing = np.flatnonzero(code == STATE_NAMES.index("landing"))
    assert landing.size, "no landing ticks"
    window = (t > t[landing[-1]] - 0.5) & (t <= t[landing[-1]])
    return float(np.max(np.abs(vz[window])))
