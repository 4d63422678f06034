"""Start `quadctl sim` as a real separate process on loopback UDP, for tests."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from quadctl.sim.ports import free_loopback_port


@contextlib.contextmanager
def sim_process(*args: str, ports: int = 1, log: Path | None = None) -> Iterator[list[int]]:
    """Run the simulated peer listening on ``ports`` fresh UDP ports; yields the ports."""
    port_list = [free_loopback_port() for _ in range(ports)]
    cmd = [sys.executable, "-m", "quadctl.cli", "sim"]
    for p in port_list:
        cmd += ["--listen", f"udpin:127.0.0.1:{p}"]
    cmd += list(args)
    err = log.open("w") if log is not None else subprocess.DEVNULL
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    try:
        _wait_listening(port_list, proc)
        yield port_list
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if log is not None:
            err.close()  # type: ignore[union-attr]


def _wait_listening(ports: list[int], proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"sim exited early with {proc.returncode}")
        busy = 0
        for p in ports:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", p))
                except OSError:
                    busy += 1
        if busy == len(ports):
            return
        time.sleep(0.05)
    raise RuntimeError("sim did not open its ports")
