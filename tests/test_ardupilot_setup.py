"""The ArduPilot set-ups a new user tries, end to end: simulated ArduCopter (its default
parameters, a .parm loaded over them, its SD card with or without the failover script),
the daemon and `quadctl preflight` as processes.

Each wrong set-up is named by `quadctl preflight` before arming, and refused: by the audit,
or, with `audit: warn`, by ArduPilot in its own words.
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from quadctl.recorder import read_log
from quadctl.sim.ports import free_loopback_port
from tests.conftest import AUTOPILOT_PARAMS, DEFAULT_CONFIG
from tests.rig import rig
from tests.simproc import sim_process

README_0_3 = "SERVO1_FUNCTION 51\nSERVO2_FUNCTION 52\nSERVO3_FUNCTION 53\nSERVO4_FUNCTION 54\n"
SPARE_MOTORS = "SERVO5_FUNCTION 33\nSERVO6_FUNCTION 34\nSERVO7_FUNCTION 35\nSERVO8_FUNCTION 36\n"
# The ESCs on RCIN9..12: quadctl's set-up before the failover script (no LAND when it died).
PASSTHROUGH_9_12 = (
    "SERVO1_FUNCTION 59\nSERVO2_FUNCTION 60\nSERVO3_FUNCTION 61\nSERVO4_FUNCTION 62\n"
)


def write_parm(tmp: Path, text: str) -> Path:
    path = tmp / "vehicle.parm"
    path.write_text(text)
    return path


def write_config(tmp: Path, channels: list[int] | None = None, audit: str = "refuse") -> Path:
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    if channels is not None:
        data["vehicle"]["output_channels"] = channels
    data["daemon"]["audit"] = audit
    path = tmp / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def preflight(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "preflight", *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def events(log_path: str, kind: str) -> list[dict[str, Any]]:
    return [e for e in read_log(log_path).topic("/events") if e.get("kind") == kind]


def test_the_readme_0_3_setup_is_named_by_preflight_and_refused_by_the_autopilot(
    tmp_path: Path,
) -> None:
    """Motors on RCIN1..4 (the pilot's sticks), no Motor1..4 anywhere. With `audit: warn` the
    daemon asks anyway, and ArduPilot refuses in its own words."""
    config = write_config(tmp_path, [1, 2, 3, 4], audit="warn")
    parm = write_parm(tmp_path, AUTOPILOT_PARAMS.read_text() + README_0_3)
    with rig(tmp_path, config=config, params=parm) as r:
        r.wait_state({"ready"}, 20)
        res = preflight("--config", str(config), "--socket", str(r.socket))
        assert res.returncode == 7, res.stdout + res.stderr
        assert "through the daemon" in res.stdout
        for text in ("SERVO1_FUNCTION: found 51, needed 33 (Motor1)",
                     "vehicle.output_channels", "copies an RC input"):  # fmt: skip
            assert text in res.stdout, res.stdout
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith("autopilot refused to arm (MAV_RESULT 4): "), reply
        assert "PreArm: Motors: no SERVOx_FUNCTION set to Motor1" in reply["error"], reply
        st = r.call("status")
        assert st["state"] == "ready" and st["audit"]["ok"] is False


def test_the_setup_before_the_failover_is_refused_for_its_50_hz_and_blind_escs(
    tmp_path: Path,
) -> None:
    """The ESCs on RCIN9..12 (what quadctl shipped before): ArduPilot would arm it, so the
    audit is what stops it, naming each ESC output."""
    parm = write_parm(tmp_path, AUTOPILOT_PARAMS.read_text() + PASSTHROUGH_9_12 + SPARE_MOTORS)
    with rig(tmp_path, params=parm) as r:
        r.wait_state({"ready"}, 20)
        res = preflight("--config", str(DEFAULT_CONFIG), "--socket", str(r.socket))
        assert res.returncode == 7, res.stdout + res.stderr
        for n in range(1, 5):
            assert f"SERVO{n}_FUNCTION: found {58 + n}" in res.stdout, res.stdout
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith("autopilot setup: SERVO1_FUNCTION is 59"), reply
        assert "50 Hz on a real board" in reply["error"]


def test_scripting_enabled_without_a_reboot_is_not_enough_and_the_audit_says_so(
    tmp_path: Path,
) -> None:
    """SCR_ENABLE 0 refuses, naming it; set to 1 on the running autopilot it still refuses,
    now naming the script that does not run (ArduPilot starts scripting at boot only)."""
    parm = write_parm(tmp_path, AUTOPILOT_PARAMS.read_text() + "SCR_ENABLE 0\n")
    with rig(tmp_path, params=parm) as r:
        r.wait_state({"ready"}, 20)
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith("autopilot setup: SCR_ENABLE is 0 (needed: 1, then a "
                                         "reboot)"), reply  # fmt: skip
        r.set_sim_param("SCR_ENABLE", 1)
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith(
            "autopilot setup: quadctl_failover.lua is absent (needed: running, version 1"
        ), reply
        assert "APM/scripts/" in reply["error"]
        assert r.call("status")["failover_script"] is None


def test_no_script_on_the_sd_card_refuses_to_arm(tmp_path: Path) -> None:
    with rig(tmp_path, "--no-failover-script") as r:
        r.wait_state({"ready"}, 20)
        reply = r.call("arm")
        assert reply["ok"] is False
        assert "quadctl_failover.lua is absent" in reply["error"], reply


def test_receiver_loss_in_flight_lands_with_arducopter_and_the_daemon_stands_by(
    tmp_path: Path,
) -> None:
    """ArduCopter's radio failsafe in the air (FS_THR_ENABLE 3: land): it leaves GUIDED_NOGPS
    for LAND, the script gives it the motors, and the daemon sends nothing until it disarms."""
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.set_sim_param("SIM_RC_FAIL", 1)
        st = r.wait_state({"autopilot"}, 5)
        assert st["failsafe"]["action"] == "handover"
        assert st["failsafe"]["reason"].startswith(
            "autopilot left GUIDED_NOGPS (20) for LAND (9)"
        ), st["failsafe"]
        assert r.call("land")["ok"] is False  # quadctl takes no command but a kill now
        r.wait_state({"disarmed", "ready"}, 30)
    sim_log = (tmp_path / "sim.log").read_text()
    assert "Radio Failsafe" in sim_log and "disarmed by LANDED" in sim_log
    handovers = [e for e in events(log_path, "failsafe") if e["action"] == "handover"]
    assert len(handovers) == 1


def test_a_receiver_on_rc_9_to_12_never_reaches_the_motors(tmp_path: Path) -> None:
    """A 16-channel receiver sending 1500 µs on RC 9..12 (as many transmitters do on unused
    channels): ArduPilot ignores overrides and the ESCs are its motors, so nothing passes it
    through, disarmed or armed; armed, the script puts the daemon's idle on them."""
    parm = write_parm(tmp_path, AUTOPILOT_PARAMS.read_text() + "SIM_RC_CHANCOUNT 16\n")
    with rig(tmp_path, params=parm) as r:
        r.wait_state({"ready"}, 20)
        out = r.gcs.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=2)
        assert (out.servo1_raw, out.servo4_raw) == (1000, 1000)  # MOT_PWM_MIN, disarmed
        r.arm()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            out = r.gcs.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=2)
            if out is not None and out.servo1_raw == 1100:
                break
        assert out is not None and out.servo1_raw == 1100  # daemon.flight.idle_pwm_us
        r.ok("kill")
        r.wait_state({"ready", "disarmed"}, 10)


@pytest.mark.parametrize("with_script", [True, False])
def test_preflight_over_the_link_exit_codes(with_script: bool) -> None:
    """Without a daemon, over the configured link: 0 all hold, 7 mismatches, 8 no answer."""
    script = () if with_script else ("--no-failover-script",)
    with (
        sim_process("--params", str(AUTOPILOT_PARAMS), *script) as (good,),
        sim_process() as (defaults,),
    ):
        ok = preflight("--link", f"udpout:127.0.0.1:{good}")
        if with_script:
            assert ok.returncode == 0, ok.stdout + ok.stderr
            assert "all required settings hold" in ok.stdout
        else:
            assert ok.returncode == 7, ok.stdout + ok.stderr
            assert "quadctl_failover.lua: found absent" in ok.stdout, ok.stdout
        bad = preflight("--link", f"udpout:127.0.0.1:{defaults}")
        assert bad.returncode == 7, bad.stdout + bad.stderr
        assert "SCR_ENABLE: found 0, needed 1, then a reboot" in bad.stdout, bad.stdout
        assert "fix: RC_OPTIONS 34" in bad.stdout
    t0 = time.monotonic()
    silent = preflight("--link", f"udpout:127.0.0.1:{free_loopback_port()}")
    assert silent.returncode == 8
    assert "no autopilot heartbeat" in silent.stderr
    assert time.monotonic() - t0 < 30


def test_preflight_names_a_port_set_to_mavlink_1_and_a_link_that_never_frames(
    tmp_path: Path,
) -> None:
    """Over the link: ArduPilot's port at SERIALn_PROTOCOL 1 answers in MAVLink 1 (the sim
    does as the firmware, GCS_Common.cpp), and preflight refuses it (exit 7), naming the
    fix. Bytes that never make a frame (a baud mismatch) are said beside 'no heartbeat'."""
    parm = write_parm(tmp_path, AUTOPILOT_PARAMS.read_text() + "SERIAL0_PROTOCOL 1\n")
    with sim_process("--params", str(parm)) as (port,):
        out = preflight("--link", f"udpout:127.0.0.1:{port}")
    assert out.returncode == 7, out.stdout + out.stderr
    assert "MAVLink version of this link: found 1, needed MAVLink 2" in out.stdout, out.stdout
    assert "SERIALn_PROTOCOL 2" in out.stdout
    # A serial port at the wrong baud delivers noise: here a peer that sends only noise.
    noise_port = free_loopback_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as noise:
        noise.bind(("127.0.0.1", noise_port))
        noise.settimeout(0.05)
        proc = subprocess.Popen(
            [sys.executable, "-m", "quadctl.cli", "preflight", "--link",
             f"udpout:127.0.0.1:{noise_port}"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        peer = None
        while proc.poll() is None:  # answer the preflight's heartbeats with garbage
            with contextlib.suppress(TimeoutError):
                _, peer = noise.recvfrom(2048)
            if peer is not None:
                noise.sendto(bytes(range(0x20, 0x7F)) * 4, peer)
        stdout, stderr = proc.communicate()
    assert proc.returncode == 8, stdout + stderr
    assert "no autopilot heartbeat" in stderr and "baud rate" in stderr, stderr
