"""Faults on the link, from a seedable proxy between daemon and simulated peer.

Thresholds (config/s500.yaml, daemon.failsafe): telemetry older than 100 ms or a stream
below 50 Hz is a loss. 100 ms is 25 ticks at 250 Hz: gaps shorter than that ride through
on the last state; a tenth of a second of blind flight at hover moves the vehicle by a
few millimetres, longer gaps do not, and so the daemon lands. The rig flies with 0.3 s
(tests.conftest.RIG_TELEMETRY_TIMEOUT_S: a loaded VM's host stalls); the pause test,
which is about the timeout, flies the shipped 0.1 s.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from quadctl.recorder import read_log
from tests.faultproxy import Faults
from tests.rig import HOLD_ALT_M, rig

MAV = mavutil.mavlink


def _failsafes(log_path: str) -> list[dict[str, Any]]:
    return [e for e in read_log(log_path).topic("/events") if e.get("kind") == "failsafe"]


def test_loss_jitter_duplication_and_reordering_ride_through(tmp_path: Path) -> None:
    """10 %, then 30 % loss, 0–3 ms jitter, 5 % duplicated, 5 % reordered, both ways: no
    failsafe (the loop's own rate check included), the hover within 5 cm. At 30 % loss a
    100 ms gap needs ~25 losses in a row. The loop's rate under loss is measured by
    scripts/bench_link.py, not asserted here: a test on a busy machine is not a benchmark."""
    with rig(tmp_path, faults=Faults(loss=0.10, jitter_s=0.003, duplicate=0.05, reorder=0.05)) as r:
        log_path = r.fly_to_hold()
        for loss in (0.10, 0.30):
            r.proxy.faults = Faults(loss=loss, jitter_s=0.003, duplicate=0.05, reorder=0.05)
            dropped, duplicated = r.proxy.dropped, r.proxy.duplicated
            st = r.wait_ticks(750)  # three seconds of hold at 250 Hz through it
            assert st["state"] == "hold" and st["failsafe"] is None, (loss, st["failsafe"])
            assert abs(st["position_m"][2] - HOLD_ALT_M) < 0.05, (loss, st["position_m"])
            assert r.proxy.dropped - dropped > 100 and r.proxy.duplicated - duplicated > 20
        r.ok("land")
        r.wait_state({"ready", "disarmed"}, 30)
    assert _failsafes(log_path) == []


def test_short_outage_rides_through_and_long_outage_hands_over(tmp_path: Path) -> None:
    with rig(tmp_path, faults=Faults()) as r:
        log_path = r.fly_to_hold()
        r.proxy.outage(0.05)  # 50 ms: under the limit (0.1 s shipped, 0.3 s in the rig)
        # a second of the loop from the outage on: past the outage and the timeout after it
        assert r.wait_ticks(250)["failsafe"] is None
        r.proxy.outage(1.0)  # 1 s: the daemon goes silent, the autopilot's failover lands
        st = r.wait_state({"autopilot"}, 5.0)
        assert st["failsafe"]["action"] == "handover" and st["state"] == "autopilot", st
        r.wait_state({"ready", "disarmed"}, 30)
    fs = _failsafes(log_path)
    assert len(fs) == 1 and fs[0]["reason"].startswith("telemetry stale"), fs
    assert fs[0]["action"] == "handover"
    # The ticks name the state they were in, by the names the log carries: hold, then the
    # autopilot's landing to its end.
    log = read_log(log_path)
    names = [log.state_names[t["state"]] for t in log.topic("/timing")]
    assert "autopilot" in names and set(names[names.index("autopilot"):]) <= {
        "autopilot", "disarmed"}, sorted(set(names))  # fmt: skip


def test_peer_restarted_mid_flight_ends_safe(tmp_path: Path) -> None:
    """The autopilot reboots in flight: telemetry stops (the daemon goes silent, handing the
    vehicle over), then it comes back disarmed on the ground (its flight is gone): the
    daemon takes that for the end of the autopilot's flight and stays disarmed, sending the
    motors nothing but their minimum from the handover on."""
    with rig(tmp_path) as r:
        log_path = r.fly_to_hold()
        r.restart_sim()
        r.wait_state({"ready", "disarmed", "connected"}, 30)
    log = read_log(log_path)
    failsafes = [(t, e) for t, e in log.messages["/events"] if e.get("kind") == "failsafe"]
    reasons = [e["reason"] for _, e in failsafes]
    assert reasons[0].startswith("telemetry stale") or reasons[0].startswith(
        "autopilot heartbeat lost"
    )
    assert failsafes[0][1]["action"] == "handover", reasons
    ended = [e for _, e in log.messages["/events"] if e.get("kind") == "transition"
             and (e["from"], e["to"]) == ("autopilot", "disarmed")]  # fmt: skip
    assert ended and ended[0]["reason"] == "autopilot disarmed: its own flight ended", ended
    t_handover_ns = failsafes[0][0]
    after = [m["pwm_sent_us"] for t, m in log.messages["/motors"] if t > t_handover_ns]
    assert after and all(pwm == [1000.0] * 4 for pwm in after), after[:3]


def test_arming_with_every_ack_lost_follows_the_heartbeat(tmp_path: Path) -> None:
    """Every COMMAND_ACK lost, the commands themselves delivered: the autopilot's heartbeat
    decides. Refused there (battery below BATT_ARM_VOLT) → refused here; armed there →
    armed here, with an event saying so; never "armed by someone else" and left so."""
    faults = Faults(drop_from_sim=frozenset({MAV.MAVLINK_MSG_ID_COMMAND_ACK}))
    with rig(tmp_path, faults=faults) as r:
        r.wait_state({"ready"}, 20.0)
        # daemon.link.heartbeat_rate_hz = 4, asked of the sim: ≥ 3 in a one-second window,
        # once a whole window has passed since the request
        deadline = time.monotonic() + 10.0
        while (st := r.call("status"))["link"]["streams"]["HEARTBEAT"]["rate_hz"] < 3:
            assert time.monotonic() < deadline, st["link"]["streams"]
            time.sleep(0.1)
        r.set_sim_param("BATT_ARM_VOLT", 20.0)
        reply = r.call("arm")
        assert not reply["ok"] and "did not answer" in reply["error"], reply
        r.wait_state({"ready"}, 5.0)
        assert not r.sim_armed(), "refused here, armed there"
        r.set_sim_param("BATT_ARM_VOLT", 10.5)
        reply = r.call("arm")  # the retry, a moment after the refusal
        assert reply["ok"] and reply["state"] == "armed", reply
        assert r.sim_armed()
        log_path = reply["log"]
        r.ok("disarm")  # its ACK is lost too: the heartbeat shows the disarm
        r.wait_state({"ready", "disarmed"}, 10.0)
    events = read_log(log_path).topic("/events")
    assert any("no COMMAND_ACK" in str(e.get("message")) for e in events)
    assert _failsafes(log_path) == []
    # The refused arm had opened a log (it is opened before the command goes out) and the
    # retry its own: two files, both read back whole (before 0.3.1 the retry overwrote the
    # first when both fell in the same second).
    logs = sorted(r.log_dir.glob("*.mcap"))
    assert len(logs) == 2 and Path(log_path) in logs, logs
    assert all(read_log(p).complete for p in logs)


def test_a_pause_of_the_whole_machine_is_not_a_link_loss(tmp_path: Path) -> None:
    """The machine stops for a fifth of a second, daemon and simulated autopilot with it (a VM
    descheduled, as CI's was: a 124 ms stall landed a test flight). The daemon wakes first
    and hears nothing yet; that time it was not listening is left out of the telemetry
    ages, so it flies on. A link that really stays silent is still found within the
    timeout of listening after the pause."""
    timeout_s = 0.1  # config/s500.yaml daemon.failsafe.telemetry_timeout_s, flown as shipped
    # 0.2 s: twice the telemetry timeout, and 0.1 s short of the stall that the loop's own
    # starvation rule lands on (70 % of the ticks of a second: 0.3 s). At 0.25 s a clean
    # clone's run counted 170 Hz of 250 and landed: 50 ms of margin was this VM's noise.
    pause_s = 0.2
    with rig(tmp_path, telemetry_timeout_s=None) as r:
        log_path = r.fly_to_hold()
        for proc in (r.sim, r.daemon):
            proc.send_signal(signal.SIGSTOP)
        time.sleep(pause_s)
        r.daemon.send_signal(signal.SIGCONT)
        time.sleep(0.03)  # the autopilot comes back a moment later: nothing reaches us meanwhile
        r.sim.send_signal(signal.SIGCONT)
        st = r.wait_ticks(250)  # a second of the loop after both woke
        assert st["state"] == "hold" and st["failsafe"] is None, st["failsafe"]
        assert st["loop"]["paused_s"] > pause_s - 0.05, st["loop"]  # less a period, less noise

        # Paused again, and this time the autopilot stays silent after the daemon wakes. The
        # same 0.2 s: at 0.25 s a full run's loop counted 167 Hz of 250 (the pause and this
        # VM's noise) and the starvation rule landed before the telemetry rule could.
        for proc in (r.sim, r.daemon):
            proc.send_signal(signal.SIGSTOP)
        time.sleep(pause_s)
        t_resumed_ns = time.time_ns()
        r.daemon.send_signal(signal.SIGCONT)
        time.sleep(0.5)
        r.sim.send_signal(signal.SIGCONT)
        r.wait_state({"ready", "disarmed"}, 30)
    events = read_log(log_path).messages["/events"]
    stalls = [e for _, e in events if e.get("kind") == "loop" and "driven_by" not in e]
    assert len(stalls) >= 2 and all("no tick for" in e["reason"] for e in stalls), stalls
    ((t_fs_ns, fs),) = [(t, e) for t, e in events if e.get("kind") == "failsafe"]
    assert fs["reason"].startswith("telemetry stale") and fs["action"] == "handover", fs
    # Found after a timeout of listening (less the last sample's age when the pause came,
    # under a tick and a send), not at once on waking; the upper bound is a few ticks plus
    # one host stall of the ~0.1 s measured on this VM under load.
    found_after_s = (t_fs_ns - t_resumed_ns) / 1e9
    assert timeout_s - 0.02 < found_after_s < timeout_s + 0.12, found_after_s
