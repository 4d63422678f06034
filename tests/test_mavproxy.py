"""Interoperability: MAVProxy, a real ground station, connects to the simulated peer,
sees its heartbeat, fetches its parameters, and loads the shipped .parm into it."""

from __future__ import annotations

import os
import re
import selectors
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tests.conftest import AUTOPILOT_PARAMS
from tests.rig import write_config
from tests.simproc import sim_process

UNBUFFERED = {**os.environ, "PYTHONUNBUFFERED": "1"}  # each write reaches the pipe at once


def read_until(proc: subprocess.Popen[bytes], done: Callable[[str], bool], timeout_s: float) -> str:
    """MAVProxy's output so far, read as it comes, until ``done(output)`` or the timeout.

    Read in chunks, not lines: its console prompt ("STABILIZE> ") can end the text
    without a newline, and a line read then waits for output that does not come (it
    held a test to its 30 s deadline)."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    out = ""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done(out):
        if sel.select(timeout=0.5):
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            out += chunk.decode(errors="replace")
    return out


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
            cwd=tmp_path,
            env=UNBUFFERED,
        )
        try:
            out = read_until(proc, lambda o: re.search(r"Saved \d+ parameters", o) is not None, 30)
        finally:
            proc.kill()
            proc.wait()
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


def param_load(mavproxy: str, port: int, parm: Path, tmp_path: Path, reboot: bool = False) -> str:
    """MAVProxy's `param load` of ``parm`` into the sim on ``port`` (then its `reboot`, which
    SCR_ENABLE needs); what it printed."""
    proc = subprocess.Popen(
        [mavproxy, f"--master=udpout:127.0.0.1:{port}", "--default-modules=param,misc",
         f"--state-basedir={tmp_path}", "--cmd=param fetch"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        cwd=tmp_path, env=UNBUFFERED,
    )  # fmt: skip
    try:
        assert proc.stdin is not None
        # `param load` needs the vehicle's list first (else "Unknown parameter").
        out = read_until(proc, lambda o: re.search(r"Received \d+ parameters", o) is not None, 30)
        proc.stdin.write(f"param load {parm}\n".encode())
        proc.stdin.flush()
        out += read_until(proc, lambda o: "Loaded" in o, 30)
        if reboot:
            proc.stdin.write(b"reboot\n")
            proc.stdin.flush()
            out += read_until(proc, lambda o: "PREFLIGHT_REBOOT_SHUTDOWN: ACCEPTED" in o, 30)
            assert "PREFLIGHT_REBOOT_SHUTDOWN: ACCEPTED" in out, out
        return out
    finally:
        proc.kill()
        proc.wait()


def test_mavproxy_param_load_of_the_shipped_file_sets_the_vehicle_up(tmp_path: Path) -> None:
    """The README's set-up step, with a real ground station: `param load` of
    config/ardupilot/quadctl-passthrough.parm; `quadctl preflight` then names the script that
    does not run yet, and passes after MAVProxy's `reboot`."""
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy is not None
    with sim_process("--ekf-settle", "0") as (port,):
        before = subprocess.run(
            [sys.executable, "-m", "quadctl.cli", "preflight", "--link",
             f"udpout:127.0.0.1:{port}"], capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert before.returncode == 7, before.stdout + before.stderr
        out = param_load(mavproxy, port, AUTOPILOT_PARAMS, tmp_path)
        assert "changed SCR_ENABLE from 0.000000 to 1.000000" in out, out
        assert "changed RC_OPTIONS from 32.000000 to 34.000000" in out, out
        preflight = [sys.executable, "-m", "quadctl.cli", "preflight", "--link",
                     f"udpout:127.0.0.1:{port}"]  # fmt: skip
        loaded = subprocess.run(preflight, capture_output=True, text=True, timeout=60)
        assert loaded.returncode == 7, loaded.stdout + loaded.stderr
        assert "quadctl_failover.lua: found absent" in loaded.stdout, loaded.stdout
        param_load(mavproxy, port, AUTOPILOT_PARAMS, tmp_path, reboot=True)
        after = subprocess.run(preflight, capture_output=True, text=True, timeout=60)
        assert after.returncode == 0, after.stdout + after.stderr


def test_mavproxy_param_load_of_the_guided_file_sets_the_vehicle_up(tmp_path: Path) -> None:
    """The ardupilot-guided set-up with a real ground station: `param load` of
    config/ardupilot/quadctl-guided.parm, after which `quadctl preflight` passes."""
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy is not None
    config = write_config(tmp_path, link__profile="ardupilot-guided")
    with sim_process("--ekf-settle", "0") as (port,):
        preflight = [sys.executable, "-m", "quadctl.cli", "preflight", "--config", str(config),
                     "--link", f"udpout:127.0.0.1:{port}"]  # fmt: skip
        before = subprocess.run(preflight, capture_output=True, text=True, timeout=60)
        assert before.returncode == 7, before.stdout + before.stderr
        assert "GUID_OPTIONS" in before.stdout + before.stderr
        guided = AUTOPILOT_PARAMS.parent / "quadctl-guided.parm"
        out = param_load(mavproxy, port, guided, tmp_path, reboot=True)
        assert "changed GUID_OPTIONS from 0.000000 to 8.000000" in out, out
        after = subprocess.run(preflight, capture_output=True, text=True, timeout=60)
        assert after.returncode == 0, after.stdout + after.stderr
