"""Failsafes, each from a real fault injected at the simulated peer or the socket."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from quadctl.recorder import read_log
from tests.rig import rig, write_config

MIN_PWM = 1000.0


def _events(log: Any, kind: str) -> list[tuple[int, dict[str, Any]]]:
    return [(t, e) for t, e in log.messages.get("/events", []) if e.get("kind") == kind]


def _ticks(log: Any) -> tuple[np.ndarray, np.ndarray]:
    """(log_time_ns, pwm_sent) per tick."""
    motors = log.messages["/motors"]
    return np.array([t for t, _ in motors]), np.array([m["pwm_sent_us"] for _, m in motors])


def test_peer_disarming_mid_flight_cuts_the_motors(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.set_sim_param("SIM_DISARM", 1)
        r.wait_state({"disarmed", "ready"}, 5)
    log = read_log(log_path)
    (t_ns, fs), *_ = _events(log, "failsafe")
    # SIM_DISARM disarms without a word, as a pilot's switch does: the motors stop.
    assert fs["action"] == "cut"
    assert fs["reason"].startswith("autopilot disarmed under us, no reason given")
    times, pwm = _ticks(log)
    assert np.all(pwm[times >= t_ns] == MIN_PWM)


def test_nan_in_telemetry_is_dropped_and_triggers_the_failsafe(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.set_sim_param("SIM_NAN_ATT", 1)
        # handed over: the autopilot's failover (its own estimate, no NaN in it) lands it
        status = r.wait_state({"autopilot"}, 10)
        assert status["link"]["counters"]["invalid_telemetry"] > 50
        r.set_sim_param("SIM_NAN_ATT", 0)
        r.wait_state({"disarmed", "ready"}, 30)
    log = read_log(log_path)
    (_, fs), *_ = _events(log, "failsafe")
    assert "invalid messages dropped" in fs["reason"] and fs["action"] == "handover"
    state = np.array([s["euler_rad"] for s in log.topic("/state")], dtype=float)
    assert np.all(np.isfinite(state[~np.isnan(state).all(axis=1)]))  # no NaN ever reached the state


def test_kill_sends_motor_minimum_at_the_next_tick(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        t_kill = time.time_ns()
        r.ok("kill")
        r.wait_state({"disarmed", "ready"}, 5)
    log = read_log(log_path)
    times, pwm = _ticks(log)
    after = pwm[times > t_kill]
    flying = (times > t_kill - 500_000_000) & (times < t_kill - 50_000_000)
    assert flying.sum() > 50 and np.all(pwm[flying] > MIN_PWM)  # hovering just before
    # The reply came after the kill was handled; at 250 Hz the next tick is ≤ 4 ms later and
    # every tick from the one after the request carries the minimum on all motors.
    (t_fs, fs), *_ = _events(log, "failsafe")
    assert fs["reason"] == "kill requested"
    assert np.all(pwm[times > t_fs] == MIN_PWM)
    assert len(after) > 0
    # How soon: the request crosses the socket, the next tick sends the minimum: 6.6-7.3 ms
    # in four runs beside two busy loops (the daemon runs SCHED_FIFO, as under systemd). The
    # bound is not 1.5 times that (11 ms) but 50 ms: a VM's host holds a vCPU for tens of ms
    # now and then (up to ~0.1 s seen: tests.conftest.RIG_TELEMETRY_TIMEOUT_S), which no
    # priority inside the VM can help; 50 ms is still a dozen ticks, not a landing.
    first_min_s = (times[(times > t_kill) & (pwm == MIN_PWM).all(axis=1)][0] - t_kill) / 1e9
    assert first_min_s < 0.05, first_min_s


def test_sigterm_in_flight_lands_and_leaves_a_readable_log(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.daemon.send_signal(signal.SIGTERM)
        assert r.daemon.wait(40) == 0
    log = read_log(log_path)
    assert log.complete
    (_, fs), *_ = _events(log, "failsafe")
    assert fs["reason"] == "stop requested (SIGTERM)" and fs["action"] == "land"
    ((t_landed, _),) = _events(log, "landed")
    times, pwm = _ticks(log)
    after = pwm[times > t_landed]
    # The tick that decided "landed" still sent touchdown idle (its record follows the
    # event). Every tick after it sends the minimum until the autopilot's heartbeat shows
    # it disarmed, which at 4 Hz can be the very next tick, and the flight's log closes.
    assert len(after) >= 2 and np.all(after[1:] == MIN_PWM), after


def test_tilt_failsafe_action_is_configurable(tmp_path: Path) -> None:
    """A tilt limit below what a gust needs: with on_tilt = hold the daemon holds, says why."""
    cfg = write_config(tmp_path, failsafe__tilt_max_deg=3.0, failsafe__on_tilt="hold")
    with rig(tmp_path, "--gust", "paper", config=cfg) as r:
        r.arm()
        r.ok("takeoff", alt_m=1.0)
        status = r.wait_state({"failsafe"}, 10)
        assert status["failsafe"]["action"] == "hold"
        assert status["failsafe"]["reason"].startswith("tilt ")
        r.ok("land")
        r.wait_state({"disarmed", "ready"}, 30)


def test_sigkill_mid_flight_leaves_a_log_with_ticks_to_the_end(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.wait_ticks(250)  # a second of hold at 250 Hz
        t_kill = time.time_ns()
        r.kill_daemon()  # and waits for the writer, which sees end-of-file and finishes the file
    log = read_log(log_path)
    assert log.complete  # opened by the seeking reader: summary and footer are there
    times, _ = _ticks(log)
    assert (t_kill - times[-1]) / 1e9 < 1.0


def test_sigkill_of_daemon_and_writer_is_read_by_streaming(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.wait_ticks(500)  # two seconds of hold at 250 Hz, more than the 250 asserted below
        t_kill = time.time_ns()
        r.kill_daemon_and_writer()
    log = read_log(log_path)
    assert not log.complete
    times, _ = _ticks(log)
    assert len(times) > 250  # seconds of flight recovered
    assert (t_kill - times[-1]) / 1e9 < 1.0, (t_kill - times[-1]) / 1e9
    # `quadctl replay --repair` rewrites it as a complete file the seeking reader opens.
    repaired = tmp_path / "repaired.mcap"
    res = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "replay", log_path, "--repair", str(repaired)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "cut short (read by streaming)" in res.stdout
    fixed = read_log(repaired)
    assert fixed.complete and len(fixed.messages["/motors"]) == len(times)


def test_dry_run_computes_but_sends_no_motor_commands(tmp_path: Path) -> None:
    with rig(tmp_path, daemon_args=("--dry-run",)) as r:
        reply = r.arm()
        r.ok("takeoff", alt_m=1.0)
        # Nothing sent: from ArduPilot's spin-up on, every sample of the ESC outputs over the
        # take-off's first 1.5 s is ArduPilot's own spin-arm (MOT_SPIN_ARM 0.1: 1100 us),
        # while the controller asks for over 1500 us (below).
        spin_arm = (1100,) * 4
        outputs: list[tuple[int, ...]] = []
        spin_by = time.monotonic() + 5.0  # ArduPilot's spin-up, generously
        end: float | None = None
        while end is None or time.monotonic() < end:
            servo = r.gcs.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=3)
            assert servo is not None, "no SERVO_OUTPUT_RAW"
            out = (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw)
            assert max(out) <= 1100, out  # never more than ArduPilot's own spin-arm
            if end is None and out == spin_arm:
                end = time.monotonic() + 1.5
            assert end is not None or time.monotonic() < spin_by, "no spin-arm"
            if end is not None:
                outputs.append(out)
        assert len(outputs) >= 3 and set(outputs) == {spin_arm}, outputs
        assert r.call("status")["dry_run"] is True
        r.ok("kill")
        r.wait_state({"disarmed", "ready"}, 5)
    log = read_log(reply["log"])
    assert log.metadata["quadctl"]["profile"] == "none"
    pwm_cmd = np.array([m["pwm_cmd_us"] for m in log.topic("/motors")])
    assert pwm_cmd.max() > 1500  # the controller ran and asked for climb thrust


def test_unwritable_log_directory_refuses_to_arm(tmp_path: Path) -> None:
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    with rig(tmp_path, daemon_args=("--log-dir", str(not_a_dir / "logs"))) as r:
        r.wait_state({"ready"}, 20)
        reply = r.call("arm")
        assert reply["ok"] is False
        assert reply["error"].startswith(f"log directory {not_a_dir / 'logs'} is not writable")
        assert reply["error"].endswith("(log_required is true)")
        assert r.call("status")["state"] == "ready"


# ---- a bug in a tick (tests/planted_bug.py) ---------------------------------------------
PLANTED_BUG = Path(__file__).parent / "planted_bug.py"
MOTOR_COMMANDS = ("RC_CHANNELS_OVERRIDE", "SET_ATTITUDE_TARGET")


def _motor_commands(datagrams: list[tuple[float, bytes]]) -> list[tuple[float, list[int]]]:
    """The daemon's RC overrides of quadctl's motor channels (RC 9..12), with when each
    left it (as the proxy between it and the sim received them)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    parser = mav.MAVLink(None)
    out = []
    for t, data in datagrams:
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "RC_CHANNELS_OVERRIDE":
                out.append((t, [getattr(msg, f"chan{ch}_raw") for ch in range(9, 13)]))
    return out


def test_a_tick_that_raises_in_the_air_hands_over_and_the_daemon_exits_1(tmp_path: Path) -> None:
    """A bug in a tick ends the control loop. In the air the daemon hands the vehicle to
    the autopilot (its failover script lands it) and sends its motors nothing more, least
    of all their minimum; it logs the failsafe, finishes its log and exits 1 (systemd's
    Restart=on-failure), the traceback in its journal."""
    from tests.faultproxy import Faults

    trigger = tmp_path / "raise-now"
    with rig(tmp_path, faults=Faults(), daemon_program=(str(PLANTED_BUG), str(trigger))) as r:
        log_path = r.fly_to_hold()
        trigger.touch()
        t_bug = time.monotonic()
        assert r.daemon.wait(20) == 1
        r.daemon_killed = True  # its exit is judged here
        deadline = time.monotonic() + 30
        while r.sim_armed():  # the autopilot lands and disarms it
            assert time.monotonic() < deadline, "the autopilot did not land the vehicle"
    journal = (tmp_path / "daemon.log").read_text()
    assert "control loop failed" in journal and "Traceback" in journal
    assert "quadctl run: the control loop failed" in journal
    assert "companion silent" in (tmp_path / "sim.log").read_text()
    commands = _motor_commands(r.proxy.from_daemon)
    hovering = [pwm for t, pwm in commands if t < t_bug]
    assert hovering and all(min(pwm) > MIN_PWM for pwm in hovering[-50:])
    # after the bug: at most the tick already under way, and never the minimum in the air
    after = [pwm for t, pwm in commands if t >= t_bug]
    assert len(after) <= 2 and all(min(pwm) > MIN_PWM for pwm in after), after
    log = read_log(log_path)
    assert log.complete
    ((_, fs),) = _events(log, "failsafe")
    assert fs["action"] == "handover", fs
    assert fs["reason"].startswith("control loop failed: ZeroDivisionError: a bug planted"), fs


def test_a_tick_that_raises_armed_on_the_ground_leaves_the_motors_at_their_minimum(
    tmp_path: Path,
) -> None:
    """Armed on the ground (idle) the same bug is a cut: the daemon's last word to the
    motors is their minimum, and the autopilot, its commands gone, disarms."""
    from tests.faultproxy import Faults

    trigger = tmp_path / "raise-now"
    with rig(tmp_path, faults=Faults(), daemon_program=(str(PLANTED_BUG), str(trigger))) as r:
        log_path = r.arm()["log"]
        r.wait_ticks(50)
        trigger.touch()
        t_bug = time.monotonic()
        assert r.daemon.wait(20) == 1
        r.daemon_killed = True
        deadline = time.monotonic() + 30
        while r.sim_armed():
            assert time.monotonic() < deadline, "still armed"
    commands = _motor_commands(r.proxy.from_daemon)
    idle = [pwm for t, pwm in commands if t < t_bug][-10:]
    assert idle and all(min(pwm) > MIN_PWM for pwm in idle), idle  # idle spins above minimum
    last = [pwm for t, pwm in commands if t >= t_bug]
    assert last and last[-1] == [MIN_PWM] * 4, last
    ((_, fs),) = _events(read_log(log_path), "failsafe")
    assert fs["action"] == "cut" and fs["reason"].startswith("control loop failed"), fs
