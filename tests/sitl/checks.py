"""What the tier's groups check alike, on a session's report."""

from __future__ import annotations

from typing import Any

from quadctl.tools.client import EXIT_MISMATCH, EXIT_REFUSED
from quadctl.tools.summary import summarize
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


def assert_tracks_within(flight: Any, rms_max_m: float) -> None:
    """The circle was tracked (over 15 s of it) within ``rms_max_m`` RMS, from the
    autopilot's own estimate, the first 10 s of tracking skipped (``summarize``)."""
    s = summarize(flight)
    assert s.tracking_s > 15.0
    assert s.rms_err_m <= rms_max_m, s.rms_err_m
