"""One real-firmware session: a SITL, the daemon on it and the operator's CLI, all inside
one loopback-only network namespace (this script is what the tier runs under
``unshare -n``; ``conftest.py`` starts it and reads its report).

    python tests/sitl/session.py --group ardupilot-passthrough --out DIR

starts the firmware once, loads the profile's shipped parameter file over a ground
station's link (PARAM_SET by PARAM_SET, as MAVProxy's ``param load``), starts
``quadctl run`` on the companion's link and then runs the group's steps through the real
CLI (``quadctl preflight``, ``arm``, ``takeoff``, ``start``, ``land``): the setup mistakes
first (each set on the firmware, checked, and put back), then one flight of the paper's
circle. Everything it saw goes to ``DIR/report.json``: each CLI call with its exit code
and output, the firmware's STATUSTEXTs, the flight log's path. The tests judge it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import sysconfig
import time
import traceback
from pathlib import Path
from typing import Any

import yaml
from pymavlink import mavutil

from quadctl.autopilot.failover import SCRIPT_PATH
from quadctl.autopilot.parm import load_param_file
from quadctl.sim import sitl
from tests.sitl.cutlink import CutLink
from tests.sitl.observer import Track

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"
TRAJECTORY = CONFIG / "trajectories" / "paper_circle.yaml"
CIRCLE_S = 20.0  # half the paper's 40 s circle: the tier's wall time, one full lap at half speed

# group → (autopilot, vehicle config, output profile, daemon system id, parameter file)
GROUPS: dict[str, tuple[str, Path, str, int, Path | None]] = {
    "ardupilot-passthrough": (
        "ardupilot", CONFIG / "sitl" / "arducopter-quad.yaml", "ardupilot-passthrough", 255,
        CONFIG / "ardupilot" / "quadctl-passthrough.parm",
    ),
    "px4-offboard": (
        "px4", CONFIG / "sitl" / "px4-sih-quadx.yaml", "px4-offboard", 1,
        CONFIG / "px4" / "quadctl-offboard.params",
    ),
    "ardupilot-guided": (
        "ardupilot", CONFIG / "sitl" / "arducopter-quad.yaml", "ardupilot-guided", 255,
        CONFIG / "ardupilot" / "quadctl-guided.parm",
    ),
}  # fmt: skip
# What a user sets on top of the shipped file because preflight asks for it: the vehicle's
# own PWM range (SITL's motors reach full thrust at 1950 us) and frame (SITL's quad is a
# '+', the shipped file's an X). ArduPilot boots with them (a frame takes a reboot).
VEHICLE_PARAMS = {"MOT_PWM_MAX": 1950.0, "FRAME_TYPE": 0.0}
EXTRA_PARAMS: dict[str, dict[str, float]] = {
    "ardupilot-guided": VEHICLE_PARAMS,
    "ardupilot-passthrough": VEHICLE_PARAMS,
}

# The groups that fly the circle: all three. (px4-offboard flies on motion capture:
# sitl.MocapBridge; on SIH's own GPS and baro its estimate wanders by a metre at rest.)
FLYING_GROUPS = {"ardupilot-passthrough", "ardupilot-guided", "px4-offboard"}

# The setup mistakes, each as the parameters that make it on top of the shipped file:
# (name, {param: value}, the finding preflight must name).
ARDUPILOT_MISTAKES: list[tuple[str, dict[str, float], str]] = [
    # The old README: motors on RCIN1..4 (the pilot's sticks), no Motor1..4 outputs.
    ("old-readme-setup", {"SERVO1_FUNCTION": 51, "SERVO2_FUNCTION": 52, "SERVO3_FUNCTION": 53,
                          "SERVO4_FUNCTION": 54, "SERVO5_FUNCTION": 0, "SERVO6_FUNCTION": 0,
                          "SERVO7_FUNCTION": 0, "SERVO8_FUNCTION": 0}, "SERVO1_FUNCTION"),
    # The set-up before the failover: ESCs on RCIN9..12 (50 Hz, blind to arming), Motor1..4
    # on outputs with nothing plugged in.
    ("escs-on-rc-passthrough", {"SERVO1_FUNCTION": 59, "SERVO2_FUNCTION": 60,
                                "SERVO3_FUNCTION": 61, "SERVO4_FUNCTION": 62,
                                "SERVO5_FUNCTION": 33, "SERVO6_FUNCTION": 34,
                                "SERVO7_FUNCTION": 35, "SERVO8_FUNCTION": 36}, "SERVO1_FUNCTION"),
    ("overrides-not-ignored", {"RC_OPTIONS": 32}, "RC_OPTIONS"),
    # (SCR_ENABLE 0 is not set here: on the running firmware it stops the script, "Scripting:
    # stopped", and 1 again brings it back only if ArduPilot's 1 Hz check saw the 0 after the
    # stop; tests/test_ardupilot_setup.py has the audit's rule.)
    ("gcs-sysid-wrong", {"MAV_GCS_SYSID": 254}, "MAV_GCS_SYSID"),
]  # fmt: skip
# PX4's: the offboard-loss failsafe too late, one that waits for a pilot, or one that stops
# the motors in the air.
PX4_MISTAKES: list[tuple[str, dict[str, float], str]] = [
    ("offboard-loss-time-5s", {"COM_OF_LOSS_T": 5.0}, "COM_OF_LOSS_T"),
    ("offboard-loss-position", {"COM_OBL_RC_ACT": 0}, "COM_OBL_RC_ACT"),
    ("offboard-loss-terminates", {"COM_OBL_RC_ACT": 6}, "COM_OBL_RC_ACT"),
    ("thrust-model-on", {"THR_MDL_FAC": 0.3}, "THR_MDL_FAC"),
]
# MAV_PARAM_TYPE of the PX4 parameters set above (PX4 refuses a PARAM_SET of another type).
PX4_TYPES = {"COM_OBL_RC_ACT": 6}


# SERVO_OUTPUT_RAW on the ground station's link with --outputs: what the firmware itself
# sent its motors (the attitude-target profiles' pulse widths are not in the daemon's log).
OUTPUTS_INTERVAL_US = 20_000  # 50 Hz
# The observer's streams on the ground station's link (observer.Track), 25 Hz each.
OBSERVER_INTERVAL_US = 40_000
# The motor test (Session.motor_test): each motor this long, its outputs read at 20 Hz.
MOTOR_TEST_S = 1.0
MOTOR_TEST_INTERVAL_US = 50_000

# The fault flights after the circle: the paper's circle again, and the fault this long
# after `quadctl start` (the transfer, then the circle at speed, at 1 m). "kill": SIGKILL,
# and a new daemon RESTART_S later as systemd's Restart=on-failure / RestartSec=2s starts
# it, against the vehicle in the autopilot's failover; "stop": SIGSTOP for FREEZE_S, then
# SIGCONT; "cut": the link between daemon and firmware stops carrying anything (cutlink).
FAULTS = ("kill", "stop", "cut")
FAULT_AFTER_S = 6.0
REST_SAMPLE_S = 0.5  # the estimate at rest before an arm: its mean over this long
RESTART_S = 2.0
FREEZE_S = 2.0
# From the fault until the firmware disarms: its landing (15 s at most) and disarm (10 s).
FAULT_OBSERVE_S = 40.0
# Watched on after the disarm: nothing arms it again (a daemon that would re-arm, or send
# anything, does so within its first ticks).
AFTER_DISARM_S = 2.0
# The restarted daemon's link (cutlink.CutLink): ArduCopter SITL's first TCP port again;
# PX4's onboard link, the daemon behind it on another UDP port.
# The firmware at SCHED_FIFO above the daemon's 50 (its --realtime, as the systemd unit runs
# it): on a vehicle the autopilot is a board of its own that the companion's load never
# holds up; here, at normal priority, the rest of the suite beside the tier paused its
# streams past the shipped 0.1 s telemetry timeout.
FIRMWARE_REALTIME_PRIORITY = 60
CUT_LINK = {"ardupilot": ("tcp", 5770, 5760, None), "px4": ("udp", 14540, None, 14541)}
# A pilot's ground station beside the daemon (--mavproxy, Session.start_mavproxy): MAVProxy
# with its defaults (system 255, quadctl's own on ArduPilot) on ArduCopter SITL's third port,
# SERIAL2, as a second telemetry radio would be, from before the first flight to the end.
MAVPROXY_URL = f"tcp:127.0.0.1:{sitl.ARDUPILOT_PORTS[2]}"


class Session:
    def __init__(
        self,
        group: str,
        out: Path,
        extra: dict[str, float] | None = None,
        mistakes: bool = True,
        outputs: bool = False,
        telemetry_timeout_s: float | None = None,
        faults: tuple[str, ...] = FAULTS,
        circle_s: float = CIRCLE_S,
        tree: Path | None = None,
        gps: bool = False,
        mavproxy: bool = False,
    ) -> None:
        self.group = group
        self.with_mavproxy = mavproxy
        self.gps = gps  # PX4: SIH's own GPS and barometer, as outdoors (no motion capture)
        self.faults = faults
        self.circle_s = circle_s
        # Another checkout's daemon, CLI, config and parameter files, flown and watched by
        # this session (bench_sitl.py --tree: the same flight and observer on older code).
        self.tree = tree
        # The venv's editable install of this tree finds `quadctl` before any PYTHONPATH; a
        # Python without its site hooks (-S), the venv's packages on its path and the other
        # tree as its working directory (the first place -m looks) does not.
        self.env = None
        self.python = [sys.executable]
        if tree is not None:
            packages = sysconfig.get_paths()["purelib"]
            self.env = dict(os.environ, PYTHONPATH=f"{tree}{os.pathsep}{packages}")
            self.python = [sys.executable, "-S"]
        self.out = out
        self.extra = extra or {}  # firmware parameters set after the shipped file (--set)
        self.with_mistakes = mistakes
        self.outputs = outputs
        (self.autopilot, base_config, self.profile, self.system_id, self.params_file) = GROUPS[
            group
        ]
        if tree is not None:
            base_config = tree / base_config.relative_to(REPO)
            if self.params_file is not None:
                self.params_file = tree / self.params_file.relative_to(REPO)
        self.report: dict[str, Any] = {"group": group, "steps": [], "statustexts": [],
                                       "set": self.extra, "outputs": []}  # fmt: skip
        self.sock = out / "control.sock"
        self.logs = out / "logs"
        doc = yaml.safe_load(base_config.read_text())
        doc["daemon"]["link"]["profile"] = self.profile
        doc["daemon"]["link"]["system_id"] = self.system_id
        if telemetry_timeout_s is not None:  # the tier flies the config's (the shipped 0.1 s)
            doc["daemon"]["failsafe"]["telemetry_timeout_s"] = telemetry_timeout_s
        self.config = out / "config.yaml"
        self.config.write_text(yaml.safe_dump(doc, sort_keys=False))
        self.firmware: sitl.Sitl | None = None
        self.mocap: sitl.MocapBridge | None = None
        self.daemon: subprocess.Popen[bytes] | None = None
        self.gcs: Any = None
        self.track: Track | None = None  # recorded while set (drain_gcs)
        self.motor_outputs: list[list[int]] | None = None  # SERVO_OUTPUT_RAW while set
        self.link: CutLink | None = None  # the restarted daemon's, from the kill flight on
        self.mavproxy: subprocess.Popen[bytes] | None = None

    # ---- processes -------------------------------------------------------------------

    def start_daemon(self, url: str | None = None) -> None:
        self.daemon_err = (self.out / "daemon.log").open("ab")
        assert self.firmware is not None
        self.daemon = subprocess.Popen(
            [*self.python, "-m", "quadctl.cli", "run", "--config", str(self.config),
             "--link", url or self.firmware.daemon_url, "--socket", str(self.sock),
             "--socket-group", "none", "--log-dir", str(self.logs), "--realtime", "50"],
            stdout=subprocess.DEVNULL, stderr=self.daemon_err, start_new_session=True, env=self.env,
            cwd=self.tree,
        )  # fmt: skip

    def start_mavproxy(self) -> None:
        """MAVProxy, a real ground station, connected beside the daemon with its default
        modules and ids (it fetches the parameters, asks for its streams, heartbeats as
        system 255): what it prints goes to ``mavproxy.log``."""
        exe = Path(sys.executable).with_name("mavproxy.py")
        state = self.out / "mavproxy"
        state.mkdir(exist_ok=True)
        self.mavproxy_log = (self.out / "mavproxy.log").open("wb")
        self.mavproxy = subprocess.Popen(
            [str(exe), f"--master={MAVPROXY_URL}", "--non-interactive",
             f"--state-basedir={state}"],
            stdin=subprocess.DEVNULL, stdout=self.mavproxy_log, stderr=subprocess.STDOUT,
            cwd=state, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip

    def stop_mavproxy(self) -> None:
        """The ground station's end: whether it ran the whole session, and what it saw."""
        if self.mavproxy is None:
            return
        alive = self.mavproxy.poll() is None
        self.mavproxy.kill()
        self.mavproxy.wait()
        self.mavproxy_log.close()
        text = (self.out / "mavproxy.log").read_text(errors="replace")
        self.report["mavproxy"] = {"alive_at_end": alive, "log": text}
        self.mavproxy = None

    def stop_daemon(self) -> int | None:
        if self.daemon is None:
            return None
        if self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            try:
                self.daemon.wait(40)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
                self.daemon.wait()
        code = self.daemon.returncode
        self.daemon_err.close()
        self.daemon = None
        return code

    def cli(self, *args: str, timeout_s: float = 60.0, drain: bool = False) -> dict[str, Any]:
        """One real ``quadctl`` call on the control socket: its exit code and output. With
        ``drain`` the ground station's link is read while it runs (a long call: left
        unread for ~10 s, that socket dropped most of what PX4 sent meanwhile)."""
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [*self.python, "-m", "quadctl.cli", *args, "--socket", str(self.sock)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=self.env,
            cwd=self.tree,
        )  # fmt: skip
        if drain:
            self.observe(timeout_s, until=lambda: proc.poll() is not None)
        try:  # as subprocess.run's timeout: the whole call, then killed and reaped
            out, err = proc.communicate(timeout=max(0.1, timeout_s - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise
        step = {"cli": list(args), "rc": proc.returncode, "stdout": out, "stderr": err,
                "s": round(time.monotonic() - t0, 2)}  # fmt: skip
        self.report["steps"].append(step)
        self.save()
        return step

    def status(self) -> dict[str, Any]:
        proc = subprocess.run(
            [*self.python, "-m", "quadctl.cli", "status", "--json", "--socket", str(self.sock)],
            capture_output=True, text=True, timeout=20, env=self.env, cwd=self.tree,
        )  # fmt: skip
        if proc.returncode != 0 or not proc.stdout.strip():
            return {}
        return dict(json.loads(proc.stdout.strip().splitlines()[-1]))

    def wait_state(self, states: set[str], timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        last: dict[str, Any] = {}
        while time.monotonic() < deadline:
            last = self.status() or last
            if last.get("state") in states:
                return last
            self.drain_gcs()
            time.sleep(0.2)
        raise TimeoutError(f"no state in {sorted(states)} within {timeout_s:g} s: {last}")

    # ---- the ground station's link ---------------------------------------------------

    def open_gcs(self) -> None:
        assert self.firmware is not None
        self.gcs = mavutil.mavlink_connection(
            self.firmware.gcs_url, source_system=255, source_component=190,
            dialect="ardupilotmega",
        )  # fmt: skip
        if self.gcs.wait_heartbeat(timeout=60) is None:
            raise sitl.SitlError("no heartbeat on the ground station's link")
        # SYS_STATUS (its pre-arm health bit) at 2 Hz on this link, whatever its stream rates.
        self.gcs.mav.command_long_send(
            self.gcs.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavutil.mavlink.MAVLINK_MSG_ID_SYS_STATUS, 500_000, 0, 0, 0, 0, 0,
        )  # fmt: skip
        if self.outputs:
            self.gcs.mav.command_long_send(
                self.gcs.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mavutil.mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, OUTPUTS_INTERVAL_US, 0, 0, 0, 0, 0,
            )  # fmt: skip
        for msg_id, interval_us in (
            (mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, OBSERVER_INTERVAL_US),
            (mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, OBSERVER_INTERVAL_US),
            (mavutil.mavlink.MAVLINK_MSG_ID_HEARTBEAT, 250_000),  # ArduPilot; PX4 keeps 1 Hz
        ):
            self.gcs.mav.command_long_send(
                self.gcs.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, interval_us, 0, 0, 0, 0, 0,
            )  # fmt: skip

    def drain_gcs(self) -> dict[str, Any]:
        """Read what the GCS link holds; STATUSTEXTs to the report; the latest SYS_STATUS."""
        latest: dict[str, Any] = {}
        while (msg := self.gcs.recv_match(blocking=False)) is not None:
            kind = msg.get_type()
            if self.track is not None:
                self.track.record(msg, time.monotonic())
            if kind == "LOCAL_POSITION_NED":
                latest["position"] = msg
            if kind == "STATUSTEXT":
                self.report["statustexts"].append([round(time.monotonic(), 2), msg.text])
            elif kind == "SYS_STATUS":
                latest["sys_status"] = msg
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                status = int(msg.system_status)
                seen = self.report.setdefault("system_status", [])
                if not seen or seen[-1][1] != status:  # MAV_STATE changes, with when
                    seen.append([round(time.monotonic(), 2), status])
            elif kind == "SERVO_OUTPUT_RAW":
                row = [msg.time_usec, msg.servo1_raw, msg.servo2_raw, msg.servo3_raw,
                       msg.servo4_raw]  # fmt: skip
                if self.outputs:
                    self.report["outputs"].append(row)
                if self.motor_outputs is not None:
                    self.motor_outputs.append(row)
        return latest

    def set_params(self, values: dict[str, float]) -> dict[str, float]:
        """PARAM_SETs on the GCS link, each confirmed by the firmware's PARAM_VALUE."""
        typed = {k: (float(v), PX4_TYPES.get(k, sitl.PARAM_TYPE_REAL32)) for k, v in values.items()}
        result = sitl.set_params(self.gcs, typed, bytewise=self.autopilot == "px4")
        if result.unconfirmed:
            raise sitl.SitlError(
                f"the firmware did not confirm {result.unconfirmed} (it has {result.last_seen}; "
                f"asked {values})"
            )
        return result.confirmed

    def wait_prearm_ok(self, timeout_s: float) -> float:
        """Until the firmware reports its pre-arm checks passing (SYS_STATUS health bit
        MAV_SYS_STATUS_PREARM_CHECK, which ArduPilot and PX4 set): what a pilot waits for
        before arming. Returns the seconds waited."""
        bit = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        t0 = time.monotonic()
        if self.autopilot == "px4":
            assert self.firmware is not None

            def meanwhile() -> None:
                self.drain_gcs()
                time.sleep(0.5)

            return self.firmware.wait_px4_ready(timeout_s, meanwhile)
        while time.monotonic() - t0 < timeout_s:
            msg = self.gcs.recv_match(type=["SYS_STATUS", "STATUSTEXT"], blocking=True, timeout=1)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.report["statustexts"].append([round(time.monotonic(), 2), msg.text])
            elif (
                msg.onboard_control_sensors_present & bit
                and msg.onboard_control_sensors_health & bit
            ):
                return time.monotonic() - t0
        raise TimeoutError(f"pre-arm checks did not pass within {timeout_s:g} s")

    def save(self) -> None:
        (self.out / "report.json").write_text(json.dumps(self.report, indent=1))

    # ---- the group -------------------------------------------------------------------

    def run(self) -> None:
        t_start = time.monotonic()
        preset = None
        if self.autopilot == "px4" and not self.gps:
            # The vehicle's estimator as in a motion-capture lab (sitl.MocapBridge), set
            # before the boot: SIH's own GPS and baro let PX4's estimate wander by a metre.
            self.mocap = sitl.MocapBridge()
            self.mocap.start()
            preset = sitl.PX4_MOCAP_PARAMS
        elif self.autopilot == "px4":
            preset = sitl.PX4_SIH_IMU_PARAMS  # EKF2 on SIH's GPS and baro, told of its IMU
        boot: tuple[Path, ...] = ()
        if self.autopilot == "ardupilot" and self.params_file is not None:
            # The vehicle as its owner set it up: the shipped file and the vehicle's own
            # lines loaded, the script on the SD card, then a reboot (SCR_ENABLE, FRAME_TYPE).
            own = self.out / "vehicle.parm"
            own.write_text(
                "".join(f"{k} {v:g}\n" for k, v in EXTRA_PARAMS.get(self.group, {}).items())
            )
            boot = (self.params_file, own)
        script = SCRIPT_PATH if self.tree is None else self.tree / SCRIPT_PATH.relative_to(REPO)
        scripts = (script,) if self.autopilot == "ardupilot" and script.exists() else ()
        self.firmware = sitl.start(
            self.autopilot, self.out / "firmware", preset, defaults=boot, scripts=scripts,
            realtime_priority=FIRMWARE_REALTIME_PRIORITY,
        )  # fmt: skip
        self.report["firmware_log"] = str(self.firmware.log_path)
        self.start_daemon()  # ArduCopter SITL starts the vehicle once its first port has a client
        shipped = load_param_file(self.params_file) if self.params_file else {}
        shipped |= {
            k: (v, sitl.PARAM_TYPE_REAL32)
            for k, v in (EXTRA_PARAMS.get(self.group, {}) | self.extra).items()
        }
        loaded = sitl.load_params(self.firmware.gcs_url, shipped, bytewise=self.autopilot == "px4")
        self.report["param_load"] = {
            "confirmed": loaded.confirmed,
            "unconfirmed": loaded.unconfirmed,
        }
        self.open_gcs()
        self.wait_state({"ready"}, sitl.READY_TIMEOUT_S)
        self.report["ready_s"] = round(time.monotonic() - t_start, 1)
        defaults = {k: v for k, (v, _) in shipped.items()}
        if not self.with_mistakes:
            pass
        elif self.group == "ardupilot-passthrough":
            self.mistakes(ARDUPILOT_MISTAKES, defaults)
        elif self.autopilot == "px4":
            self.mistakes(PX4_MISTAKES, defaults | {"THR_MDL_FAC": 0.0})
        self.report["prearm_wait_s"] = round(self.wait_prearm_ok(sitl.READY_TIMEOUT_S), 1)
        self.motor_test()
        if self.with_mavproxy:
            self.start_mavproxy()
        if self.group in FLYING_GROUPS:
            self.fly()
            for fault in self.faults:
                self.fault_flight(fault)
        else:
            self.arm_and_disarm()
        self.report["daemon_exit"] = self.stop_daemon()
        self.stop_mavproxy()
        if self.mocap is not None:
            self.mocap.stop()
            # ground truth (monotonic s, north, east, down), for an independent measure
            self.report["truth"] = self.mocap.truth[::4]
            self.report["mocap_sent"] = self.mocap.sent
        self.report["wall_s"] = round(time.monotonic() - t_start, 1)
        self.save()

    def mistakes(
        self, cases: list[tuple[str, dict[str, float], str]], shipped: dict[str, float]
    ) -> None:
        results = []
        for name, bad, finding in cases:
            before = self.set_params(bad)
            # What the test asks is the audit's finding, which needs the autopilot heard:
            # PX4 SIH keeps its clock in lockstep with its simulation, so on a busy machine
            # its streams (heartbeat included) can pause for seconds.
            self.wait_state({"ready"}, sitl.READY_TIMEOUT_S)
            pre = self.cli("preflight")
            arm = self.cli("arm")
            restore = {k: shipped.get(k, 0.0) for k in bad}
            self.set_params(restore)
            results.append({"name": name, "set": before, "finding": finding,
                            "preflight": pre, "arm": arm})  # fmt: skip
        self.report["mistakes"] = results
        self.save()

    def motor_test(self) -> None:
        """`quadctl motor-test --props-off` on the vehicle at rest, the firmware's own motor
        outputs (SERVO_OUTPUT_RAW, 20 Hz) read on the ground station's link meanwhile."""
        self.wait_state({"ready"}, sitl.READY_TIMEOUT_S)
        servo = mavutil.mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
        asked = OUTPUTS_INTERVAL_US if self.outputs else MOTOR_TEST_INTERVAL_US
        self.gcs.mav.command_long_send(
            self.gcs.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            servo, asked, 0, 0, 0, 0, 0,
        )  # fmt: skip
        self.drain_gcs()
        self.motor_outputs = []
        step = self.cli("motor-test", "--props-off", "--seconds", f"{MOTOR_TEST_S:g}", drain=True)
        self.observe(0.5)  # the last outputs, after the last motor stopped
        self.report["motor_test"] = {"cli": step, "outputs": self.motor_outputs}
        self.motor_outputs = None
        if not self.outputs:  # back to the link's default rate
            self.gcs.mav.command_long_send(
                self.gcs.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                servo, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        self.save()

    def arm_and_disarm(self) -> None:
        """Preflight, one arm (the profile's mode entered first), then a disarm on the ground:
        a group whose flight on this firmware is not yet right (see FLYING_GROUPS)."""
        flight: dict[str, Any] = {}
        self.report["flight"] = flight
        flight["preflight"] = self.cli("preflight")
        flight["arm"] = self.cli("arm")
        if flight["arm"]["rc"] == 0:
            flight["armed_status"] = self.status()
            flight["disarm"] = self.cli("disarm")
            flight["end"] = self.wait_state({"disarmed", "ready", "connected"}, 20)

    def fly(self) -> None:
        doc = yaml.safe_load(TRAJECTORY.read_text())
        doc["trajectory"]["duration_s"] = self.circle_s
        circle = self.out / "circle.yaml"
        circle.write_text(yaml.safe_dump(doc, sort_keys=False))
        flight: dict[str, Any] = {}
        self.report["flight"] = flight
        self.wait_state({"ready"}, sitl.READY_TIMEOUT_S)  # as in mistakes()
        flight["preflight"] = self.cli("preflight")
        flight["upload"] = self.cli("upload", str(circle))
        self.track = Track()  # the observer's view of the whole flight (observer.path_rms_m)
        flight["rest_ned_m"] = self.resting_ned_m()
        flight["arm"] = self.cli("arm")
        if flight["arm"]["rc"] != 0:
            return
        flight["log"] = json.loads(self.cli("status", "--json")["stdout"].splitlines()[-1]).get(
            "log"
        )
        flight["armed_status"] = self.status()
        flight["t_takeoff"] = time.monotonic()
        flight["takeoff"] = self.cli("takeoff", "--alt", "1")
        self.wait_state({"hold", "failsafe", "disarmed"}, 30)
        flight["start"] = self.cli("start")
        self.wait_state({"hold", "failsafe", "disarmed"}, self.circle_s + 20)
        flight["land"] = self.cli("land")
        flight["end"] = self.wait_state({"disarmed", "ready", "connected"}, 40)
        self.drain_gcs()
        flight["track"] = self.track.as_json()
        self.track = None

    # ---- the fault flights ---------------------------------------------------------------

    def observe(self, seconds: float, until: Any = None) -> None:
        """Read the ground station's link for ``seconds`` (or until ``until()`` holds)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.drain_gcs()
            if until is not None and until():
                return
            time.sleep(0.02)

    def resting_ned_m(self, timeout_s: float = 30.0) -> list[float]:
        """The estimate's (north, east, down) where the vehicle rests now: the mean of the
        first REST_SAMPLE_S of LOCAL_POSITION_NED from now (waited for, up to ``timeout_s``)."""
        assert self.track is not None
        t = time.monotonic()
        track = self.track
        self.observe(
            timeout_s, until=lambda: bool(track.pos) and track.pos[-1][0] >= t + REST_SAMPLE_S
        )
        recent = [p[1:4] for p in track.pos if t <= p[0] <= t + REST_SAMPLE_S]
        if not recent:
            raise sitl.SitlError(
                f"no LOCAL_POSITION_NED on the ground station's link for {timeout_s:g} s"
            )
        return [sum(c) / len(recent) for c in zip(*recent, strict=True)]

    def fault_flight(self, fault: str) -> None:
        """The paper's circle at 1 m, ``fault`` mid-circle, and what the autopilot did then,
        seen from its other link (observer.Track), until it disarmed and a while after."""
        rec: dict[str, Any] = {"fault": fault, "states": []}
        self.report.setdefault("faults", []).append(rec)
        self.track = Track()
        self.wait_state({"ready"}, 120)
        rec["rest_ned_m"] = self.resting_ned_m()
        rec["ground_down_m"] = rec["rest_ned_m"][2]
        rec["arm"] = self.cli("arm")
        if rec["arm"]["rc"] != 0:
            raise sitl.SitlError(f"{fault} flight: arm refused: {rec['arm']['stderr']}")
        rec["takeoff"] = self.cli("takeoff", "--alt", "1")
        self.wait_state({"hold", "failsafe", "autopilot", "disarmed"}, 30)
        # the daemon's failsafe record before the fault (it keeps its last one, flight to flight)
        rec["failsafe_before"] = (self.status() or {}).get("failsafe")
        rec["start"] = self.cli("start")
        self.observe(FAULT_AFTER_S)
        assert self.daemon is not None
        pid = self.daemon.pid
        rec["t_fault"] = t_fault = time.monotonic()
        if fault == "kill":
            os.killpg(pid, signal.SIGKILL)
            self.daemon.wait()
            self.daemon_err.close()
            self.daemon = None
            kind, port, upstream, daemon_port = CUT_LINK[self.autopilot]
            self.link = CutLink(kind, port, upstream, daemon_port)
            self.observe(RESTART_S - (time.monotonic() - t_fault))
            self.start_daemon(self.link.daemon_url)  # what systemd does, RestartSec later
            rec["restarted_s"] = round(time.monotonic() - t_fault, 2)
        elif fault == "stop":
            os.killpg(pid, signal.SIGSTOP)
            self.observe(FREEZE_S)
            os.killpg(pid, signal.SIGCONT)
            rec["resumed_s"] = round(time.monotonic() - t_fault, 2)
        elif fault == "cut":
            assert self.link is not None, "the cut flight follows the kill flight's restart"
            self.link.cut()
        else:
            raise ValueError(f"no such fault {fault!r}")
        deadline = t_fault + FAULT_OBSERVE_S
        next_status = time.monotonic()
        track = self.track
        while time.monotonic() < deadline and not (track.hb and not track.hb[-1][1]):
            self.observe(0.5)
            if time.monotonic() >= next_status and self.daemon is not None:
                next_status = time.monotonic() + 1.0
                st = self.status()  # the daemon's own view (the restarted one after a kill)
                if st:
                    rec["states"].append([round(time.monotonic() - t_fault, 2), st.get("state"),
                                          st.get("reason")])  # fmt: skip
        rec["disarmed_s"] = round(time.monotonic() - t_fault, 2)
        if fault == "cut" and self.link is not None:
            self.link.restore()  # the cable back in, on the ground
        self.observe(AFTER_DISARM_S)
        end = self.wait_state({"ready", "disarmed", "connected", "disconnected"}, 30)
        rec["states"].append([round(time.monotonic() - t_fault, 2), end.get("state"),
                              end.get("reason")])  # fmt: skip
        rec["last_failsafe"] = end.get("failsafe")
        if self.link is not None:
            rec["daemon_sent"] = [[round(t - t_fault, 3), kind, command]
                                  for t, kind, command in self.link.sent_between(t_fault)]  # fmt: skip
            rec["link_hb"] = self.link.heartbeats_between(t_fault)
        rec["track"] = track.as_json()
        self.track = None
        self.save()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--group", required=True, choices=sorted(GROUPS))
    parser.add_argument("--out", required=True)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a firmware parameter set after the shipped file (e.g. SIM_WIND_SPD=3)",
    )
    parser.add_argument("--no-mistakes", action="store_true", help="skip the set-up mistakes")
    parser.add_argument(
        "--telemetry-timeout",
        type=float,
        default=None,
        metavar="S",
        help="the daemon's failsafe.telemetry_timeout_s (default: the vehicle config's)",
    )
    parser.add_argument(
        "--outputs",
        action="store_true",
        help="record the firmware's SERVO_OUTPUT_RAW in the report",
    )
    parser.add_argument(
        "--gps",
        action="store_true",
        help="PX4: fly on SIH's own GPS and barometer instead of motion capture",
    )
    parser.add_argument(
        "--tree",
        type=Path,
        default=None,
        help="fly another checkout's daemon, CLI, config and parameter files (its root)",
    )
    parser.add_argument(
        "--circle-s",
        type=float,
        default=CIRCLE_S,
        help=f"the circle's duration (default {CIRCLE_S:g} s)",
    )
    parser.add_argument(
        "--mavproxy",
        action="store_true",
        help="ArduPilot: MAVProxy connected beside the daemon from the first flight on",
    )
    parser.add_argument(
        "--faults",
        default=",".join(FAULTS),
        help=f"the fault flights after the circle, comma-separated ({','.join(FAULTS)}; '' none)",
    )
    args = parser.parse_args()
    extra = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set {item!r}: expected NAME=VALUE")
        extra[name.strip()] = float(value)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not sitl.in_private_netns():
        print("session.py runs inside `unshare -n` (tests/sitl/conftest.py)", file=sys.stderr)
        return 2
    faults = tuple(f for f in args.faults.split(",") if f)
    if unknown := [f for f in faults if f not in FAULTS]:
        parser.error(f"--faults: no such fault {unknown[0]!r} (one of {', '.join(FAULTS)})")
    if faults and faults[0] != "kill":
        parser.error(
            "--faults: the kill flight comes first (its restart puts the link behind the cut)"
        )
    session = Session(
        args.group,
        out,
        extra,
        not args.no_mistakes,
        args.outputs,
        args.telemetry_timeout,
        faults,
        args.circle_s,
        args.tree.resolve() if args.tree else None,
        args.gps,
        args.mavproxy,
    )
    if args.mavproxy and session.autopilot != "ardupilot":
        parser.error("--mavproxy: ArduCopter SITL's third port; PX4's are the tier's")
    try:
        session.run()
    except BaseException as exc:
        session.report["error"] = f"{type(exc).__name__}: {exc}"
        session.report["traceback"] = traceback.format_exc()
        if session.firmware is not None:  # what the firmware said last, for a failure's reader
            session.report["firmware_alive"] = session.firmware.alive()
            session.report["firmware_log_tail"] = session.firmware.log_text()[-3000:]
        session.save()
        return 1
    finally:
        with contextlib.suppress(Exception):
            session.stop_daemon()
        with contextlib.suppress(Exception):
            session.stop_mavproxy()
        if session.link is not None:
            session.link.stop()
        if session.mocap is not None:
            session.mocap.stop()
        if session.firmware is not None:
            session.firmware.stop()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
