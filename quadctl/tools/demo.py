"""`quadctl demo`: the simulated peer and the daemon as separate processes on loopback UDP,
driven through the control socket like an operator would: upload the paper's circle,
arm, take off, fly it under the paper's gust, land, disarm; then the summary from the MCAP."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from quadctl.autopilot.parm import load_param_file
from quadctl.autopilot.profiles import facts
from quadctl.config import load_config
from quadctl.control_socket import request_sync
from quadctl.recorder import read_log
from quadctl.settings import LIVE_OFF
from quadctl.sim.ports import free_loopback_port
from quadctl.sim.sitl import (
    PARAM_TYPE_REAL32,
    PX4_MOCAP_PARAMS,
    MocapBridge,
    Sitl,
    SitlError,
    load_params,
)
from quadctl.sim.sitl import start as start_sitl
from quadctl.tools.client import format_audit
from quadctl.tools.summary import format_summary, summarize

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"  # the repo's config/
TRAJECTORY = CONFIG_DIR / "trajectories" / "paper_circle.yaml"
FOXGLOVE_LAYOUT = CONFIG_DIR / "foxglove" / "quadctl-flight.json"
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
DEFAULT_CONFIG = CONFIG_DIR / "s500.yaml"
# The real firmware (quadctl.sim.sitl): a vehicle config made from each simulator's airframe,
# and PX4's shipped parameter file (the built-in sim's PX4 needs none beyond its defaults).
SITL_CONFIGS = {
    "ardupilot": CONFIG_DIR / "sitl" / "arducopter-quad.yaml",
    "px4": CONFIG_DIR / "sitl" / "px4-sih-quadx.yaml",
}
SITL_PARAMS = {"px4": CONFIG_DIR / "px4" / "quadctl-offboard.params"}
# A ground station's system id for the parameter load (MAVProxy's default).
GCS_SYSTEM_ID = 255
READY_TIMEOUT_S = 120.0  # the firmware's EKF: ~40 s after start here, more on a busy machine
# SCHED_FIFO where this user may (quadctl.daemon.sched): the daemon as the systemd unit runs it,
# the simulated world just below it; the demo's own process and the log writer stay normal.
SIM_PRIORITY, DAEMON_PRIORITY = "45", "50"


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
    ArduPilot's "PreArm: …", PX4's "Arming denied: Resolve system health failures first")."""
    deadline = time.monotonic() + patience_s
    while True:
        reply = request_sync(sock, {"cmd": "arm"}, timeout_s=10.0)
        if reply.get("ok"):
            return str(reply["log"])
        error = str(reply.get("error"))
        settling = "PreArm" in error or "Resolve system health failures" in error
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


def daemon_config(
    config: Path, profile: str, system_id: int, into: Path, live: bool = False
) -> Path:
    """``config`` with the output profile and system id of ``--autopilot`` (what a user
    edits in their own file), and with ``live`` its live view on (the file's host and port,
    else this computer's 8765), written to ``into``: the whole config, a ``base`` merged in."""
    doc = yaml.safe_load(load_config(config).document)
    doc["daemon"]["link"]["profile"] = profile
    doc["daemon"]["link"]["system_id"] = system_id
    if live:
        off = {"host": LIVE_OFF.host, "port": LIVE_OFF.port, "tick_rate_hz": LIVE_OFF.tick_rate_hz}
        doc["daemon"]["live"] = {**off, **doc["daemon"].get("live", {}), "enabled": True}
    path = into / "config.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _load_autopilot_params(
    sitl: Sitl, params: Path | None, extra: dict[str, tuple[float, int]] | None = None
) -> str:
    """The profile's shipped parameter file onto the firmware's fresh defaults, as a
    ground station's ``param load`` does, then ``extra`` (name → (value, MAV_PARAM_TYPE):
    what this vehicle needs beyond the file); what was done, for the operator."""
    if params is None:
        return f"{sitl.autopilot} defaults"
    values = load_param_file(params) | (extra or {})
    result = load_params(
        sitl.gcs_url, values, system_id=GCS_SYSTEM_ID, bytewise=sitl.autopilot == "px4"
    )
    if result.unconfirmed:
        raise DemoError(
            f"{params.name}: the autopilot did not confirm {', '.join(result.unconfirmed)}"
        )
    return f"{params.name} loaded ({len(result.confirmed)} parameters)"


def _live_said(sock: Path, timeout_s: float = 5.0) -> str:
    """What the live view said on starting (its address, or why it is off), and where to
    point Foxglove."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        said = str((_call(sock, {"cmd": "status"}).get("live") or {}).get("said") or "")
        if said:
            if "serving" not in said:
                return said
            return (f"{said}: in Foxglove, Open connection > Foxglove WebSocket at that address,"
                    f" then Layouts > Import from file > {FOXGLOVE_LAYOUT}")  # fmt: skip
        time.sleep(0.1)
    return "live view: no word from its server"


def run_demo(
    config: Path | None,
    out: Path,
    duration_s: float = 40.0,
    autopilot: str = "ardupilot",
    sitl: bool = False,
    sim_args: tuple[str, ...] = (),
    live: bool = False,
) -> int:
    """Fly the paper's circle through the daemon, against the built-in simulator or (with
    ``sitl``) the real firmware, which needs a private network namespace (the CLI makes
    one) and the build the environment names (``quadctl.sim.sitl``). ``sim_args``: more
    of ``quadctl sim``'s options (its noise and latency: scripts/bench_realistic.py)."""
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    tmp = Path(tempfile.mkdtemp(prefix="quadctl-demo-"))
    sock = tmp / "control.sock"
    personality, params, profile, system_id = AUTOPILOTS[autopilot]
    if sitl:
        params = SITL_PARAMS.get(autopilot, params)
    base = config or (SITL_CONFIGS[personality] if sitl else DEFAULT_CONFIG)
    config = daemon_config(base, profile, system_id, tmp, live)
    py = [sys.executable, "-m", "quadctl.cli"]
    world_err = (out / ("sitl.log" if sitl else "sim.log")).open("wb")
    daemon_err = (out / "daemon.log").open("wb")
    firmware: Sitl | None = None
    mocap: MocapBridge | None = None
    sim: subprocess.Popen[bytes] | None = None
    daemon: subprocess.Popen[bytes] | None = None
    log_path: str | None = None
    try:
        if sitl:
            if personality == "px4":
                # SIH's GPS and baro let PX4's estimate wander by a metre at rest: the
                # vehicle flies on motion capture (SIH's truth as ODOMETRY), as in a lab.
                mocap = MocapBridge()
                mocap.start()
            firmware = start_sitl(personality, tmp / "sitl", PX4_MOCAP_PARAMS if mocap else None)
            link = firmware.daemon_url
            print(f"{personality} SITL started in {firmware.workdir}; daemon on {link}")
            wind = "calm air"
        else:
            port = free_loopback_port()
            link = f"udpout:127.0.0.1:{port}"
            param_args = ["--params", str(params)] if params is not None else []
            sim = subprocess.Popen(
                [*py, "sim", "--config", str(config), "--listen", f"udpin:127.0.0.1:{port}",
                 "--gust", "paper", "--autopilot", personality, *param_args,
                 "--realtime", SIM_PRIORITY, *sim_args],
                stderr=world_err, stdout=subprocess.DEVNULL, start_new_session=True,
            )  # fmt: skip
            setup = f"{params.name} loaded" if params is not None else f"{personality} defaults"
            wind = "the gust"
            print(f"sim on udp {port}, daemon socket {sock}; logs in {out}")
        # Own sessions: a Ctrl-C reaches only this process, which then stops the daemon
        # first (it lands) and the simulator last, instead of both at once.
        daemon = subprocess.Popen(
            [*py, "run", "--config", str(config), "--allow-placeholder", "--link", link,
             "--socket", str(sock), "--socket-group", "none", "--log-dir", str(logs),
             "--realtime", DAEMON_PRIORITY],
            stderr=daemon_err, stdout=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        if firmware is not None:
            # ArduCopter SITL starts its vehicle once a client is on its first port: the
            # daemon's. The parameters then go in on a ground station's link of their own.
            # GUIDED_NOGPS: ArduPilot's MOT_PWM_MIN/MAX must be the vehicle's range (the
            # throttle map's), which preflight asks for; the shipped file has the defaults.
            extra: dict[str, tuple[float, int]] = {}
            flies = facts(profile)
            if flies.autopilot == "ardupilot" and flies.attitude_targets:
                v = load_config(config).vehicle
                extra = {"MOT_PWM_MIN": (v.pwm_min_us, PARAM_TYPE_REAL32),
                         "MOT_PWM_MAX": (v.pwm_max_us, PARAM_TYPE_REAL32)}  # fmt: skip
            setup = _load_autopilot_params(firmware, params, extra)
            if mocap is not None:
                setup += ", motion capture from SIH's truth"
        _wait_state(sock, {"ready"}, READY_TIMEOUT_S if sitl else 20.0)
        if live:
            print(_live_said(sock))
        audit = _call(sock, {"cmd": "preflight"})["audit"]
        print(f"preflight ({profile}, {setup}): " + format_audit(audit).splitlines()[-1])
        doc = yaml.safe_load(TRAJECTORY.read_text())
        doc["trajectory"]["duration_s"] = duration_s
        _call(sock, {"cmd": "upload", "trajectory": doc, "source": TRAJECTORY.name})
        log_path = _arm(sock, READY_TIMEOUT_S if sitl else 15.0)
        print("armed; taking off to 1 m")
        _call(sock, {"cmd": "takeoff", "alt_m": 1.0})
        _wait_state(sock, {"hold"}, 15.0)
        start = _call(sock, {"cmd": "start"})
        print(
            f"tracking the paper's circle for {start['duration_s']:.0f} s "
            f"(incl. {start['transfer_s']:.1f} s transfer) in {wind}"
        )
        _wait_state(sock, {"hold"}, start["duration_s"] + 10.0)
        print("landing")
        _call(sock, {"cmd": "land"})
        _wait_state(sock, {"disarmed", "ready", "connected"}, 30.0)
        print("landed and disarmed")
    except KeyboardInterrupt:
        print("interrupted: stopping the daemon (it lands or stops the motors first)")
    except (DemoError, SitlError) as exc:
        print(f"demo failed: {exc}", file=sys.stderr)
        with contextlib.suppress(Exception):
            request_sync(sock, {"cmd": "kill"})
        return 1
    finally:
        if daemon is not None:
            _stop(daemon, 40.0)
        if sim is not None:
            _stop(sim, 5.0)
        if mocap is not None:
            mocap.stop()
        if firmware is not None:
            firmware.stop()
            with contextlib.suppress(OSError):
                world_err.write(firmware.log_path.read_bytes())
        world_err.close()
        daemon_err.close()
    if log_path is None:
        return 1
    flight = read_log(log_path)
    summary = summarize(flight)
    print(f"log: {log_path} ({'complete' if flight.complete else 'cut short'})")
    print(format_summary(summary))
    with contextlib.suppress(RuntimeError):
        from quadctl.tools.plotting import flight_figure

        print(f"figure: {flight_figure(flight, out / 'demo_flight.png')}")
    return 0
