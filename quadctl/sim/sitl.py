"""The real autopilot firmware on this machine: ArduCopter SITL and PX4 SITL with SIH.

What a user with a SITL build does by hand, as code: start the firmware in a scratch
directory with fresh default parameters, load a parameter file onto it the way a ground
station does (one PARAM_SET per line, each confirmed by the autopilot's PARAM_VALUE, as
MAVProxy's ``param load`` and QGroundControl's "Load from file" do), and stop it.

Every SITL runs inside a loopback-only network namespace (``unshare -n``): nothing leaves
the machine and several instances never collide on their fixed ports. ``in_private_netns``
tells whether this process already is in one; ``netns_command`` wraps a command line so
that it runs in a fresh one with its loopback up.

The binaries come from the environment (``QUADCTL_ARDUCOPTER_SITL``: the ``arducopter``
binary; ``QUADCTL_PX4_SITL``: the PX4 build directory holding ``bin/px4`` and ``etc/``),
which ``scripts/test`` and ``scripts/demo`` point at ``../shared/sitl/`` when it exists.

Size: both firmwares' start, parameter protocol and the motion-capture bridge; a module
per firmware would repeat the start and the parameter load.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.mavlink.param_protocol import decode_param, encode_param

MAV = mavlink2
ARDUCOPTER_ENV = "QUADCTL_ARDUCOPTER_SITL"
PX4_ENV = "QUADCTL_PX4_SITL"
AUTOPILOTS = ("ardupilot", "px4")

# ArduCopter SITL's MAVLink ports (TCP servers): SERIAL0 (it waits for a client here
# before the vehicle starts), SERIAL1, SERIAL2. Each is a separate GCS link.
ARDUPILOT_PORTS = (5760, 5762, 5763)
# PX4 SITL instance 0: the onboard link sends to 14540 and listens on 14580; the GCS link
# sends to 14550 and listens on 18570 (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink).
PX4_ONBOARD_URL = "udpin:0.0.0.0:14540"
PX4_GCS_PORTS = (14550, 18570)
# Measured here (shared/sitl/README.md): ArduCopter's EKF is ready ~40 s after start,
# PX4's estimator ~35 s. Each start gets this long before it counts as failed.
READY_TIMEOUT_S = 120.0


class SitlError(RuntimeError):
    """The firmware did not start, or did not answer as a running autopilot does."""


def binary_for(autopilot: str) -> Path | None:
    """The SITL build the environment names for ``autopilot``, or None when it names none
    (or names a path that does not hold one)."""
    value = os.environ.get(ARDUCOPTER_ENV if autopilot == "ardupilot" else PX4_ENV)
    if not value:
        return None
    path = Path(value)
    binary = path if autopilot == "ardupilot" else path / "bin" / "px4"
    return path if binary.is_file() else None


def missing_reason(autopilot: str) -> str:
    """One line that says how to point quadctl at a build of ``autopilot``."""
    if autopilot == "ardupilot":
        return (
            f"no ArduCopter SITL: set {ARDUCOPTER_ENV} to an `arducopter` binary "
            "(ArduPilot: `./waf configure --board sitl && ./waf copter`, build/sitl/bin/arducopter)"
        )
    return (
        f"no PX4 SITL: set {PX4_ENV} to a px4_sitl_default build directory holding bin/px4 "
        "and etc/ (PX4-Autopilot's `make px4_sitl_default`: build/px4_sitl_default)"
    )


# ---- network namespaces -----------------------------------------------------------------


def in_private_netns() -> bool:
    """True when this process's network namespace has no interface but loopback (what
    ``unshare -n`` makes), so nothing it sends can leave the machine."""
    try:
        lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    except OSError:
        return False
    return [line.split(":", 1)[0].strip() for line in lines] == ["lo"]


def netns_command(argv: list[str]) -> list[str]:
    """``argv`` run in a fresh loopback-only network namespace (root or a user namespace
    allowed to make one). Raises SitlError when ``unshare`` or ``ip`` is missing."""
    unshare, ip = shutil.which("unshare"), shutil.which("ip") or "/usr/sbin/ip"
    if unshare is None or not Path(ip).exists():
        raise SitlError("running a SITL needs `unshare` and `ip` (util-linux, iproute2)")
    return [unshare, "-n", "--", "sh", "-c", f'{ip} link set lo up && exec "$@"', "sh", *argv]


# ---- starting and stopping ----------------------------------------------------------------


@dataclass
class Sitl:
    """A running firmware: its process, scratch directory and console log."""

    autopilot: str
    proc: subprocess.Popen[bytes]
    workdir: Path
    log_path: Path
    _log: Any = field(repr=False, default=None)

    @property
    def daemon_url(self) -> str:
        """Where quadctl's daemon connects (the link a companion computer would have)."""
        return f"tcp:127.0.0.1:{ARDUPILOT_PORTS[0]}" if self.autopilot == "ardupilot" else (
            PX4_ONBOARD_URL
        )  # fmt: skip

    @property
    def gcs_url(self) -> str:
        """A second link for a ground station (parameter loads, checks)."""
        if self.autopilot == "ardupilot":
            return f"tcp:127.0.0.1:{ARDUPILOT_PORTS[1]}"
        return f"udpin:127.0.0.1:{PX4_GCS_PORTS[0]}"

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_px4_ready(self, timeout_s: float, meanwhile: Callable[[], object]) -> float:
        """Until PX4's commander says "Ready for takeoff!" (what QGroundControl shows as
        ready; PX4's pre-arm bit judges the current mode, Position, which wants a stick),
        calling ``meanwhile`` between looks (it should take a fraction of a second). Returns
        the seconds waited; SitlError after ``timeout_s``."""
        t0 = time.monotonic()
        while "Ready for takeoff!" not in self.log_text():
            if time.monotonic() - t0 > timeout_s:
                raise SitlError(f"PX4 not ready for take-off within {timeout_s:g} s")
            meanwhile()
        return time.monotonic() - t0

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self._log is not None:
            self._log.close()
            self._log = None


def _wait_tcp(port: int, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SitlError(f"the SITL exited ({proc.returncode}) before it listened on {port}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise SitlError(f"the SITL did not listen on TCP {port} within {timeout_s:g} s")


def _px4_command_links(build: Path, work: Path) -> Path:
    """PX4's start-up script runs its modules as ``px4-NAME`` commands, each a symlink to
    the ``px4`` binary found on PATH beside it (PX4 puts its own directory first). A build
    whose links became plain files (a copy that does not keep symlinks) has none that
    work, so they are made afresh in the scratch directory, and PX4 runs from there."""
    bin_dir = work / "bin"
    bin_dir.mkdir(exist_ok=True)
    px4 = (build / "bin" / "px4").resolve()
    for entry in [px4, *sorted((build / "bin").glob("px4-*"))]:
        if entry.suffix == ".sh":
            continue
        link = bin_dir / entry.name
        if not link.is_symlink():
            link.symlink_to(px4)
    alias = build / "bin" / "px4-alias.sh"
    if alias.is_file() and not (bin_dir / alias.name).exists():
        (bin_dir / alias.name).symlink_to(alias.resolve())
    return bin_dir / "px4"


def start(
    autopilot: str,
    workdir: Path | None = None,
    preset: dict[str, tuple[float, int]] | None = None,
    extra_args: tuple[str, ...] = (),
    defaults: tuple[Path, ...] = (),
    scripts: tuple[Path, ...] = (),
    realtime_priority: int | None = None,
) -> Sitl:
    """Start the firmware with fresh default parameters in ``workdir`` (a new temporary
    directory if None). Must run inside a private network namespace (``netns_command``);
    raises SitlError when the build is missing or the firmware does not come up.

    ``preset`` (PX4): parameters the firmware must boot with (name → (value,
    MAV_PARAM_TYPE)), as on a vehicle set up once and power-cycled: set over the ground
    station's link, saved by PX4, then a second boot. EKF2 switched to external vision
    while it ran sometimes stayed at "vertical velocity unstable" for minutes.

    ``extra_args`` (ArduPilot): more of its command line, e.g. ``("--serial2",
    "udpclient:127.0.0.1:14560")`` for a MAVLink port on UDP beside the TCP ones.

    ``defaults`` (ArduPilot): parameter files the firmware boots with, after the model's own
    (SITL's --defaults takes several): a vehicle whose parameters were loaded and that was
    then rebooted, as SCR_ENABLE and FRAME_TYPE need. ``scripts`` (ArduPilot): Lua scripts
    copied to ``./scripts/`` of its working directory (a board's APM/scripts/).

    ``realtime_priority``: the firmware runs at SCHED_FIFO with it (its threads inherit it),
    as an autopilot on its own board is never held up by the companion's other work; on a
    shared machine without it, a compile beside the firmware pauses its streams and the
    daemon's telemetry timeout fires on a stall a flight controller does not have."""
    if autopilot not in AUTOPILOTS:
        raise SitlError(f"unknown autopilot {autopilot!r}: one of {', '.join(AUTOPILOTS)}")
    if not in_private_netns():
        raise SitlError(
            "refusing to start a SITL in the machine's own network namespace: run it under "
            "`unshare -n` (quadctl.sim.sitl.netns_command)"
        )
    build = binary_for(autopilot)
    if build is None:
        raise SitlError(missing_reason(autopilot))
    work = workdir or Path(tempfile.mkdtemp(prefix=f"quadctl-sitl-{autopilot}-"))
    work.mkdir(parents=True, exist_ok=True)
    log_path = work / "sitl.log"
    log = log_path.open("ab" if preset is None and log_path.exists() else "wb")
    env = dict(os.environ)
    if autopilot == "ardupilot":
        # `--model quad` is the '+' quad; -w wipes stored parameters (fresh defaults);
        # --defaults is the file sim_vehicle.py loads for this model, beside the binary.
        argv = [str(build), "--model", "quad", "--speedup", "1", "-I0", "-w"]
        model_defaults = build.parent / "copter.parm"
        files = [model_defaults, *defaults] if model_defaults.is_file() else list(defaults)
        if files:
            argv += ["--defaults", ",".join(str(f) for f in files)]
        argv += extra_args
        if scripts:
            (work / "scripts").mkdir(exist_ok=True)
            for script in scripts:
                shutil.copy(script, work / "scripts" / script.name)
    else:
        argv = [str(_px4_command_links(build, work)), "-d", str(build / "etc")]
        env |= {
            "PATH": f"{work / 'bin'}:{env.get('PATH', '/usr/bin:/bin')}",
            "PX4_SYS_AUTOSTART": "10040",
            "PX4_SIM_MODEL": "sihsim_quadx",
            "PX4_SIMULATOR": "sihsim",
        }
    proc = subprocess.Popen(
        argv, cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=log,
        stderr=subprocess.STDOUT, start_new_session=True,
        preexec_fn=None if realtime_priority is None else _fifo(realtime_priority),
    )  # fmt: skip
    sitl = Sitl(autopilot, proc, work, log_path, log)
    if realtime_priority is not None and os.sched_getscheduler(proc.pid) != os.SCHED_FIFO:
        log.write(
            f"quadctl: SCHED_FIFO {realtime_priority} refused: the firmware runs at "
            "normal priority, and a busy machine can pause its streams\n".encode()
        )
        log.flush()  # fmt: skip
    try:
        if autopilot == "ardupilot":
            _wait_tcp(ARDUPILOT_PORTS[0], proc, 30.0)
        else:
            deadline = time.monotonic() + 30.0
            while "Startup script returned successfully" not in sitl.log_text():
                if not sitl.alive() or time.monotonic() > deadline:
                    raise SitlError(f"PX4 did not start: {sitl.log_text()[-600:]}")
                time.sleep(0.2)
    except BaseException:
        sitl.stop()
        raise
    if preset and autopilot == "px4":
        try:
            _set_and_save(preset)
        finally:
            sitl.stop()
        return start(autopilot, work, realtime_priority=realtime_priority)
    return sitl


def _fifo(priority: int) -> Callable[[], None]:
    def set_scheduler() -> None:  # in the child, before exec: the firmware starts real-time
        # Without the privilege (a user namespace has no CAP_SYS_NICE where it counts) it
        # starts at normal priority, as daemon.sched.request_fifo does, and start() says so.
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    return set_scheduler


def _set_and_save(preset: dict[str, tuple[float, int]]) -> None:
    url = f"udpin:127.0.0.1:{PX4_GCS_PORTS[0]}"
    result = load_params(url, preset, bytewise=True, timeout_s=30.0)
    if result.unconfirmed:
        raise SitlError(f"PX4 did not confirm {result.unconfirmed}")
    time.sleep(1.0)  # PX4 writes parameters.bson shortly after a change


@contextlib.contextmanager
def running(autopilot: str, workdir: Path | None = None) -> Iterator[Sitl]:
    sitl = start(autopilot, workdir)
    try:
        yield sitl
    finally:
        sitl.stop()


# ---- loading a parameter file, as a ground station does -----------------------------------

# A .parm has no types: MAVProxy sends REAL32 and ArduPilot casts to its own type. PX4's
# .params file gives each type.
PARAM_TYPE_REAL32 = MAV.MAV_PARAM_TYPE_REAL32


@dataclass
class LoadResult:
    """What a parameter load did: each name with the value the autopilot confirmed, and the
    names it never confirmed (absent on this firmware, or lost)."""

    confirmed: dict[str, float]
    unconfirmed: list[str]
    last_seen: dict[str, float] = field(default_factory=dict)  # an unconfirmed name's value


def load_params(
    url: str,
    params: dict[str, tuple[float, int]],
    *,
    system_id: int = 255,
    bytewise: bool = False,
    timeout_s: float = 60.0,
    retries: int = 6,
) -> LoadResult:
    """Send each ``name → (value, MAV_PARAM_TYPE)`` as a PARAM_SET over ``url`` and wait
    for the autopilot's PARAM_VALUE with that value (``set_params``), on a ground station's
    link of its own (MAVProxy's ``param load``). Blocking."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(url, source_system=system_id, source_component=190,
                                      dialect="ardupilotmega")  # fmt: skip
    try:
        if conn.wait_heartbeat(timeout=timeout_s) is None:
            raise SitlError(f"no heartbeat on {url} within {timeout_s:g} s")
        return set_params(conn, params, bytewise=bytewise, retries=retries)
    finally:
        conn.close()


def set_params(
    conn: Any, params: dict[str, tuple[float, int]], *, bytewise: bool, retries: int = 6
) -> LoadResult:
    """PARAM_SET each ``name → (value, MAV_PARAM_TYPE)`` on a pymavlink connection that has
    seen the autopilot's heartbeat, and wait for its PARAM_VALUE with that value (its echo,
    or the answer to a read when the echo was lost), retrying a few times."""
    target = conn.target_system
    confirmed: dict[str, float] = {}
    last_seen: dict[str, float] = {}
    pending = dict(params)
    for attempt in range(retries):
        if not pending:
            break
        for name, (value, ptype) in pending.items():
            if attempt % 2:  # a lost echo, or a set that was lost: read it back
                conn.mav.param_request_read_send(target, 1, name.encode(), -1)
            else:
                conn.mav.param_set_send(target, 1, name.encode(),
                                        encode_param(value, ptype, bytewise), ptype)  # fmt: skip
            time.sleep(0.005)  # a burst a serial link and the firmware's queue take
        deadline = time.monotonic() + 2.0
        while pending and time.monotonic() < deadline:
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is None:
                continue
            name = str(msg.param_id).rstrip("\x00")
            got = decode_param(msg.param_value, msg.param_type, bytewise)
            if name in pending:
                last_seen[name] = got
            if name in pending and abs(got - pending[name][0]) <= 1e-6 * max(1.0, abs(got)):
                confirmed[name] = got
                del pending[name]
    return LoadResult(confirmed, sorted(pending), {k: last_seen[k] for k in pending
                                                     if k in last_seen})  # fmt: skip


# ---- motion capture for PX4 SIH ---------------------------------------------------------

# SIH's display link (px4-rc.mavlink, PX4_SIMULATOR=sihsim): PX4 listens on 19450 and sends
# HIL_STATE_QUATERNION, the simulator's ground truth, to 19410.
PX4_SIH_DISPLAY_URL = "udpin:127.0.0.1:19410"
MOCAP_RATE_HZ = 100.0  # a motion-capture system's usual rate to the autopilot (100-250 Hz)
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial; over a few metres, flat earth is exact enough
# EKF2 told of SIH's own sensors, whatever it fuses (motion capture or SIH's GPS and baro).
PX4_SIH_IMU_PARAMS: dict[str, tuple[float, int]] = {
    # m/s²: PX4 1.15's SIH adds noise of (0.5, 1.7, 1.4) m/s² (body x, y, z) to each 250 Hz
    # accelerometer sample while its motors thrust (sih.cpp reconstruct_sensors_signals;
    # later PX4 turned it off); the flight's sensor_combined shows 0.36 / 1.21 / 1.09. At
    # EKF2's default 0.35 the estimate trusted the body-y axis 3x too much: its north
    # velocity was 7-8 cm/s off the truth at 0.3-3 Hz, and the daemon flew after it.
    "EKF2_ACC_NOISE": (1.0, PARAM_TYPE_REAL32),
}
# PX4's EKF2 set up for external vision as with motion capture (PX4 user guide, "Using
# Vision or Motion Capture Systems"): position and yaw from vision, height from vision,
# GPS, baro and magnetometer not fused. Name → (value, MAV_PARAM_TYPE).
PX4_MOCAP_PARAMS: dict[str, tuple[float, int]] = {
    "EKF2_EV_CTRL": (15.0, MAV.MAV_PARAM_TYPE_INT32),  # hor. pos, vert. pos, velocity, yaw
    "EKF2_HGT_REF": (3.0, MAV.MAV_PARAM_TYPE_INT32),  # 3 = vision
    "EKF2_GPS_CTRL": (0.0, MAV.MAV_PARAM_TYPE_INT32),
    "EKF2_BARO_CTRL": (0.0, MAV.MAV_PARAM_TYPE_INT32),
    "EKF2_MAG_TYPE": (5.0, MAV.MAV_PARAM_TYPE_INT32),  # 5 = none: yaw from vision
    "EKF2_EV_NOISE_MD": (1.0, MAV.MAV_PARAM_TYPE_INT32),  # the noise below, not the message's
    "EKF2_EVP_NOISE": (0.01, PARAM_TYPE_REAL32),  # m
    # m/s: the bridge's body-frame velocity is SIH's truth in whole cm/s, 0.56 cm/s from the
    # truth (ulog, 3 flights). Fused at all: without velocity, EKF2's velocity sometimes
    # diverged before the first vision fix and every position was then rejected.
    "EKF2_EVV_NOISE": (0.01, PARAM_TYPE_REAL32),
    **PX4_SIH_IMU_PARAMS,
    "EKF2_EVA_NOISE": (0.02, PARAM_TYPE_REAL32),  # rad
    "EKF2_EV_DELAY": (5.0, PARAM_TYPE_REAL32),  # ms: the bridge's latency (loopback, no queue)
    # What LOCAL_POSITION_NED carries is EKF2's output predictor: its state at the delayed
    # horizon, EKF2_DELAY_MAX behind, carried to now on the raw IMU and pulled to the
    # estimate with time constants EKF2_TAU_VEL/POS. With SIH's noisy IMU that carry was the
    # error: at the defaults (200 ms, 0.25 s) the horizon's state was 1.1 cm/s and 0.3 cm
    # from the truth, the output 7.8 cm/s and 2.6 cm (ulog, north). The vision sample is 5 ms
    # old, so a 20 ms horizon holds it; PX4 raises EKF2_DELAY_MAX to the largest
    # EKF2_*_DELAY, fused or not (seen: 40 -> 110 by EKF2_GPS_DELAY, 20 -> 100 by
    # EKF2_ASP_DELAY), so the unused sensors' delays go to 0. Tracking, 40 s circles: 3.1 cm
    # with the horizon alone, 1.5 cm with the time constants too (4.2 cm before).
    "EKF2_DELAY_MAX": (20.0, PARAM_TYPE_REAL32),  # ms
    "EKF2_GPS_DELAY": (0.0, PARAM_TYPE_REAL32),  # ms: GPS not fused (EKF2_GPS_CTRL 0)
    "EKF2_ASP_DELAY": (0.0, PARAM_TYPE_REAL32),  # ms: no airspeed sensor
    "EKF2_OF_DELAY": (0.0, PARAM_TYPE_REAL32),  # ms: no optical flow
    "EKF2_TAU_VEL": (0.03, PARAM_TYPE_REAL32),  # s (PX4 gives no minimum; 0.1 flew 1.7-2.3 cm)
    "EKF2_TAU_POS": (0.1, PARAM_TYPE_REAL32),  # s: PX4's minimum
}


class MocapBridge:
    """A motion-capture system for PX4 SIH, as in a lab: the simulator's ground truth
    (HIL_STATE_QUATERNION on SIH's display link, asked at twice the mocap rate; PX4 gives
    ~120 Hz) sent back to PX4 as ODOMETRY (estimator type VISION) at ``MOCAP_RATE_HZ``, in
    a local NED frame whose origin is the first truth sample. PX4's EKF2 fuses it with
    ``PX4_MOCAP_PARAMS``; SIH's own GPS and baro wander by a metre at rest, a
    motion-capture estimate by millimetres.

    ``truth`` keeps (monotonic s, north, east, down) of every sample, for an independent
    measure of the flight. A thread; ``start``/``stop``."""

    def __init__(self, url: str = PX4_SIH_DISPLAY_URL) -> None:
        self.url = url
        self.truth: list[tuple[float, float, float, float]] = []
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._origin: tuple[float, float, float] | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="mocap", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def ned_m(self, lat_e7: int, lon_e7: int, alt_mm: int) -> tuple[float, float, float]:
        lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
        if self._origin is None:
            self._origin = (lat, lon, alt)
        lat0, lon0, alt0 = self._origin
        north = math.radians(lat - lat0) * EARTH_RADIUS_M
        east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return north, east, alt0 - alt

    def _run(self) -> None:
        from pymavlink import mavutil

        from quadctl.core.frames import rotation_from_quat

        conn = mavutil.mavlink_connection(self.url, source_system=255, source_component=197,
                                          dialect="ardupilotmega")  # fmt: skip
        try:
            period_s, last_sent, last_asked = 1.0 / MOCAP_RATE_HZ, 0.0, -math.inf
            while not self._stop.is_set():
                msg = conn.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=0.5)
                if msg is None:
                    continue
                now = time.monotonic()
                if now - last_asked > 2.0:  # truth at twice the mocap rate (SIH sends 25 Hz
                    last_asked = now  # unless asked; asked again in case PX4 restarted)
                    conn.mav.command_long_send(
                        msg.get_srcSystem(), 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        MAV.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, int(0.5e6 * period_s),
                        0, 0, 0, 0, 0,
                    )  # fmt: skip
                north, east, down = self.ned_m(msg.lat, msg.lon, msg.alt)
                self.truth.append((now, north, east, down))
                if now - last_sent < 0.9 * period_s:
                    continue
                last_sent = now
                # PX4 takes the velocity of an ODOMETRY in the body frame only, and feeds
                # EKF2 from the VISION estimator type (MOCAP goes to another topic that
                # EKF2 does not read): mavlink_receiver.cpp handle_message_odometry.
                q = tuple(float(c) for c in msg.attitude_quaternion)  # body FRD → NED
                v_ned = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)  # cm/s
                r = rotation_from_quat(q)  # type: ignore[arg-type]
                v_body = [sum(r[j][i] * v_ned[j] for j in range(3)) for i in range(3)]  # Rᵀ v
                nan = float("nan")
                conn.mav.odometry_send(
                    msg.time_usec, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_BODY_FRD,
                    north, east, down, list(q), *v_body, nan, nan, nan,
                    [nan] * 21, [nan] * 21, 0, MAV.MAV_ESTIMATOR_TYPE_VISION, 100,
                )  # fmt: skip
                self.sent += 1
        finally:
            conn.close()
