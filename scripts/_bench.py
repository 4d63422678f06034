"""Shared by the flight benchmarks: a hover of the real daemon against the simulated peer.

The peer and the daemon run as separate processes on loopback UDP, as on a companion
computer; the daemon arms, takes off to 1 m and holds until the ``with`` block ends,
then lands. Also: /proc readings of a process.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadctl.control_socket import request_sync

CLK_TCK = os.sysconf("SC_CLK_TCK")
REPO = Path(__file__).resolve().parent.parent


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _spin() -> None:
    while True:
        pass


@contextlib.contextmanager
def busy_core(enabled: bool) -> Iterator[None]:
    """While the block runs, keep one core busy with a spinning process (if ``enabled``)."""
    spinner = mp.Process(target=_spin, daemon=True) if enabled else None
    if spinner:
        spinner.start()
    try:
        yield
    finally:
        if spinner:
            spinner.kill()


def wait_state(sock: Path, states: set[str], timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ConnectionError, TimeoutError):
            st = request_sync(sock, {"cmd": "status"}, 2.0)
            if st["state"] in states:
                return st
        time.sleep(0.1)
    raise RuntimeError(f"timeout waiting for {states}")


@dataclass
class Flight:
    daemon_pid: int
    writer_pid: int
    sock: Path
    log_path: Path
    live_pid: int | None = None  # the live view's server (daemon.live on)


def _children(pid: int) -> dict[str, int]:
    """The daemon's child processes by what they run: "write" (the log's writer), "serve"
    (the live view's server)."""
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    found = {}
    for child in map(int, out.split()):
        argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        for role in ("write", "serve"):
            if role.encode() in argv:
                found[role] = child
    return found


@contextlib.contextmanager
def hover_flight(
    tmp: Path,
    sim_args: list[str],
    config: Path | None = None,
    rt: bool = False,
    link_port: Callable[[int], int] | None = None,
    params: Path | None = REPO / "config" / "ardupilot" / "quadctl-passthrough.parm",
) -> Iterator[Flight]:
    """A daemon holding at 1 m for as long as the block runs; landed and stopped after.
    ``link_port(sim_port)`` gives the port the daemon talks to (a proxy's)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    daemon_port = link_port(port) if link_port else port
    sock = tmp / f"c{port}.sock"
    py = [sys.executable, "-m", "quadctl.cli"]
    cfg = ["--config", str(config)] if config else []
    quiet: dict[str, Any] = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    # The simulated ArduPilot set up as the README tells a user (else the audit refuses);
    # ``params`` None: the sim's defaults (PX4's need no file).
    parm = ["--params", str(params)] if params is not None else []
    sim = subprocess.Popen(
        [*py, "sim", *cfg, "--listen", f"udpin:127.0.0.1:{port}", *parm, *sim_args], **quiet
    )
    # rt: SCHED_FIFO 50, as the systemd unit's CPUSchedulingPolicy gives the daemon.
    chrt = ["chrt", "-f", "50"] if rt else []
    daemon = subprocess.Popen(
        [*chrt, *py, "run", *cfg, "--allow-placeholder",
         "--link", f"udpout:127.0.0.1:{daemon_port}",
         "--socket", str(sock), "--socket-group", "none", "--log-dir", str(tmp / "logs")],
        **quiet,
    )  # fmt: skip
    try:
        wait_state(sock, {"ready"}, 30)
        deadline = time.monotonic() + 15
        while not (reply := request_sync(sock, {"cmd": "arm"}))["ok"]:
            settling = any(t in str(reply.get("error")) for t in ("PreArm", "Preflight Fail"))
            if not settling or time.monotonic() > deadline:
                raise RuntimeError(f"arm: {reply.get('error')}")
            time.sleep(0.5)  # the sim may still be settling its EKF-like start-up
            wait_state(sock, {"ready"}, 10)
        request_sync(sock, {"cmd": "takeoff", "alt_m": 1.0})
        wait_state(sock, {"hold"}, 20)
        children = _children(daemon.pid)
        yield Flight(daemon.pid, children["write"], sock, Path(reply["log"]), children.get("serve"))
        request_sync(sock, {"cmd": "land"})
        wait_state(sock, {"ready", "disarmed"}, 30)
    finally:
        for p in (daemon, sim):
            p.send_signal(signal.SIGTERM)
            p.wait(60)
