"""A flight rig for end-to-end tests: the simulated peer and the daemon as real processes.

The sim listens on two UDP ports: one for the daemon, one for a "ground station"
(pymavlink's mavutil) that injects faults through the sim's SIM_* parameters.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pymavlink import mavutil

from quadctl.control_socket import request_sync
from quadctl.sim.ports import free_loopback_port
from tests.conftest import AUTOPILOT_PARAMS, DEFAULT_CONFIG, RIG_TELEMETRY_TIMEOUT_S

MAV = mavutil.mavlink
# As production runs them (the systemd unit: SCHED_FIFO 50), so that a busy machine (a
# compile at nice 19 on every core) takes its CPU from everything else first. The
# simulated world just below the daemon. Without the privilege both run on, normally.
SIM_PRIORITY, DAEMON_PRIORITY = "45", "50"
# Where most tests hold: in the air, and a climb and a landing 3.5 s shorter than from 1 m.
HOLD_ALT_M = 0.5


@dataclass
class Rig:
    sim: subprocess.Popen[bytes]
    daemon: subprocess.Popen[bytes]
    socket: Path
    log_dir: Path
    gcs_port: int
    tmp: Path
    proxy: Any = None
    sim_port: int = 0
    sim_cmd: list[str] | None = None
    _gcs: Any = None
    daemon_killed: bool = False  # by the test, on purpose: its exit is not judged

    def restart_sim(self, down_s: float = 1.0) -> None:
        """Kill the simulated autopilot and start it again on the same ports, ``down_s``
        later (a reboot: a Pixhawk's takes seconds). Without the wait a new sim could stream
        again within the rig's telemetry timeout (seen: 0.28 s on a loaded machine)."""
        assert self.sim_cmd is not None
        self.sim.kill()
        self.sim.wait()
        time.sleep(down_s)
        self._gcs = None
        self.sim = subprocess.Popen(
            self.sim_cmd, stdout=subprocess.DEVNULL, stderr=(self.tmp / "sim.log").open("ab"),
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip

    def call(self, cmd: str, **args: Any) -> dict[str, Any]:
        return request_sync(self.socket, {"cmd": cmd, **args}, timeout_s=10.0)

    def ok(self, cmd: str, **args: Any) -> dict[str, Any]:
        reply = self.call(cmd, **args)
        assert reply.get("ok"), f"{cmd}: {reply}"
        return reply

    def wait_state(self, states: set[str], timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        last: dict[str, Any] = {}
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError, ConnectionError, TimeoutError):
                last = self.call("status")
                if last.get("state") in states:
                    return last
            time.sleep(0.05)
        raise AssertionError(
            f"state not in {states} after {timeout_s} s; last: {last}{self._sim_exit()}"
        )

    def _sim_exit(self) -> str:
        """Why the simulated autopilot is gone, when it is: its exit code and log's tail."""
        if self.sim.poll() is None:
            return ""
        text = (self.tmp / "sim.log").read_text(errors="replace")
        return f"\nthe sim exited with {self.sim.returncode}:\n{text[-2000:]}"

    @property
    def gcs(self) -> Any:
        if self._gcs is None:
            m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.gcs_port}", source_system=250)
            m.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert m.wait_heartbeat(timeout=5) is not None
            self._gcs = m
        return self._gcs

    def set_sim_param(self, name: str, value: float) -> float:
        """Set a sim parameter; returns the wall time (time.time) when the sim confirmed it."""
        m = self.gcs
        m.mav.param_set_send(1, 1, name.encode(), value, MAV.MAV_PARAM_TYPE_REAL32)
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None and msg.param_id == name:
                return time.time()
        raise AssertionError(f"sim did not confirm {name}")

    def sim_armed(self) -> bool:
        """The simulated autopilot's own word: its next heartbeat to the ground station
        (what already waited in the socket is old and skipped)."""
        m = self.gcs
        while m.recv_match(blocking=False) is not None:
            pass
        while True:
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
            assert hb is not None, "no heartbeat from the sim"
            if hb.get_srcSystem() == 1:
                return bool(hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    def arm(self) -> dict[str, Any]:
        """Wait for ready and arm, retrying while the sim's EKF settles; returns the reply."""
        self.wait_state({"ready"}, 20.0)
        deadline = time.monotonic() + 10
        while True:
            reply = self.call("arm")
            if reply.get("ok"):
                return reply
            # The sim's EKF still settling ("refused to arm": its PreArm text may be lost on a
            # lossy link), or the command or its answer lost on the way.
            error = str(reply.get("error"))
            retry = any(
                s in error for s in ("refused to arm", "did not answer", "does not show armed")
            )
            assert retry and time.monotonic() < deadline, reply
            time.sleep(0.5)
            self.wait_state({"ready"}, 10.0)

    def wait_ticks(self, ticks: int, timeout_s: float = 30.0) -> dict[str, Any]:
        """Until the loop has run ``ticks`` more ticks than now: a flight of a known length
        in the loop's own count, however slow the machine."""
        until = self.call("status")["loop"]["ticks"] + ticks
        deadline = time.monotonic() + timeout_s
        while (status := self.call("status"))["loop"]["ticks"] < until:
            assert time.monotonic() < deadline, (
                f"{ticks} ticks not run in {timeout_s:g} s: {status}"
            )
            time.sleep(0.05)
        return status

    def fly_to_hold(self, alt_m: float = HOLD_ALT_M) -> str:
        """Arm, take off, wait for hold; returns the flight's log path."""
        reply = self.arm()
        self.ok("takeoff", alt_m=alt_m)
        self.wait_state({"hold"}, 15.0)
        return str(reply["log"])

    def kill_daemon_and_writer(self) -> None:
        """SIGKILL the daemon and its log writer at once, like systemd's final kill of the cgroup."""
        # The writer first: killed second, it could see the daemon's end-of-file and finish
        # the file in between (seen on a loaded machine), which is not what systemd does.
        for pid in [*self._children(), self.daemon.pid]:
            os.kill(pid, signal.SIGKILL)
        self.daemon.wait()
        self.daemon_killed = True

    def kill_daemon(self, writer_timeout_s: float = 20.0) -> None:
        """SIGKILL the daemon alone, and wait until its log writer, which lives on, has
        finished the file and exited."""
        writers = self._children()
        os.kill(self.daemon.pid, signal.SIGKILL)
        self.daemon.wait()
        self.daemon_killed = True
        deadline = time.monotonic() + writer_timeout_s
        while any(_running(pid) for pid in writers):
            assert time.monotonic() < deadline, f"log writer {writers} still running"
            time.sleep(0.02)

    def _children(self) -> list[int]:
        out = subprocess.run(
            ["pgrep", "-P", str(self.daemon.pid)], capture_output=True, text=True
        ).stdout
        return [int(pid) for pid in out.split()]

    def upload(self, path_or_doc: Path | dict[str, Any], source: str = "test") -> dict[str, Any]:
        doc = (
            yaml.safe_load(path_or_doc.read_text())
            if isinstance(path_or_doc, Path)
            else path_or_doc
        )
        return self.call("upload", trajectory=doc, source=source)


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan waits for init to reap it)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def write_config(tmp: Path, **daemon_overrides: Any) -> Path:
    """The default config with some daemon keys replaced (``failsafe__on_tilt="land"``)."""
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    for key, value in daemon_overrides.items():
        node = data["daemon"]
        parts = key.split("__")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    path = tmp / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@contextlib.contextmanager
def rig(
    tmp: Path,
    *sim_args: str,
    config: Path | None = None,
    daemon_args: tuple[str, ...] = (),
    faults: Any = None,
    params: Path | None = AUTOPILOT_PARAMS,
    realtime: bool = True,
    telemetry_timeout_s: float | None = RIG_TELEMETRY_TIMEOUT_S,
    daemon_program: tuple[str, ...] = ("-m", "quadctl.cli"),
) -> Iterator[Rig]:
    """Sim and daemon as processes; ``faults`` (tests.faultproxy.Faults) puts a
    fault-injecting proxy on the daemon's link. The sim starts with ArduCopter's defaults
    and ``params`` loaded over them (the shipped .parm; None: the defaults alone);
    ``realtime=False`` runs the daemon at normal priority. The daemon's telemetry timeout
    is ``telemetry_timeout_s`` (why: tests.conftest.RIG_TELEMETRY_TIMEOUT_S); None keeps
    the config's own. ``daemon_program``: what runs ``quadctl run`` (tests/planted_bug.py:
    the daemon with a bug planted in its tick)."""
    port, gcs_port = free_loopback_port(), free_loopback_port()
    proxy = None
    link_port = port
    if faults is not None:
        from tests.faultproxy import FaultProxy

        proxy = FaultProxy(port, faults, seed=1)
        link_port = proxy.port
    sock = tmp / "run" / "control.sock"
    log_dir = tmp / "logs"
    cfg = config or DEFAULT_CONFIG
    if telemetry_timeout_s is not None:
        doc = yaml.safe_load(cfg.read_text())
        doc["daemon"]["failsafe"]["telemetry_timeout_s"] = telemetry_timeout_s
        cfg = tmp / "rig-config.yaml"
        cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    py = [sys.executable, "-m", "quadctl.cli"]
    sim_cmd = [*py, "sim", "--config", str(cfg), "--listen", f"udpin:127.0.0.1:{port}",
               "--listen", f"udpin:127.0.0.1:{gcs_port}", "--ekf-settle", "0.5",
               "--realtime", SIM_PRIORITY,
               *(("--params", str(params)) if params else ()), *sim_args]  # fmt: skip
    sim = subprocess.Popen(
        sim_cmd, stdout=subprocess.DEVNULL, stderr=(tmp / "sim.log").open("ab"), env=env
    )
    daemon = subprocess.Popen(
        [sys.executable, *daemon_program, "run", "--config", str(cfg), "--allow-placeholder",
         "--link", f"udpout:127.0.0.1:{link_port}",
         "--socket", str(sock), "--socket-group", "none", "--log-dir", str(log_dir),
         *(("--realtime", DAEMON_PRIORITY) if realtime else ()), *daemon_args],
        stdout=subprocess.DEVNULL, stderr=(tmp / "daemon.log").open("wb"), env=env,
    )  # fmt: skip
    r = Rig(sim, daemon, sock, log_dir, gcs_port, tmp, proxy=proxy, sim_port=port, sim_cmd=sim_cmd)
    try:
        deadline = time.monotonic() + 15
        while not sock.exists() and time.monotonic() < deadline:
            assert daemon.poll() is None, (tmp / "daemon.log").read_text()
            time.sleep(0.05)
        yield r
        body_passed = True
    except BaseException:
        body_passed = False
        raise
    finally:
        for proc in (daemon, r.sim):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in (daemon, r.sim):
            try:
                proc.wait(40)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proxy is not None:
            proxy.close()
    if body_passed and not r.daemon_killed:
        # A test that passed with a daemon that crashed or exited badly has not passed.
        text = (tmp / "daemon.log").read_text(errors="replace")
        assert daemon.returncode == 0 and "Traceback" not in text, (
            f"daemon exit {daemon.returncode}:\n{text[-3000:]}"
        )
