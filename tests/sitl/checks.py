"""What the tier's groups check alike, on a session's report."""

from __future__ import annotations

from typing import Any

from quadctl.client import EXIT_MISMATCH, EXIT_REFUSED


def assert_mistake_named_and_refused(report: dict[str, Any], name: str, finding: str) -> None:
    """The set-up mistake ``name``: `quadctl preflight` exits 7 naming ``finding``, and
    `quadctl arm` is refused (exit 5) with it as the reason."""
    case = next(c for c in report["mistakes"] if c["name"] == name)
    assert case["preflight"]["rc"] == EXIT_MISMATCH, case["preflight"]
    assert f"{finding}: found" in case["preflight"]["stdout"], case["preflight"]["stdout"]
    assert case["arm"]["rc"] == EXIT_REFUSED, case["arm"]
    assert finding in case["arm"]["stderr"], case["arm"]
