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
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from quadctl.sim import sitl
from tests.sitl.session import GROUPS

SESSION = Path(__file__).with_name("session.py")
REPO = SESSION.parents[2]
# A group's session: the firmware's start (~40 s), its setup checks and a 20 s circle;
# generous for a machine that is busy with other work.
SESSION_TIMEOUT_S = 900
# The groups flown with MAVProxy, a pilot's ground station, beside the daemon (the paper's
# profile: its pulse widths are overrides, which a ground station could send too).
MAVPROXY_GROUPS = {"ardupilot-passthrough"}


def pytest_collection_finish(session: pytest.Session) -> None:
    """The groups whose tests this run selected: only they fly (see TOGETHER)."""
    _selected.update(
        getattr(getattr(item, "module", None), "GROUP", None) for item in session.items
    )
    _note_tier_progress()


def _note_tier_progress() -> None:
    """Once every selected group has flown or was skipped (or none was selected), touch the
    file QUADCTL_TIER_DONE names: scripts/test's mutation check waits for it before its
    real-time mutations, which would otherwise share the cores with the firmware."""
    path = os.environ.get("QUADCTL_TIER_DONE")
    if path and {g for g in _selected if g is not None} <= set(_reports) | _skipped:
        Path(path).touch()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.sitl)


# Groups whose sessions fly at the same time, each firmware in its own network namespace:
# the two ArduCopter SITL groups (one SITL, a daemon and a ground station each, under a core
# together). PX4 SIH flies alone: its lockstep clock pauses its streams on a busy machine.
TOGETHER = ({"ardupilot-passthrough", "ardupilot-guided"},)


def _start_group(group: str, out: Path) -> subprocess.Popen[bytes]:
    autopilot = GROUPS[group][0]
    if sitl.binary_for(autopilot) is None:
        reason = sitl.missing_reason(autopilot)
        _skipped.add(group)
        _note_tier_progress()
        if os.environ.get("QUADCTL_REQUIRE_SITL") == "1":
            pytest.fail(f"QUADCTL_REQUIRE_SITL=1 but {reason}")
        pytest.skip(reason)
    argv = sitl.netns_command(
        [sys.executable, str(SESSION), "--group", group, "--out", str(out),
         *(["--mavproxy"] if group in MAVPROXY_GROUPS else [])]
    )  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with (out / "session.stdout").open("wb") as so, (out / "session.stderr").open("wb") as se:
        # its own process group, so that a run that ends before its tests can stop it all
        return subprocess.Popen(argv, env=env, stdout=so, stderr=se, start_new_session=True)


def _finish_group(group: str, proc: subprocess.Popen[bytes], out: Path) -> dict[str, Any]:
    try:
        rc = proc.wait(timeout=SESSION_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    report_path = out / "report.json"
    if not report_path.exists():
        stderr = (out / "session.stderr").read_text(errors="replace")
        pytest.fail(f"session {group} wrote no report (exit {rc}): {stderr[-2000:]}")
    report: dict[str, Any] = json.loads(report_path.read_text())
    report["session_rc"] = rc
    report["out"] = str(out)
    return report


_reports: dict[str, dict[str, Any]] = {}
_running: dict[str, tuple[subprocess.Popen[bytes], Path]] = {}
_selected: set[str | None] = set()
_skipped: set[str] = set()  # no firmware for them here


@pytest.fixture(scope="session")
def session_report(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """``session_report(group)``: the group's session, run on the first ask (together with
    the groups it flies beside, see TOGETHER)."""

    def get(group: str) -> dict[str, Any]:
        if group not in _reports:
            partners = next((t & _selected for t in TOGETHER if group in t), set()) | {group}
            for g in sorted(partners, key=lambda g: g != group):
                if g not in _reports and g not in _running:
                    out = tmp_path_factory.mktemp(g)
                    _running[g] = (_start_group(g, out), out)
            proc, out = _running.pop(group)
            _reports[group] = _finish_group(group, proc, out)
            _note_tier_progress()
        report = _reports[group]
        if report.get("error"):
            pytest.fail(
                f"session {group} failed: {report['error']}\n{report.get('traceback', '')}"
                f"\nlast steps: {json.dumps(report['steps'][-3:], indent=1)}"
                f"\nfirmware alive: {report.get('firmware_alive')}; its log ends:\n"
                f"{report.get('firmware_log_tail', '')}"
            )
        return report

    yield get
    for proc, _ in _running.values():  # a partner whose tests this run did not reach
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    _running.clear()
