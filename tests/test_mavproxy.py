"""Interoperability: MAVProxy, a real ground station, connects to the simulated peer,
sees its heartbeat and fetches its parameters, run non-interactively."""

from __future__ import annotations

import selectors
import shutil
import subprocess
import time
from pathlib import Path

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
    assert "Received 17 parameters" in out, out
    params = dict(
        ln.split()[:2] for ln in (tmp_path / "mav.parm").read_text().splitlines() if ln.strip()
    )
    assert float(params["SYSID_MYGCS"]) == 255
    assert float(params["SERVO1_FUNCTION"]) == 51
