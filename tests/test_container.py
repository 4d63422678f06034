"""The installed companion, booted (scripts/container_test.py): Debian with systemd as PID 1
in a systemd-nspawn container, quadctl installed by scripts/install-companion.sh, started by
systemd, flown through the installed ``quadctl`` commands with no flags over a serial line
(a pseudo-terminal null modem to the built-in simulated ArduPilot), killed from a second
shell. Skipped, saying why, only where this machine cannot boot such a container (not root,
no network for debootstrap, nspawn refused)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

SCRIPT = REPO / "scripts" / "container_test.py"
# debootstrap (~1 min), the install's pip (~1 min), the boot and a 20 s flight; generous for
# a busy machine and a slow mirror.
TIMEOUT_S = 1200


def test_the_installed_companion_boots_flies_with_no_flags_and_a_second_shell_kills(
    tmp_path: Path,
) -> None:
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--root", str(tmp_path / "root"), "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=TIMEOUT_S,
    )  # fmt: skip
    report = json.loads(done.stdout) if done.stdout.strip().startswith("{") else {}
    if done.returncode == 3:
        pytest.skip(f"no booted container here: {report.get('cannot_boot', done.stderr[-500:])}")
    assert report, done.stderr[-3000:]
    failed = [name for name, held in report["checks"].items() if not held]
    steps = {s["name"]: s for s in report["steps"]}
    assert failed == [], (failed, json.dumps(report["steps"], indent=1)[-6000:])
    # What the service logged is the flight the commands flew: each phase, the kill's cut.
    log = report["flight_log"]
    assert log["states"][-4:] == ["hold", "tracking", "failsafe", "disarmed"], log["states"]
    assert [k["reason"] for k in log["kill"]] == ["kill requested"]
    assert steps["arm"]["user"] == "pilot" and steps["kill"]["user"] == "pilot"
