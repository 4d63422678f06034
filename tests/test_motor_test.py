"""`quadctl motor-test`: props off, each motor in turn by the autopilot's own motor test.
The plan's geometry (pure), then the CLI through the daemon against the simulated ArduPilot,
with a ground station watching the outputs (one moves at a time, in the plan's order)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from quadctl.autopilot import motor_test
from quadctl.config import load_config
from tests.conftest import DEFAULT_CONFIG
from tests.rig import rig
from tests.sitl.checks import assert_the_motor_test_spun_one_motor_at_a_time


def _x_config(tmp: Path) -> Path:
    """s500.yaml with ArduPilot's Quad-X numbering (what the shipped .parm's FRAME_TYPE 1 is)."""
    path = tmp / "x.yaml"
    path.write_text(DEFAULT_CONFIG.read_text().replace("  frame: plus ", "  frame: x    ", 1))
    assert "  frame: x " in path.read_text()
    return path


def test_the_plan_is_ardupilots_frame_in_its_test_order(tmp_path: Path) -> None:
    """ArduPilot numbers its motor test clockwise from the nose (AP_MotorsMatrix's test
    order; ArduCopter SITL '+': place 1 spun output 3, 2 output 1, 3 output 4, 4 output 2)."""
    plus = motor_test.ardupilot_plan(load_config(DEFAULT_CONFIG), 0)
    assert [(c.motor, c.test_instance, c.where, c.spin) for c in plus] == [
        (1, 2, "right", +1), (2, 4, "left", +1), (3, 1, "front", -1), (4, 3, "back", -1),
    ]  # fmt: skip
    x = motor_test.ardupilot_plan(load_config(_x_config(tmp_path)), 1)
    assert [(c.motor, c.test_instance, c.where, c.spin) for c in x] == [
        (1, 1, "front-right", +1), (2, 3, "back-left", +1),
        (3, 4, "front-left", -1), (4, 2, "back-right", -1),
    ]  # fmt: skip
    assert x[0].line() == (
        "Motor 1: the front-right motor, turning counter-clockwise seen from above; "
        "quadctl's motor 1 (RC 9)"
    )
    # the paper's '+' numbering (s500.yaml) on ArduPilot's X: every motor named as wrong
    mixed = motor_test.ardupilot_plan(load_config(DEFAULT_CONFIG), 1)
    assert all("NOT this motor" in c.quadctl for c in mixed), [c.quadctl for c in mixed]
    with pytest.raises(ValueError, match="FRAME_TYPE 3"):
        motor_test.ardupilot_plan(load_config(DEFAULT_CONFIG), 3)


def test_the_plan_on_px4_is_its_rotor_geometry() -> None:
    """SIH's quad X (airframe 10040): CA_ROTOR0 at (1, 1) with KM 0.05, ..."""
    params = {}
    for i, (px, py, km) in enumerate(
        [(1, 1, 0.05), (-1, -1, 0.05), (1, -1, -0.05), (-1, 1, -0.05)]
    ):
        params |= {f"CA_ROTOR{i}_PX": px, f"CA_ROTOR{i}_PY": py, f"CA_ROTOR{i}_KM": km}
    plan = motor_test.px4_plan(params)
    assert [(c.motor, c.where, c.spin) for c in plan] == [
        (1, "front-right", +1), (2, "back-left", +1), (3, "front-left", -1), (4, "back-right", -1),
    ]  # fmt: skip
    cmd, p = motor_test.command("px4", plan[2], 10.0, 1.5)
    assert (cmd, p[:2], p[4]) == (310, (0.1, 1.5), 3.0)  # ACTUATOR_TEST, Motor3's function
    with pytest.raises(ValueError, match="CA_ROTOR3"):
        motor_test.px4_plan({k: v for k, v in params.items() if not k.startswith("CA_ROTOR3")})


def test_the_motor_test_spins_each_motor_alone_in_the_plans_order(tmp_path: Path) -> None:
    with rig(tmp_path, config=_x_config(tmp_path)) as r:
        r.wait_state({"ready"}, 20)
        gcs = r.gcs
        gcs.mav.command_long_send(1, 1, 511, 0, 36, 20_000, 0, 0, 0, 0, 0)  # outputs, 50 Hz
        seen: list[tuple[float, tuple[int, ...]]] = []
        stop = threading.Event()

        def watch() -> None:
            while not stop.is_set():
                m = gcs.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=0.5)
                if m is not None:
                    seen.append(
                        (time.monotonic(), (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw))
                    )

        base = [sys.executable, "-m", "quadctl.cli", "motor-test", "--socket", str(r.socket)]
        refused = subprocess.run(base, capture_output=True, text=True, timeout=30)
        assert refused.returncode == 2
        assert refused.stderr.strip() == (
            "quadctl motor-test: take the propellers off first, then run it with --props-off"
        )
        t = threading.Thread(target=watch, daemon=True)
        t.start()
        res = subprocess.run([*base, "--props-off", "--seconds", "0.5"],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        stop.set()
        t.join(2)
        assert res.returncode == 0, res.stderr
        out = res.stdout.splitlines()
        assert out[1] == (
            "  Motor 1: the front-right motor, turning counter-clockwise seen from above; "
            "quadctl's motor 1 (RC 9)"
        )
        assert [line.split(":")[0] for line in out if line.startswith("spinning")] == [
            f"spinning Motor {m}" for m in (1, 2, 3, 4)
        ]
        # the autopilot's outputs, judged as the tier judges the firmware's: at most one
        # above MOT_PWM_MIN at a time, at 10 % (1000 + 1000 * 0.10 µs), each motor in turn,
        # none left spinning
        as_report = {"motor_test": {"cli": {"rc": res.returncode, "stdout": res.stdout},
                                    "outputs": [[t, *o] for t, o in seen]}}  # fmt: skip
        assert_the_motor_test_spun_one_motor_at_a_time(as_report, idle_us=1000, test_us=1100)
        assert {us for _, o in seen for us in o} <= {1000, 1100}
        st = r.wait_state({"ready"}, 10)  # the daemon ready again, nothing to fly
        assert st["state"] == "ready"

        # During a test: no arm; a kill stops the spinning motor at once.
        seen.clear()
        stop.clear()
        t = threading.Thread(target=watch, daemon=True)
        t.start()
        long = subprocess.Popen([*base, "--props-off", "--motor", "2", "--seconds", "3"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        deadline = time.monotonic() + 10
        while not any(o[1] > 1000 for _, o in seen) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert any(o[1] > 1000 for _, o in seen), "Motor 2 never spun"
        assert "a motor test is running" in r.call("arm")["error"]
        t_kill = time.monotonic()
        assert r.ok("kill")
        long.communicate(timeout=20)
        stop.set()
        t.join(2)
        after = [o for ts, o in seen if ts > t_kill + 0.3]  # 0.3 s: the kill's way through
        assert after and all(o == (1000, 1000, 1000, 1000) for o in after), after[:5]
        r.wait_state({"ready"}, 10)
        # while flying: refused
        r.arm()
        busy = subprocess.run([*base, "--props-off"], capture_output=True, text=True, timeout=30)
        assert busy.returncode == 5 and "motor test needs state ready, not armed" in busy.stderr
        r.ok("disarm")
