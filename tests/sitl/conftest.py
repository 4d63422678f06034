"""The real-firmware tier: each scenario group is one session (``session.py``) run in a
loopback-only network namespace of its own, once for the tier; its tests read the report.

The builds come from ``QUADCTL_ARDUCOPTER_SITL`` and ``QUADCTL_PX4_SITL`` (``scripts/test``
points them at ``../shared/sitl/`` when it exists). Without a build the group's tests are
skipped with one line that says how to point the tier at one; ``QUADCTL_REQUIRE_SITL=1``
(which ``scripts/test`` sets when ``../shared/sitl/`` exists) turns that skip into a failure.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from quadctl.sim import sitl
from tests.conftest import RIG_TELEMETRY_TIMEOUT_S
from tests.sitl.session import GROUPS

SESSION = Path(__file__).with_name("session.py")
REPO = SESSION.parents[2]
# A group's session: the firmware's start (~40 s), its setup checks and a 20 s circle;
# generous for a machine that is busy with other work.
SESSION_TIMEOUT_S = 900
# The groups flown with MAVProxy, a pilot's ground station, beside the daemon (the paper's
# profile: its pulse widths are overrides, which a ground station could send too).
MAVPROXY_GROUPS = {"ardupilot-passthrough"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.sitl)


def _run_group(group: str, out: Path) -> dict[str, Any]:
    autopilot = GROUPS[group][0]
    if sitl.binary_for(autopilot) is None:
        reason = sitl.missing_reason(autopilot)
        if os.environ.get("QUADCTL_REQUIRE_SITL") == "1":
            pytest.fail(f"QUADCTL_REQUIRE_SITL=1 but {reason}")
        pytest.skip(reason)
    argv = sitl.netns_command(
        [sys.executable, str(SESSION), "--group", group, "--out", str(out),
         "--telemetry-timeout", str(RIG_TELEMETRY_TIMEOUT_S),
         *(["--mavproxy"] if group in MAVPROXY_GROUPS else [])]
    )  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=SESSION_TIMEOUT_S)
    report_path = out / "report.json"
    if not report_path.exists():
        pytest.fail(
            f"session {group} wrote no report (exit {proc.returncode}): {proc.stderr[-2000:]}"
        )
    report: dict[str, Any] = json.loads(report_path.read_text())
    report["session_rc"] = proc.returncode
    report["out"] = str(out)
    return report


_reports: dict[str, dict[str, Any]] = {}


@pytest.fixture(scope="session")
def session_report(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """``session_report(group)``: the group's session, run on the first ask."""

    def get(group: str) -> dict[str, Any]:
        if group not in _reports:
            _reports[group] = _run_group(group, tmp_path_factory.mktemp(group))
        report = _reports[group]
        if report.get("error"):
            pytest.fail(
                f"session {group} failed: {report['error']}\n{report.get('traceback', '')}"
                f"\nlast steps: {json.dumps(report['steps'][-3:], indent=1)}"
                f"\nfirmware alive: {report.get('firmware_alive')}; its log ends:\n"
                f"{report.get('firmware_log_tail', '')}"
            )
        return report

    return get
