"""Interoperability: MAVProxy, a real ground station, connects to the simulated peer,
sees its heartbeat, fetches its parameters, and loads the shipped .parm into it."""

from __future__ import annotations

import re
import selectors
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import AUTOPILOT_PARAMS
from tests.simproc import sim_process


def test_mavproxy_sees_heartbeat_and_lists_parameters(tmp_path: Path) -> None:
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy is not None, (
        "MAVProxy is a dev dependency (pyproject [dev]); reinstall the venv"
    )
    with sim_process("--ekf-settle", "0") as (port,):
        proc = subprocess.Popen(
            [
                mavproxy,
                f"--master=udpout:127.0.0.1:{port}",
                "--non-interactive",
                "--default-modules=param",
                f"--state-basedir={tmp_path}",
                "--cmd=param fetch",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            cwd=tmp_path,
        )
        lines: list[str] = []
        try:
            assert proc.stdout is not None
            sel = selectors.DefaultSelector()
            sel.register(proc.stdout, selectors.EVENT_READ)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any(
                "Saved" in ln and "parameters" in ln for ln in lines
            ):
                if sel.select(timeout=0.5):
                    line = proc.stdout.readline()
                    if not line:
                        break
                    lines.append(line.strip())
        finally:
            proc.kill()
            proc.wait()
    out = "\n".join(lines)
    assert "Detected vehicle 1:1" in out, out
    received = re.search(r"Received (\d+) parameters", out)
    assert received is not None, out
    params = dict(
        ln.split()[:2] for ln in (tmp_path / "mav.parm").read_text().splitlines() if ln.strip()
    )
    assert int(received.group(1)) == len(params)
    # ArduCopter 4.7's names and defaults: the motors on outputs 1..4, auto-disarm after 10 s
    assert float(params["MAV_GCS_SYSID"]) == 255
    assert float(params["SERVO1_FUNCTION"]) == 33 and float(params["DISARM_DELAY"]) == 10


def test_mavproxy_param_load_of_the_shipped_file_sets_the_vehicle_up(tmp_path: Path) -> None:
    """The README's set-up step, with a real ground station: `param load` of
    config/ardupilot/quadctl-passthrough.parm, after which `quadctl preflight` passes."""
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy is not None
    with sim_process("--ekf-settle", "0") as (port,):
        before = subprocess.run(
            [sys.executable, "-m", "quadctl.cli", "preflight", "--link",
             f"udpout:127.0.0.1:{port}"], capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert before.returncode == 7, before.stdout + before.stderr
        proc = subprocess.Popen(
            [mavproxy, f"--master=udpout:127.0.0.1:{port}", "--default-modules=param",
             f"--state-basedir={tmp_path}", "--cmd=param fetch"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=tmp_path,
        )  # fmt: skip
        lines: list[str] = []
        try:
            assert proc.stdin is not None and proc.stdout is not None
            sel = selectors.DefaultSelector()
            sel.register(proc.stdout, selectors.EVENT_READ)
            deadline = time.monotonic() + 30
            # `param load` needs the vehicle's list first (else "Unknown parameter").
            while time.monotonic() < deadline and not any("Loaded" in ln for ln in lines):
                if sel.select(timeout=0.5):
                    line = proc.stdout.readline()
                    if not line:
                        break
                    lines.append(line.strip())
                    if "Received" in line and "parameters" in line:
                        proc.stdin.write(f"param load {AUTOPILOT_PARAMS}\n")
                        proc.stdin.flush()
        finally:
            proc.kill()
            proc.wait()
        out = "\n".join(lines)
        assert "changed DISARM_DELAY from 10.000000 to 0.000000" in out, out
        assert "changed SERVO1_FUNCTION from 33.000000 to 59.000000" in out, out
        after = subprocess.run(
            [sys.executable, "-m", "quadctl.cli", "preflight", "--link",
             f"udpout:127.0.0.1:{port}"], capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert after.returncode == 0, after.stdout + after.stderr
