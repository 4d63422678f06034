"""The ArduPilot set-ups a new user tries, end to end: simulated ArduCopter (its default
parameters, a .parm loaded over them), the daemon and `quadctl preflight` as processes.

Each row of the table in the issue "Fly a real ArduPilot as documented" ends here as it
ended on ArduCopter 4.7 SITL: refused with ArduPilot's reason, or disarmed in the air,
and each is named by `quadctl preflight` before arming.
"""

from __future__ import annotations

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


@pytest.mark.parametrize(
    ("parm", "channels", "named", "refusal"),
    [
        pytest.param(
            README_0_3, [1, 2, 3, 4],
            ["SERVO5_FUNCTION: found 0, needed 33 (Motor1)", "RCMAP_ROLL: found 1",
             "RCMAP_YAW: found 4", "DISARM_DELAY: found 10, needed 0"],
            ["PreArm: Motors: no SERVOx_FUNCTION set to Motor1"],
            id="readme-0.3-rcin1-4",
        ),
        pytest.param(
            README_0_3 + SPARE_MOTORS, [1, 2, 3, 4],
            ["RCMAP_ROLL: found 1", "RCMAP_PITCH: found 2", "RCMAP_YAW: found 4",
             "DISARM_DELAY: found 10"],
            ["Arm: Roll (RC1) is not neutral", "Arm: Pitch (RC2) is not neutral",
             "Arm: Yaw (RC4) is not neutral"],
            id="motors-on-spare-outputs",
        ),
    ],
)  # fmt: skip
def test_a_wrong_setup_is_named_by_preflight_and_refused_by_the_autopilot(
    tmp_path: Path, parm: str, channels: list[int], named: list[str], refusal: list[str]
) -> None:
    """With `audit: warn` the daemon asks anyway, and ArduPilot refuses in its own words."""
    config = write_config(tmp_path, channels, audit="warn")
    with rig(tmp_path, config=config, params=write_parm(tmp_path, parm)) as r:
        r.wait_state({"ready"}, 20)
        res = preflight("--config", str(config), "--socket", str(r.socket))
        assert res.returncode == 7, res.stdout + res.stderr
        assert "through the daemon" in res.stdout
        for text in named:
            assert text in res.stdout, res.stdout
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith("autopilot refused to arm (MAV_RESULT 4): "), reply
        for text in refusal:
            assert text in reply["error"], reply
        st = r.call("status")
        assert st["state"] == "ready" and st["audit"]["ok"] is False


def test_the_audit_refuses_to_arm_with_disarm_delay_and_arms_once_it_is_fixed(
    tmp_path: Path,
) -> None:
    """Row 3 with the audit on (the default): the in-flight auto-disarm cannot happen."""
    parm = write_parm(tmp_path, PASSTHROUGH_9_12 + SPARE_MOTORS)  # DISARM_DELAY left at 10
    with rig(tmp_path, params=parm) as r:
        r.wait_state({"ready"}, 20)
        res = preflight("--config", str(DEFAULT_CONFIG), "--socket", str(r.socket))
        assert res.returncode == 7, res.stdout + res.stderr
        assert "DISARM_DELAY: found 10, needed 0" in res.stdout
        # advice: FS_CRASH_CHECK, and BRD_SAFETY_DEFLT 0 (SITL's board, as the firmware has it)
        assert "1 mismatch, 2 advice: not ready to fly" in res.stdout
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith(
            "autopilot setup: DISARM_DELAY is 10 (needed: 0): ArduPilot would disarm in flight "
            "10 s after arming"
        ), reply
        assert "fix: DISARM_DELAY 0" in reply["error"]
        assert r.call("status")["audit"]["findings"][0]["param"] == "DISARM_DELAY"
        r.set_sim_param("DISARM_DELAY", 0)
        log_path = r.arm()["log"]  # the audit before each arm reads the parameters again
        assert r.call("status")["audit"]["ok"] is True
        r.ok("kill")
        r.wait_state({"ready", "disarmed"}, 10)
    audits = events(log_path, "audit")
    assert audits and audits[-1]["ok"] is True


def test_disarm_delay_disarms_in_flight_and_the_unexplained_disarm_cuts(tmp_path: Path) -> None:
    """Row 3 with `audit: warn`, as on the vehicle: ArduPilot's land detector believes it
    landed, DISARM_DELAY (3 s here, 10 by default) disarms it in the air, and a disarm
    nobody explains is taken for the pilot's: the motors stop."""
    config = write_config(tmp_path, audit="warn")
    parm = write_parm(tmp_path, PASSTHROUGH_9_12 + SPARE_MOTORS + "DISARM_DELAY 3\n")
    with rig(tmp_path, config=config, params=parm) as r:
        log_path = r.arm()["log"]
        r.ok("takeoff", alt_m=1.0)
        st = r.wait_state({"disarmed", "ready"}, 10)
        assert st["failsafe"]["action"] == "cut"
        assert st["failsafe"]["reason"].startswith("autopilot disarmed under us, no reason given")
    assert "disarmed by DISARMDELAY" in (tmp_path / "sim.log").read_text()
    warned = [e for e in events(log_path, "audit") if "arming anyway" in e.get("message", "")]
    assert warned and "DISARM_DELAY is 3" in warned[0]["message"]


def test_receiver_loss_disarms_the_autopilot_and_the_daemon_lands_under_control(
    tmp_path: Path,
) -> None:
    """ArduCopter's radio failsafe disarms a vehicle it believes landed ("Radio Failsafe -
    Disarming"); passthrough still follows the overrides, so the daemon lands."""
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.set_sim_param("SIM_RC_FAIL", 1)
        st = r.wait_state({"failsafe"}, 5)
        assert st["failsafe"]["action"] == "land"
        assert st["failsafe"]["reason"] == (
            "autopilot disarmed itself in flight: Radio Failsafe - Disarming"
        )
        r.wait_state({"disarmed", "ready"}, 30)
    log = read_log(log_path)
    landed = [e for e in log.topic("/events") if e.get("kind") == "landed"]
    assert landed, "the landing ended in a touchdown, not a cut"
    vz = [s["vel_m_s"][2] for s in log.topic("/state") if s["vel_m_s"][2] == s["vel_m_s"][2]]
    # descent_speed_m_s 0.4: the min-jerk landing peaks at 1.875 × 0.4 = 0.75 m/s; a fall from
    # 1 m would reach 4.4 m/s.
    assert min(vz) > -1.0, min(vz)


def test_a_receiver_that_would_spin_the_motors_when_overrides_expire_refuses_arming(
    tmp_path: Path,
) -> None:
    """A 16-channel receiver sending 1500 µs on RC 9..12 (as many transmitters do on unused
    channels): the daemon reads it before its first override, and will not arm."""
    parm = write_parm(tmp_path, AUTOPILOT_PARAMS.read_text() + "SIM_RC_CHANCOUNT 16\n")
    with rig(tmp_path, params=parm) as r:
        r.wait_state({"ready"}, 20)
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith(
            "autopilot setup: RC9 input is 1500 (needed: 0 (no signal) or at most 1000 us): "
            "when quadctl's overrides expire, motor 1's ESC gets the receiver's RC 9"
        ), reply
        # and the daemon's own overrides hold the outputs at the stop meanwhile
        assert (
            r.gcs.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=2).servo1_raw == 1000
        )


def test_preflight_over_the_link_exit_codes() -> None:
    """Without a daemon, over the configured link: 0 all hold, 7 mismatches, 8 no answer."""
    with (
        sim_process("--params", str(AUTOPILOT_PARAMS)) as (good,),
        sim_process() as (defaults,),
    ):
        ok = preflight("--link", f"udpout:127.0.0.1:{good}")
        assert ok.returncode == 0, ok.stdout + ok.stderr
        assert "all required settings hold" in ok.stdout
        bad = preflight("--link", f"udpout:127.0.0.1:{defaults}")
        assert bad.returncode == 7, bad.stdout + bad.stderr
        assert "SERVO1_FUNCTION: found 33, needed 59 (RCIN9)" in bad.stdout
        assert "fix: SERVO1_FUNCTION 59" in bad.stdout
        assert "fix: DISARM_DELAY 0" in bad.stdout
        assert "RC9 input" not in bad.stdout  # an 8-channel receiver: nothing on RC 9..12
    t0 = time.monotonic()
    silent = preflight("--link", f"udpout:127.0.0.1:{free_loopback_port()}")
    assert silent.returncode == 8
    assert "no autopilot heartbeat" in silent.stderr
    assert time.monotonic() - t0 < 30
