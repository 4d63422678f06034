"""The flight and every failsafe rule, in virtual time (tests/virtual.py): the daemon itself
(its tick, link, commands and log) against the simulated autopilot, MAVLink bytes between
them, on one virtual clock."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as MAV

from quadctl.config import load_config
from quadctl.core.trajectory import Circle
from quadctl.daemon.commands import ARM_RETRY_S, PREARM_WAIT_S
from quadctl.daemon.flight import BLIND_DESCENT_FRACTION, BLIND_LIMIT_S, State
from quadctl.daemon.loop import (
    HEALTH_WINDOW_S,
    PHASE_LEAD_S,
    PHASE_RATE_SPAN_S,
    PHASE_WINDOW_S,
    LoopHealth,
)
from quadctl.settings import Config
from quadctl.sim.peer import MODES
from quadctl.tools.demo import TRAJECTORY as DEMO_TRAJECTORY
from quadctl.tools.summary import summarize
from tests.conftest import A_WHOLE_FLIGHT, DEFAULT_CONFIG, REALISTIC_CONFIG, REPO
from tests.virtual import T0_S, VirtualFlight, close_all

PERIOD_S = 0.004
HEARTBEAT_PERIOD_S = 0.25  # daemon.link.heartbeat_rate_hz = 4, asked of the sim


@pytest.fixture(autouse=True)
def _close_flights() -> Any:
    yield
    close_all()  # each flight's log writer finishes, its temporary directory goes


def config_with(**failsafe: Any) -> Config:
    c = load_config(DEFAULT_CONFIG)
    return replace(c, daemon=replace(c.daemon, failsafe=replace(c.daemon.failsafe, **failsafe)))


def circle(duration_s: float) -> Circle:
    return Circle((0.0, 0.0, 1.0), 0.5, 40.0, duration_s=duration_s)


def circle_file(duration_s: float) -> dict[str, Any]:
    """``circle(duration_s)`` as a trajectory file says it (what the daemon is uploaded)."""
    return {"type": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 0.5, "period_s": 40.0,
            "duration_s": duration_s}  # fmt: skip


def stalls(
    from_s: float, to_s: float, every_s: float, stalled_s: float
) -> list[tuple[float, float]]:
    """The daemon stopped for ``stalled_s`` of every ``every_s`` (a starved process)."""
    n = int((to_s - from_s) / every_s)
    return [(from_s + k * every_s, from_s + k * every_s + stalled_s) for k in range(n)]


def test_a_whole_flight_goes_through_every_phase_tracks_the_circle_and_lands() -> None:
    v = VirtualFlight(gust=True)
    v.fly_to_hold()
    transfer_s = v.track(circle_file(12.0))
    start_s = v.now - T0_S
    v.run_until(lambda: v.flight.state == State.HOLD, 20.0)
    v.land()
    v.run_until(v.on_ground_disarmed, 10.0)
    assert v.transitions()[2:] == A_WHOLE_FLIGHT
    assert v.failsafes() == []
    assert [e for e in v.events if e["kind"] == "motors"] == []  # smooth: nothing to report
    # Tracking error after the transfer and 4 s of settling, against the circle itself:
    # the paper's controller holds it to a couple of cm under the gust.
    ref = circle(12.0)
    errors = [
        math.dist(t.pos_m, ref.sample(t.t_s - start_s - transfer_s).pos_m)
        for t in v.ticks
        if start_s + transfer_s + 4.0 <= t.t_s <= start_s + transfer_s + 12.0
    ]
    # Measured 1.54 cm (seeded: the same every run); 2 cm fails a 30 % regression.
    assert float(np.sqrt(np.mean(np.square(errors)))) < 0.02
    # Every tick after the landing was confirmed sent the motor minimum.
    landed = next(e["t_s"] for e in v.events if e["kind"] == "landed")
    assert all(t.pwm_us == v.flight.pwm_min for t in v.ticks if t.t_s > landed + PERIOD_S)


def test_the_guided_demo_flies_the_paper_circle_at_the_rms_its_page_states() -> None:
    """`quadctl demo --autopilot ardupilot-guided`: the shipped config and circle, the paper
    gust, the sim as ArduCopter in GUIDED_NOGPS with quadctl-guided.parm, attitude targets
    at k2 6 (docs/pages/demo.md: 3.8 cm). The demo through real sockets measured 3.78 cm;
    here, seeded and in virtual time, 3.79 cm every run. Bounds: ±5 %, so the page's
    number changes with the law's."""
    base = load_config(DEFAULT_CONFIG)
    link = replace(base.daemon.link, profile="ardupilot-guided")
    v = VirtualFlight(
        config=replace(base, daemon=replace(base.daemon, link=link)), gust=True,
        param_file=REPO / "config" / "ardupilot" / "quadctl-guided.parm",
    )  # fmt: skip
    v.fly_to_hold()
    circle_doc = yaml.safe_load(DEMO_TRAJECTORY.read_text())["trajectory"]
    v.track(circle_doc)
    v.run_until(lambda: v.flight.state == State.HOLD, circle_doc["duration_s"] + 20.0)
    v.land()
    v.run_until(v.on_ground_disarmed, 15.0)
    assert v.failsafes() == []
    rms_m = summarize(v.finished_log()).rms_err_m  # what the demo prints: the same summary
    assert 0.036 <= rms_m <= 0.040, rms_m


def test_a_50ms_outage_rides_through() -> None:
    v = VirtualFlight()
    v.fly_to_hold()
    t = v.now - T0_S
    v.telemetry_off = [(t + 0.5, t + 0.55)]
    v.run(2.0)
    assert v.failsafes() == []
    assert v.flight.state == State.HOLD


def test_a_1s_outage_hands_over_and_the_autopilot_lands_and_disarms() -> None:
    """The shipped on_telemetry_loss (handover): the daemon goes silent at once, and the
    autopilot's failover script lands the vehicle on its own sensors, 0.3 s later; the
    daemon sends nothing more (the telemetry is back long before the landing ends)."""
    v = VirtualFlight()
    v.fly_to_hold()
    t = v.now - T0_S
    v.telemetry_off = [(t + 0.5, t + 1.5)]
    v.run_until(v.on_ground_disarmed, 15.0)
    assert v.failsafes() == [("telemetry stale (attitude 0.10 s, position 0.10 s old)",
                              "handover")]  # fmt: skip
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert t + 0.5 < found <= t + 0.5 + 0.1 + 2 * PERIOD_S
    assert not any(k.controlled for k in v.ticks if k.t_s >= found)
    assert ("hold", "autopilot") in v.transitions() and ("autopilot", "disarmed") in v.transitions()
    said = [e for e in v.sim.events if "companion silent" in e]
    assert len(said) == 1, v.sim.events
    assert v.max_tilt_deg(from_s=t) < 10.0


def test_a_1s_outage_with_land_configured_lands_blind_then_under_control_and_disarms() -> None:
    """on_telemetry_loss: land, the daemon's own landing: blind on fixed thrust (which keeps
    the script fed), then under control once the telemetry is back."""
    v = VirtualFlight(config=config_with(on_telemetry_loss="land"))
    v.fly_to_hold()
    t = v.now - T0_S
    v.telemetry_off = [(t + 0.5, t + 1.5)]
    v.run_until(v.on_ground_disarmed, 15.0)
    (reason, action), *rest = v.failsafes()
    assert reason.startswith("telemetry stale") and action == "land", v.failsafes()
    assert rest == []
    # Found within the timeout (0.1 s) plus a tick.
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert t + 0.5 < found <= t + 0.5 + 0.1 + 2 * PERIOD_S
    blind = [k for k in v.ticks if found <= k.t_s < t + 1.5]
    assert blind and not any(k.controlled for k in blind)  # fixed thrust while blind
    assert any(k.controlled for k in v.ticks if k.t_s > t + 1.6)  # then under control
    assert v.max_tilt_deg(from_s=t) < 10.0


@pytest.mark.parametrize("action", ["hold", "cut"])
def test_a_half_second_outage_does_what_the_config_says(action: str) -> None:
    v = VirtualFlight(config=config_with(on_telemetry_loss=action))
    v.fly_to_hold()
    t = v.now - T0_S
    v.telemetry_off = [(t + 0.5, t + 1.0)]
    v.run(3.0)
    assert [a for _, a in v.failsafes()] == [action]
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    after = [k for k in v.ticks if k.t_s >= found]
    if action == "hold":
        hover = v.mixer.pwm.thrust_to_pwm_us(v.config.vehicle.weight_n / 4)
        assert all(k.pwm_us == (hover,) * 4 for k in after if k.t_s < t + 1.0)
        assert v.flight.state == State.FAILSAFE and v.flight.failsafe_action == "hold"
        assert abs(v.plant.measure().pos_m[2] - 1.0) < 0.1  # held, under control again
    else:
        assert all(k.pwm_us == v.flight.pwm_min for k in after)
        assert not v.autopilot_armed and ("failsafe", "disarmed") in v.transitions()


def test_blind_for_longer_than_the_limit_cuts() -> None:
    v = VirtualFlight(config=config_with(on_telemetry_loss="hold"))
    v.fly_to_hold()
    t = v.now - T0_S
    v.telemetry_off = [(t + 0.5, t + 20.0)]
    v.run_until(lambda: v.flight.failsafe_action == "cut", 10.0)
    assert v.failsafes()[-1] == (f"no usable telemetry for {BLIND_LIMIT_S:g} s", "cut")
    cut = v.events[-1]["t_s"] if v.events[-1]["kind"] == "failsafe" else None
    assert cut is None or cut == pytest.approx(t + 0.6 + BLIND_LIMIT_S, abs=0.02)


def test_a_position_jump_out_of_the_fence_lands() -> None:
    v = VirtualFlight()
    v.fly_to_hold()
    v.sim.params["SIM_POS_OFS_X"] = 4.0  # the EKF's x jumps 4 m (fence at ±3 m)
    v.run(0.1)
    assert v.failsafes() == [("geofence: x = 4.00 m outside [-3, 3]", "land")]


def test_a_vehicle_drifting_while_it_lands_keeps_landing_unless_a_hard_fence_is_set() -> None:
    # Default (fence_cut_margin_m null): out of the fence it lands where it is, and drifting
    # further while it lands (the estimate walks, or the wind) changes nothing: a cut in the
    # air would drop it from height. With a hard fence of 1 m it is cut once 1 m beyond.
    for margin, expected in ((None, "land"), (1.0, "cut")):
        v = VirtualFlight(config=config_with(fence_cut_margin_m=margin))
        v.fly_to_hold()
        v.sim.params["SIM_POS_OFS_X"] = 3.5
        v.run(0.1)
        assert v.failsafes() == [("geofence: x = 3.50 m outside [-3, 3]", "land")]
        v.sim.params["SIM_POS_OFS_X"] = 4.2  # 1.2 m beyond, while landing
        v.run(0.1)
        assert v.failsafes()[-1][1] == expected, (margin, v.failsafes())
        if margin is not None:
            assert v.failsafes()[-1][0] == (
                "geofence: x = 4.20 m outside [-3, 3], more than 1 m beyond (fence_cut_margin_m)"
            )
            v.run(0.1)
            assert not v.autopilot_armed and ("failsafe", "disarmed") in v.transitions()
        else:
            assert len(v.failsafes()) == 1 and v.flight.landing()


def test_a_height_that_drifts_below_the_floor_while_landing_is_no_failsafe() -> None:
    """A barometer's height drifts: the landing goes on to the ground and disarms, with no
    geofence failsafe and no cut even with a hard fence; in the air (hold) the same drift
    below the floor still trips the fence."""
    for margin in (None, 0.2):
        v = VirtualFlight(config=config_with(fence_cut_margin_m=margin))
        v.fly_to_hold()
        v.land()
        v.run(0.5)
        v.sim.params["SIM_POS_OFS_Z"] = -1.5  # the estimate 1.5 m low: below the -0.5 m floor
        v.run_until(v.on_ground_disarmed, 20.0)
        assert v.failsafes() == [], (margin, v.failsafes())
        # what the daemon saw is the truth 1.5 m low: below the floor for most of the descent
        low = [t for t in v.ticks if t.controlled and t.pos_m[2] - 1.5 < -0.6]
        assert len(low) > 100, "the estimate went below the floor while landing"
    v = VirtualFlight(config=config_with(fence_cut_margin_m=0.2))
    v.fly_to_hold()
    v.sim.params["SIM_POS_OFS_Z"] = -1.6  # at 1 m: the estimate says -0.6 m
    v.run(0.1)
    assert v.failsafes()[0][0].startswith("geofence: z = -0.6"), v.failsafes()


def test_the_failover_script_stopping_in_flight_lands_while_quadctl_still_can() -> None:
    """ArduPilot's script stops (SCR_ENABLE set to 0, a Lua error): its reports end, and
    nothing would land the vehicle if quadctl died now. quadctl lands it itself; with the
    script gone its pulse widths no longer reach the motors, and ArduPilot flies quadctl's
    attitude target down instead (the shadow), to a touchdown and a disarm."""
    v = VirtualFlight()
    v.fly_to_hold()
    t = v.now - T0_S
    v.sim.script = None
    v.sim.rules.script_pwm_us = None
    v.run_until(v.on_ground_disarmed, 30.0)
    (reason, action), *later = v.failsafes()
    assert reason.startswith("the autopilot's failover script stopped reporting"), reason
    assert action == "land"
    # still without a script once on the ground: the only action left there is to stop
    landed = next(e["t_s"] for e in v.events if e["kind"] == "landed")
    after = [e for e in v.events if e["kind"] == "failsafe"][1:]
    assert all(e["action"] == "cut" and e["t_s"] > landed for e in after), later
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert t + 9.0 < found < t + 11.1  # its last report up to 1 s before, then 10 s
    assert v.max_tilt_deg(from_s=t) < 10.0


def test_heartbeat_loss_hands_over() -> None:
    v = VirtualFlight()
    v.fly_to_hold()
    t = v.now - T0_S
    v.heartbeat_off = [(t, t + 60.0)]
    timeout = v.config.daemon.failsafe.heartbeat_timeout_s
    v.run(timeout + 0.1)
    assert v.failsafes() == [(f"autopilot heartbeat lost ({timeout:.1f} s)", "handover")]
    assert v.flight.state == State.AUTOPILOT


def _knocked_over_in_hold(roll_deg: float = 70.0) -> VirtualFlight:
    """A vehicle in hold, then knocked over to ``roll_deg`` of roll (the plant's state)."""
    v = VirtualFlight()
    v.fly_to_hold()
    x = list(v.plant._x)
    half = math.radians(roll_deg) / 2
    x[6:10] = [math.cos(half), math.sin(half), 0.0, 0.0]
    v.plant._x = tuple(x)
    return v


def test_a_tilt_beyond_the_limit_cuts() -> None:
    v = _knocked_over_in_hold()
    v.run(0.1)
    assert v.failsafes()[0][1] == "cut" and v.failsafes()[0][0].startswith("tilt 7")


def test_a_cut_reaches_the_motors_on_the_tick_whose_telemetry_shows_the_cause() -> None:
    """The rules judge a tick's observation before the flight commands: the first tick whose
    telemetry shows the tilt beyond the limit already sends the motors' minimum (judged
    after the command, it would send one more controlled command)."""
    v = _knocked_over_in_hold()
    before = len(v.ticks)
    v.run(0.1)
    limit = v.config.daemon.failsafe.tilt_max_rad
    first = next(t for t in v.ticks[before:] if t.seen_tilt_rad and t.seen_tilt_rad > limit)
    assert first.state == State.FAILSAFE and first.pwm_us == v.flight.pwm_min, first
    assert all(t.controlled for t in v.ticks[before:] if t.t_s < first.t_s)


def test_an_autopilot_disarm_in_flight_cuts_with_its_reason_when_it_gives_one() -> None:
    """The autopilot owns the motors in every profile: its disarm stopped them."""
    v = VirtualFlight()
    v.fly_to_hold()
    v.autopilot_disarms()
    # Seen in its next heartbeat (4 Hz, as the daemon asks), acted on at that tick.
    took_s = v.run_until(lambda: bool(v.failsafes()), HEARTBEAT_PERIOD_S + 2 * PERIOD_S)
    v.run(0.05)
    assert [a for _, a in v.failsafes()] == ["cut"], took_s
    assert ("failsafe", "disarmed") in v.transitions()
    assert v.ticks[-1].pwm_us == v.flight.pwm_min

    v = VirtualFlight()
    v.fly_to_hold()
    v.autopilot_disarms("Radio Failsafe - Disarming")
    v.run_until(lambda: bool(v.failsafes()), HEARTBEAT_PERIOD_S + 2 * PERIOD_S)
    assert v.failsafes() == [(
        "autopilot disarmed itself in flight: Radio Failsafe - Disarming; its motors stopped "
        "with it", "cut")]  # fmt: skip
    assert ("failsafe", "disarmed") in v.transitions()


def test_a_landing_that_never_touches_down_cuts_after_the_timeout() -> None:
    v = VirtualFlight()
    v.fly_to_hold()
    v.flight.ground_z = -10.0  # the flight believes the ground is far below: never "near"
    v.land()
    timeout = v.config.daemon.failsafe.land_timeout_s
    v.run_until(lambda: v.flight.failsafe_action == "cut", timeout + 1.0)
    assert v.failsafes() == [(f"landing not complete after {timeout:g} s", "cut")]


# ---- a loop that is starved ------------------------------------------------------------


def test_loop_health_judges_a_full_window_only() -> None:
    health = LoopHealth(PERIOD_S, 0.7)
    t = 0.0
    verdicts = []
    for _ in range(1000):  # 4 s: every other tick missing (125 Hz) from the start
        t += 2 * PERIOD_S
        verdicts.append((t, health.tick(t, 0.0)))
    first = next(t for t, why in verdicts if why)
    assert first == pytest.approx(HEALTH_WINDOW_S, abs=3 * PERIOD_S)
    assert verdicts[-1][1] == (
        f"control loop starved: 125 Hz of 250 over the last {HEALTH_WINDOW_S:g} s (below 70%)"
    )


def test_loop_health_passes_a_full_rate_and_one_long_stall_a_second() -> None:
    health = LoopHealth(PERIOD_S, 0.7)
    t = 0.0
    for k in range(2500):  # 10 s at 250 Hz, with a 60 ms stall every second
        t += PERIOD_S + (0.06 if k % 250 == 0 else 0.0)
        assert health.tick(t, 0.0) is None


def test_loop_health_flags_ticks_that_mostly_start_late() -> None:
    health = LoopHealth(PERIOD_S, 0.7)
    t, why = 0.0, None
    for _ in range(300):
        t += PERIOD_S
        why = health.tick(t, 0.003)  # every tick 3 ms late: each sample waits that long
    assert why is not None and "started over 2 ms late" in why


def test_a_starved_loop_hands_over_instead_of_flipping() -> None:
    """The demo that flipped: 155 Hz achieved, under the gust, on the circle. Here every
    tick takes 5 ms (125 Hz) from 2 s into the circle until the end: the daemon goes
    silent and the autopilot's failover lands the vehicle."""
    v = VirtualFlight(gust=True)
    v.fly_to_hold()
    v.track(circle_file(20.0))
    t = v.now - T0_S
    v.slow_ticks = [(t + 2.0, t + 60.0, 0.005)]
    v.run_until(v.on_ground_disarmed, 30.0)
    ((reason, action),) = v.failsafes()
    assert reason.startswith("control loop starved: 1") and action == "handover", v.failsafes()
    assert ("autopilot", "disarmed") in v.transitions()
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert found <= t + 2.0 + HEALTH_WINDOW_S + 0.1  # within the window, then a tick
    assert v.max_tilt_deg() < 45.0  # the gust alone tilts it ~37°; the demo reached 76°


def test_late_ticks_keep_the_laws_stable() -> None:
    """With the check off, ticks every 12 ms (83 Hz) on the circle under the gust: the laws
    integrate over the real interval (bounded by MAX_TICK_INTERVAL_S), and the vehicle
    keeps to the circle. Integrating one period per tick instead flipped it (tilt 67° →
    cut, measured with this test before 0.5)."""
    v = VirtualFlight(config=config_with(loop_min_rate_fraction=0.0), gust=True)
    v.fly_to_hold()
    transfer_s = v.track(circle_file(20.0))
    t = v.now - T0_S
    v.slow_ticks = [(t + 2.0, t + 60.0, 0.011)]
    v.run(20.0)
    assert v.failsafes() == []
    assert v.max_tilt_deg() < 45.0
    ref = circle(20.0)
    errors = [
        math.dist(k.pos_m, ref.sample(k.t_s - t - transfer_s).pos_m)
        for k in v.ticks
        if k.t_s > t + transfer_s + 4.0
    ]
    assert max(errors) < 0.15


def test_a_60ms_stall_every_second_rides_through() -> None:
    """A VM that stops the daemon 60 ms a second (the demo's worst, twice) is not starved:
    the telemetry ages leave the stalls out, and 94 % of the ticks keep the loop healthy."""
    v = VirtualFlight(gust=True)
    v.fly_to_hold()
    t = v.now - T0_S
    v.stalls = stalls(t, t + 5.0, 1.0, 0.06)
    v.run(5.0)
    assert v.failsafes() == []
    assert v.flight.state == State.HOLD


def test_with_an_attitude_target_profile_every_autopilot_disarm_cuts() -> None:
    """The autopilot drives the motors there: a named failsafe disarm stops them too, so
    the daemon does not pretend to land."""
    base = load_config(DEFAULT_CONFIG)
    link = replace(base.daemon.link, profile="ardupilot-guided")
    v = VirtualFlight(
        config=replace(base, daemon=replace(base.daemon, link=link)),
        param_file=REPO / "config" / "ardupilot" / "quadctl-guided.parm",
    )
    v.fly_to_hold()
    v.autopilot_disarms("Radio Failsafe - Disarming")
    v.run_until(lambda: bool(v.failsafes()), HEARTBEAT_PERIOD_S + 2 * PERIOD_S)
    v.run(0.05)
    assert v.failsafes() == [
        ("autopilot disarmed itself in flight: Radio Failsafe - Disarming; its motors stopped "
         "with it", "cut")
    ]  # fmt: skip
    assert ("failsafe", "disarmed") in v.transitions()


def test_a_take_off_whose_commands_reach_no_motor_is_not_complete_and_cuts() -> None:
    # Issue 20 item 9: motor channels wired to nothing. Before 0.8 the daemon drove all four
    # to the top, logged "take-off complete" at z = 0 and "tracked" for 44 s. Now the phase
    # ends on the vehicle's height, and a vehicle still on the ground after the climb's
    # reference and its grace is cut, with a reason that points at the outputs.
    v = VirtualFlight(esc_outputs=(5, 6, 7, 8))  # the ESCs on outputs our channels do not drive
    v.arm()
    v.take_off(1.0)
    v.run_until(lambda: v.flight.failsafe_action is not None, 15.0)
    assert ("takeoff", "hold") not in v.transitions()
    ((reason, action),) = v.failsafes()
    assert action == "cut"
    assert reason.startswith("take-off: climbed 0.00 m of 1.00") and "output channels" in reason
    assert v.flight.state in (State.FAILSAFE, State.DISARMED)


def test_a_take_off_completes_on_the_vehicles_height_not_the_references_clock() -> None:
    v = VirtualFlight()
    v.arm()
    v.take_off(1.0)
    v.run_until(lambda: v.flight.state == State.HOLD, 15.0)
    # The transition came with the vehicle within TAKEOFF_DONE_M (0.15 m) of the top.
    assert v.flight.last_state is not None
    assert v.flight.last_state.pos_m[2] >= 1.0 - 0.15


def noisy_lagging_vehicle_in_the_air(config: Path) -> VirtualFlight:
    """The issue-22 vehicle (5 mm / 1 mrad / 5 mrad/s of EKF noise, 30 ms motors) flown
    with ``config``, armed and taken off to 1 m."""
    base = load_config(config)
    v = VirtualFlight(
        config=replace(base, sim=replace(base.sim, motor_time_constant_s=0.03)),
        noise=(0.005, 0.001, 0.005),
    )
    v.arm()
    v.take_off(1.0)
    return v


def test_motors_chattering_on_a_noisy_ekf_are_reported_early() -> None:
    """The issue-22 vehicle: 5 mm / 1 mrad / 5 mrad/s of EKF noise and 30 ms of motor lag,
    flown with the shipped gains: the commands jump by ~500 us a tick with a motor at its
    limit on most ticks. The daemon says so once the first full second of flight is in,
    before any failsafe (status too), and not for the clean flight above."""
    v = noisy_lagging_vehicle_in_the_air(DEFAULT_CONFIG)
    took_off = v.now - T0_S
    v.run(3.0)
    said = [e for e in v.events if e["kind"] == "motors"]
    assert said and said[0]["chattering"] is True, said
    assert said[0]["message"].startswith("motor commands chattering or saturated")
    # the first full window of flight (1 s), then a tick
    assert said[0]["t_s"] <= took_off + 1.0 + 2 * PERIOD_S, (said[0]["t_s"], took_off)
    first_failsafe = next((e["t_s"] for e in v.events if e["kind"] == "failsafe"), math.inf)
    assert said[0]["t_s"] < first_failsafe
    assert v.daemon.status()["motors"]["chattering"] is True


def test_the_realistic_config_flies_the_noisy_ekf_smooth_and_says_which_gains_fly() -> None:
    """The same vehicle with config/s500-realistic.yaml (its gains scheduled on the noise):
    no chatter report, status names the noisy set and the noise it measured (the sim's 5
    mm, within 30 %: the estimate averages a dozen samples)."""
    v = noisy_lagging_vehicle_in_the_air(REALISTIC_CONFIG)
    v.run(3.0)
    assert not [e for e in v.events if e["kind"] in ("motors", "failsafe")]
    gains = v.daemon.status()["gains"]
    assert gains["noisy_share"] == 1.0
    assert gains["position_noise_mm"] == pytest.approx(5.0, rel=0.3)


def test_on_quiet_telemetry_the_quiet_gains_take_over_and_the_log_says_so() -> None:
    v = VirtualFlight(config=load_config(REALISTIC_CONFIG))
    v.arm()
    v.take_off(1.0)
    assert v.daemon.status()["gains"]["noisy_share"] > 0.5  # a take-off starts robust
    v.run(8.0)
    said = [e for e in v.events if e["kind"] == "gains"]
    assert len(said) == 1 and said[0]["message"].startswith("position gains: the quiet")
    assert v.daemon.status()["gains"]["noisy_share"] < 0.05
    assert load_config(DEFAULT_CONFIG).gains.schedule is None  # the paper's: no schedule


def test_the_ticks_follow_the_telemetrys_arrivals_and_use_each_sample_at_once() -> None:
    """Tick on arrival: the sim streams at the loop's rate (each stream on the same slots,
    as ArduPilot's), and within a second of the first samples the loop's deadlines have
    moved to just after their arrivals: the log and ``status`` say the telemetry drives
    the ticks, and every tick of the hold uses samples PHASE_LEAD_S old. Before 0.8 the
    ticks kept their own phase and a sample waited up to a period (telemetry age p99 4.9 ms
    in the demo)."""
    v = VirtualFlight()
    v.fly_to_hold()
    hold_s = v.now - T0_S
    v.run(1.0)
    loop = v.ok("status")["loop"]
    assert loop["driven_by"] == "telemetry"
    said = [e for e in v.events if e["kind"] == "loop" and "driven_by" in e]
    # judged once the link's rates span PHASE_RATE_SPAN_S of the streams and the lock has
    # had a window (0.5 s) after that; the streams start within 0.1 s of the connection
    settled_s = PHASE_RATE_SPAN_S + PHASE_WINDOW_S + 0.1
    assert said[0]["driven_by"] == "telemetry" and said[0]["t_s"] < settled_s
    assert [e["driven_by"] for e in said] == ["telemetry"]  # and it held
    ages = [t.telemetry_age_s for t in v.ticks if t.t_s >= hold_s]
    # virtual arrivals are exact; the tick runs at the sim step at or before its deadline
    assert max(ages) <= PHASE_LEAD_S


def test_a_stream_below_50_hz_hands_over() -> None:
    """ATTITUDE at 30 Hz, whatever the daemon asks (a saturated link): every sample is younger
    than the 100 ms timeout, so only the rate rule sees it. Handover within a second and a
    half (the rate is counted over the last second), the daemon silent after it."""
    v = VirtualFlight()
    v.fly_to_hold()
    t = v.now - T0_S
    link = v.sim.links[0]

    def saturated() -> bool:
        link.intervals_s["ATTITUDE"] = 1.0 / 30  # re-asked by the daemon: still 30 Hz
        return bool(v.failsafes())

    v.run_until(saturated, 1.5)
    ((reason, action),) = v.failsafes()
    assert reason.startswith("ATTITUDE at ") and reason.endswith("Hz, below 50 Hz"), reason
    assert int(reason.split()[2]) < 50, reason  # counted over the last second as it falls
    assert action == "handover" and v.flight.state == State.AUTOPILOT
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert found > t + 0.3  # not at once: a rate needs samples to count
    v.run(0.5)
    assert not any(k.controlled for k in v.ticks if k.t_s > found)


def test_the_autopilot_leaving_the_mode_in_flight_is_left_the_vehicle() -> None:
    """ArduPilot switches to LAND by itself (its own failsafe, or a pilot's switch): the
    daemon goes to state autopilot, naming both modes (logged once, as a handover), sends
    nothing from that tick on, and waits for the disarm; ArduPilot lands and disarms."""
    v = VirtualFlight()
    v.fly_to_hold()
    v.sim._set_mode(MODES["LAND"])
    v.run_until(lambda: v.flight.state == State.AUTOPILOT, HEARTBEAT_PERIOD_S + 2 * PERIOD_S)
    (reason,) = [e["reason"] for e in v.events if e.get("to") == "autopilot"]
    assert reason.startswith("autopilot left GUIDED_NOGPS (20) for LAND (9)"), reason
    handed = v.now - T0_S
    v.run_until(v.on_ground_disarmed, 15.0)
    assert not any(k.controlled for k in v.ticks if k.t_s > handed)
    assert v.failsafes() == [(reason, "handover")]  # logged once, as a handover
    assert ("autopilot", "disarmed") in v.transitions()


def test_any_failsafe_while_armed_on_the_ground_cuts() -> None:
    """Armed, not yet taken off: the telemetry goes stale. On the ground there is nothing to
    land or hand over: the motors go to their minimum and the vehicle is disarmed."""
    v = VirtualFlight()
    v.arm()
    v.run(0.5)
    t = v.now - T0_S
    v.telemetry_off = [(t, t + 1.0)]
    v.run_until(lambda: bool(v.failsafes()), 0.5)
    ((reason, action),) = v.failsafes()
    assert reason.startswith("telemetry stale") and action == "cut", v.failsafes()
    v.run_until(lambda: not v.sim.armed, 2.0)
    found = next(e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert all(k.pwm_us == v.flight.pwm_min for k in v.ticks if k.t_s > found + PERIOD_S)


def test_an_autopilot_armed_by_someone_else_is_not_ready_and_is_left_alone() -> None:
    """Another ground station (or a pilot's switch) arms the autopilot: the daemon leaves
    ready for connected, saying why, refuses its own arm, and sends the motors nothing."""
    v = VirtualFlight()
    v.wait_armable()
    assert v.sim._arm_disarm(True, force=False) == 0  # MAV_RESULT_ACCEPTED, not ours
    v.run_until(lambda: v.flight.state == State.CONNECTED, HEARTBEAT_PERIOD_S + 2 * PERIOD_S)
    why = v.flight.state_reason
    assert why.startswith("autopilot is armed") and "not by this daemon" in why, why
    reply = v.request("arm")
    assert not reply["ok"] and "cannot arm in state connected" in reply["error"], reply
    since = v.now - T0_S
    v.run(1.0)
    assert not any(k.controlled for k in v.ticks if k.t_s >= since)
    assert v.flight.state == State.CONNECTED and v.failsafes() == []


def test_a_refused_disarm_is_insisted_on_with_the_forced_one() -> None:
    """A disarm the autopilot refuses (its land detector still says flying, though quadctl
    has stopped the motors): the daemon sends the forced disarm (21196) and the autopilot
    disarms. Asked in the air here, where ArduPilot refuses a plain one."""
    v = VirtualFlight()
    v.fly_to_hold()
    v.loop.call_soon(v.daemon._send_disarm, False)  # as the flight asks it, in the loop
    v.run_until(lambda: not v.sim.armed, 2.0)
    said = [e for e in v.sim.events if "disarm" in e]
    assert said[:2] == ["MAVLink disarm refused: the land detector says flying",
                        "disarmed by MAVLINK (forced)"], said  # fmt: skip


def test_blind_under_land_descends_at_nine_tenths_of_the_weight_then_cuts_at_the_limit() -> None:
    """on_telemetry_loss: land, and the telemetry never returns: every blind tick sends the
    level thrust of BLIND_DESCENT_FRACTION x weight (a slow sink, not a hover), and the
    motors go to their minimum BLIND_LIMIT_S after the first blind tick."""
    v = VirtualFlight(config=config_with(on_telemetry_loss="land"))
    v.fly_to_hold()
    t = v.now - T0_S
    v.telemetry_off = [(t + 0.5, t + 20.0)]
    v.run_until(lambda: v.flight.failsafe_action == "cut", 10.0)
    v.run(0.1)
    (stale, land), (blind, cut) = v.failsafes()
    assert stale.startswith("telemetry stale") and land == "land"
    assert (blind, cut) == (f"no usable telemetry for {BLIND_LIMIT_S:g} s", "cut")
    found, cut_s = (e["t_s"] for e in v.events if e["kind"] == "failsafe")
    assert cut_s == pytest.approx(found + BLIND_LIMIT_S, abs=2 * PERIOD_S)
    sink = v.mixer.pwm.thrust_to_pwm_us(BLIND_DESCENT_FRACTION * v.config.vehicle.weight_n / 4)
    blind_ticks = [k for k in v.ticks if found < k.t_s < cut_s - PERIOD_S]
    assert blind_ticks and all(k.pwm_us == (sink,) * 4 for k in blind_ticks)
    assert all(k.pwm_us == v.flight.pwm_min for k in v.ticks if k.t_s > cut_s + PERIOD_S)


@pytest.mark.parametrize(("stall_s", "hands_over"), [(0.25, False), (0.35, True)])
def test_a_single_stall_over_0_3_s_hands_over(stall_s: float, hands_over: bool) -> None:
    """One stall of the daemon in hold: 0.25 s leaves 75 % of a second's ticks and rides
    through; 0.35 s leaves 65 %, below loop_min_rate_fraction (70 %): handover."""
    v = VirtualFlight()
    v.fly_to_hold()
    t = v.now - T0_S
    v.stalls = [(t + 1.5, t + 1.5 + stall_s)]
    v.run(3.0)
    if hands_over:
        ((reason, action),) = v.failsafes()
        assert reason.startswith("control loop starved") and action == "handover", reason
        assert v.flight.state == State.AUTOPILOT
    else:
        assert v.failsafes() == [] and v.flight.state == State.HOLD


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_a_stop_while_armed_on_the_ground_cuts_and_in_the_air_lands(signame: str) -> None:
    """systemd's stop (SIGTERM) or a Ctrl-C (SIGINT), as the daemon's signal handler calls
    it: armed on the ground the motors go to their minimum and the autopilot disarms; in
    hold the daemon lands first (failsafe.on_stop_request), then disarms."""
    v = VirtualFlight()
    v.arm()
    v.loop.call_soon(v.daemon.request_stop, signame)  # in the loop, as a signal handler
    v.run_until(lambda: not v.sim.armed, 2.0)
    assert v.failsafes() == [(f"stop requested ({signame})", "cut")]
    v = VirtualFlight()
    v.fly_to_hold()
    v.loop.call_soon(v.daemon.request_stop, signame)  # in the loop, as a signal handler
    v.run_until(v.on_ground_disarmed, 20.0)
    assert v.failsafes() == [(f"stop requested ({signame})", "land")]
    assert v.max_tilt_deg(from_s=v.ticks[0].t_s) < 10.0


@pytest.mark.parametrize(("rejections", "armed"), [(2, True), (1000, False)])
def test_an_arm_answered_temporarily_rejected_is_retried_and_a_lasting_one_refused(
    rejections: int, armed: bool
) -> None:
    """TEMPORARILY_REJECTED is MAVLink's "retry later" (PX4 while it re-runs its checks for
    a mode just entered): the daemon asks again every ARM_RETRY_S and arms on the first
    ACCEPTED; an autopilot that keeps the answer past PREARM_WAIT_S is refused, in its code."""
    v = VirtualFlight()
    v.wait_armable()
    asked: list[float] = []
    real = v.sim._arm_disarm

    def answer(arm: bool, force: bool) -> int:
        if arm:
            asked.append(v.now)
            if len(asked) <= rejections:
                return int(MAV.MAV_RESULT_TEMPORARILY_REJECTED)
        return real(arm, force)

    v.sim._arm_disarm = answer  # type: ignore[method-assign]
    reply = v.request("arm")
    assert reply["ok"] is armed, (reply, asked)
    gaps = [b - a for a, b in itertools.pairwise(asked)]
    assert all(g >= ARM_RETRY_S - PERIOD_S for g in gaps), gaps
    if armed:
        assert len(asked) == rejections + 1 and v.sim.armed
    else:
        assert f"MAV_RESULT {MAV.MAV_RESULT_TEMPORARILY_REJECTED}" in reply["error"]
        assert not v.sim.armed
        assert asked[-1] - asked[0] <= PREARM_WAIT_S + ARM_RETRY_S + 0.5, asked
