"""`quadctl demo`: the simulated peer and the daemon as separate processes on loopback UDP,
driven through the control socket like an operator would: upload the paper's circle,
arm, take off, fly it under the paper's gust, land, disarm; then the summary from the MCAP."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from quadctl.client import format_audit
from quadctl.control_socket import request_sync
from quadctl.recorder import read_log
from quadctl.summary import format_summary, summarize

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
TRAJECTORY = CONFIG_DIR / "trajectories" / "paper_circle.yaml"
# The simulated autopilot is set up as the README tells a user to set up theirs:
# --autopilot → (the sim's personality, its parameter file, the daemon's output profile,
# the daemon's system id: ArduPilot listens to its GCS id 255 for overrides, PX4 records a
# companion only with its own id, 1).
AUTOPILOTS: dict[str, tuple[str, Path | None, str, int]] = {
    "ardupilot": (
        "ardupilot", CONFIG_DIR / "ardupilot" / "quadctl-passthrough.parm",
        "ardupilot-passthrough", 255,
    ),
    "ardupilot-guided": (
        "ardupilot", CONFIG_DIR / "ardupilot" / "quadctl-guided.parm", "ardupilot-guided", 255,
    ),
    "px4": ("px4", None, "px4-offboard", 1),
}  # fmt: skip
AUTOPILOT_PARAMS = AUTOPILOTS["ardupilot"][1]
# SCHED_FIFO where this user may (quadctl.sched): the daemon as the systemd unit runs it,
# the simulated world just below it; the demo's own process and the log writer stay normal.
SIM_PRIORITY, DAEMON_PRIORITY = "45", "50"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DemoError(RuntimeError):
    pass


def _call(sock: Path, payload: dict[str, Any]) -> dict[str, Any]:
    reply = request_sync(sock, payload, timeout_s=10.0)
    if not reply.get("ok"):
        raise DemoError(f"{payload['cmd']}: {reply.get('error')}")
    return reply


def _wait_state(sock: Path, states: set[str], timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    last: dict[str, Any] = {}
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ConnectionError, TimeoutError):
            last = request_sync(sock, {"cmd": "status"}, timeout_s=2.0)
            if last.get("state") in states:
                return last
        time.sleep(0.1)
    raise DemoError(
        f"timed out waiting for {sorted(states)}; "
        f"last status: {last.get('state')} ({last.get('reason')})"
    )


def _arm(sock: Path, patience_s: float = 15.0) -> str:
    """Arm, retrying while the autopilot's pre-arm checks still fail (its EKF settling:
    ArduPilot's "PreArm: …", PX4's "Preflight Fail: …")."""
    deadline = time.monotonic() + patience_s
    while True:
        reply = request_sync(sock, {"cmd": "arm"}, timeout_s=10.0)
        if reply.get("ok"):
            return str(reply["log"])
        error = str(reply.get("error"))
        settling = "PreArm" in error or "Preflight Fail" in error
        if not settling or time.monotonic() > deadline:
            raise DemoError(f"arm: {error}")
        print(f"waiting for the autopilot: {error}")
        time.sleep(1.0)
        _wait_state(sock, {"ready"}, 10.0)


def _stop(proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def daemon_config(config: Path, profile: str, system_id: int, into: Path) -> Path:
    """``config`` with the output profile and system id of ``--autopilot`` (what a user
    edits in their own file), written to ``into``."""
    doc = yaml.safe_load(config.read_text())
    doc["daemon"]["link"]["profile"] = profile
    doc["daemon"]["link"]["system_id"] = system_id
    path = into / "config.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def run_demo(
    config: Path, out: Path, duration_s: float = 40.0, autopilot: str = "ardupilot"
) -> int:
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    port = _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="quadctl-demo-"))
    sock = tmp / "control.sock"
    personality, params, profile, system_id = AUTOPILOTS[autopilot]
    config = daemon_config(config, profile, system_id, tmp)
    py = [sys.executable, "-m", "quadctl.cli"]
    sim_err = (out / "sim.log").open("wb")
    daemon_err = (out / "daemon.log").open("wb")
    param_args = ["--params", str(params)] if params is not None else []
    sim = subprocess.Popen(
        [*py, "sim", "--config", str(config), "--listen", f"udpin:127.0.0.1:{port}",
         "--gust", "paper", "--autopilot", personality, *param_args,
         "--realtime", SIM_PRIORITY],
        stderr=sim_err, stdout=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    # Own sessions: a Ctrl-C reaches only this process, which then stops the daemon first
    # (it lands) and the simulator last, instead of both at once.
    daemon = subprocess.Popen(
        [*py, "run", "--config", str(config), "--link", f"udpout:127.0.0.1:{port}",
         "--socket", str(sock), "--socket-group", "none", "--log-dir", str(logs),
         "--realtime", DAEMON_PRIORITY],
        stderr=daemon_err, stdout=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    log_path: str | None = None
    try:
        print(f"sim on udp {port}, daemon socket {sock}; logs in {out}")
        _wait_state(sock, {"ready"}, 20.0)
        audit = _call(sock, {"cmd": "preflight"})["audit"]
        setup = f"{params.name} loaded" if params is not None else f"{personality} defaults"
        print(f"preflight ({profile}, {setup}): " + format_audit(audit).splitlines()[-1])
        doc = yaml.safe_load(TRAJECTORY.read_text())
        doc["trajectory"]["duration_s"] = duration_s
        _call(sock, {"cmd": "upload", "trajectory": doc, "source": TRAJECTORY.name})
        log_path = _arm(sock)
        print("armed; taking off to 1 m")
        _call(sock, {"cmd": "takeoff", "alt_m": 1.0})
        _wait_state(sock, {"hold"}, 15.0)
        start = _call(sock, {"cmd": "start"})
        print(
            f"tracking the paper's circle for {start['duration_s']:.0f} s "
            f"(incl. {start['transfer_s']:.1f} s transfer) under the gust"
        )
        _wait_state(sock, {"hold"}, start["duration_s"] + 10.0)
        print("landing")
        _call(sock, {"cmd": "land"})
        _wait_state(sock, {"disarmed", "ready", "connected"}, 30.0)
        print("landed and disarmed")
    except KeyboardInterrupt:
        print("interrupted: stopping the daemon (it lands or stops the motors first)")
    except DemoError as exc:
        print(f"demo failed: {exc}", file=sys.stderr)
        with contextlib.suppress(Exception):
            request_sync(sock, {"cmd": "kill"})
        _stop(daemon, 30.0)
        _stop(sim, 5.0)
        return 1
    finally:
        _stop(daemon, 40.0)
        _stop(sim, 5.0)
        sim_err.close()
        daemon_err.close()
    if log_path is None:
        return 1
    flight = read_log(log_path)
    summary = summarize(flight)
    print(f"log: {log_path} ({'complete' if flight.complete else 'cut short'})")
    print(format_summary(summary))
    with contextlib.suppress(RuntimeError):
        from quadctl.plotting import flight_figure

        print(f"figure: {flight_figure(flight, out / 'demo_flight.png')}")
    return 0
