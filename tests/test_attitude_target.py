"""The attitude-target profiles' arithmetic, in process: the thrust map, the target a tick
sends, the NED conversion of SET_ATTITUDE_TARGET, the position-only controller, and the
tracking of the paper's circle through each autopilot's inner loop."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest

from quadctl.autopilot.audit import audit
from quadctl.autopilot.failover import SCRIPT_VERSION
from quadctl.autopilot.parm import load_parm
from quadctl.autopilot.profiles import ardupilot_guided, px4_offboard
from quadctl.autopilot.px4_facts import ANGLE_P as PX4_ANGLE_P
from quadctl.core.allocation import Mixer, PwmMap
from quadctl.core.attitude_target import AttitudeTarget, ThrottleMap, attitude_target
from quadctl.core.control.controller import position_controller
from quadctl.core.trajectory import Hover, paper_circle
from quadctl.core.types import VehicleState
from quadctl.mavlink.codec import attitude_target_fields, attitude_target_from_fields
from quadctl.settings import Config
from quadctl.sim import px4
from quadctl.sim.ardupilot import DEFAULT_PARAMS
from quadctl.sim.disturbance import PaperGust
from quadctl.sim.inner_loop import ARDUCOPTER_GAINS, PX4_GAINS, InnerLoop
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import LinkTiming, fly, metrics
from tests.conftest import AUTOPILOT_PARAMS

GUIDED_PARM = AUTOPILOT_PARAMS.parent / "quadctl-guided.parm"


def _with_profile(config: Config, profile: str, system_id: int = 255) -> Config:
    link = replace(config.daemon.link, profile=profile, system_id=system_id)
    return replace(config, daemon=replace(config.daemon, link=link))


@pytest.mark.parametrize("spin", [(0.15, 0.95), (0.0, 1.0)])
def test_throttle_for_thrust_gives_each_motor_the_eq82_pulse_width(config: Config, spin) -> None:  # type: ignore[no-untyped-def]
    tm = ThrottleMap(config.vehicle.pwm_min_us, config.vehicle.pwm_max_us, *spin)
    pwm_map = PwmMap(config.vehicle.pwm)
    for thrust_n in (4.0, 8.0, 12.75, 20.0):
        throttle = tm.throttle_for_thrust(pwm_map, thrust_n)
        # The autopilot's linear rule applied to that throttle lands on eq. 82 for U1/4
        # (1e-9 µs: the two maps are exact inverses, only round-off remains).
        assert tm.throttle_to_pwm_us(throttle) == pytest.approx(
            pwm_map.thrust_to_pwm_us(thrust_n / 4), abs=1e-9
        )
    # A negative U1 asks no less than zero thrust (eq. 82's a0), never a negative throttle.
    assert tm.throttle_for_thrust(pwm_map, -5.0) == tm.throttle_for_thrust(pwm_map, 0.0) >= 0.0


def test_position_controller_at_hover_asks_the_weight_level(config: Config) -> None:
    ctl = position_controller(config.vehicle, config.gains)
    state = VehicleState((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.3), (0.0, 0.0, 0.0))
    ctl.reset(state)
    out = ctl.step(state, Hover((0.0, 0.0, 1.0), 0.3).sample(0.0), 0.004)
    assert out.thrust_cmd_n == pytest.approx(config.vehicle.weight_n, rel=1e-9)
    assert out.att_ref_rad == pytest.approx((0.0, 0.0, 0.3), abs=1e-12)
    # No attitude law in this profile: no torque, no d̂_Θ.
    assert out.torque_cmd_n_m == (0.0, 0.0, 0.0)
    assert out.dist_att_rad_s2 == (0.0, 0.0, 0.0)


def test_set_attitude_target_fields_round_trip_through_ned() -> None:
    rng = random.Random(3)
    for _ in range(50):
        euler = (rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-3.0, 3.0))
        rates = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 2))
        q, frd = attitude_target_fields(AttitudeTarget(euler, rates, 0.5))
        back = attitude_target_from_fields(tuple(q), frd, 0.5)  # type: ignore[arg-type]
        assert back.euler_rad == pytest.approx(euler, abs=1e-12)
        assert back.body_rate_rad_s == pytest.approx(rates, abs=1e-15)
    # Level, yaw 0 in z-up (facing east) is yaw 90° in NED: q = (cos 45°, 0, 0, sin 45°).
    q, _ = attitude_target_fields(AttitudeTarget((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0))
    assert q == pytest.approx([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], abs=1e-12)


def _one_tick(config: Config):  # type: ignore[no-untyped-def]
    ctl = position_controller(config.vehicle, config.gains)
    state = VehicleState((0.2, 0.0, 1.0), (0.0, 0.1, 0.0), (0.05, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctl.reset(state)
    ctl.step(state, Hover((0.0, 0.0, 1.0), 0.0).sample(0.0), 0.004)
    return ctl.step(state, Hover((0.0, 0.0, 1.0), 0.0).sample(0.0), 0.004)


def test_a_tick_that_passed_the_gate_sends_the_controllers_target(config: Config) -> None:
    v = config.vehicle
    out = _one_tick(config)
    profile = px4_offboard(v.pwm_min_us, v.pwm_max_us, PwmMap(v.pwm), 1)
    target = profile.target(out.pwm_us, out, yaw_rad=0.7)
    lead = [r / p for r, p in zip(out.att_rate_ref_rad_s[:2], PX4_ANGLE_P, strict=True)]
    assert target.euler_rad[0] == pytest.approx(out.att_ref_rad[0] + lead[0], abs=1e-12)
    assert target.euler_rad[1] == pytest.approx(out.att_ref_rad[1] + lead[1], abs=1e-12)
    assert target.throttle == pytest.approx(
        profile.throttle_map.throttle_for_thrust(PwmMap(v.pwm), out.thrust_cmd_n), abs=1e-12
    )
    guided = ardupilot_guided(v.pwm_min_us, v.pwm_max_us, PwmMap(v.pwm), 255)
    assert guided.target(out.pwm_us, out, 0.7) == attitude_target(
        out, guided.throttle_map, PwmMap(v.pwm)
    )  # no lead: ArduPilot takes the body rates as feed-forward


def test_a_gated_tick_sends_level_at_the_vehicles_yaw_with_the_gated_thrust(config: Config) -> None:
    v = config.vehicle
    out = _one_tick(config)
    profile = ardupilot_guided(v.pwm_min_us, v.pwm_max_us, PwmMap(v.pwm), 255)
    stopped = profile.target((v.pwm_min_us,) * 4, out, yaw_rad=0.7)
    assert stopped == AttitudeTarget((0.0, 0.0, 0.7), (0.0, 0.0, 0.0), 0.0)
    idle = profile.target((1100.0,) * 4, None, yaw_rad=0.7)  # below MOT_SPIN_MIN: no thrust
    assert idle.throttle == 0.0 and idle.euler_rad == (0.0, 0.0, 0.7)
    (stop,) = profile.stop_messages(1, 1)
    assert stop.thrust == 0.0 and stop.get_type() == "SET_ATTITUDE_TARGET"


@pytest.mark.parametrize(
    ("profile", "gains", "spin", "lead", "rms_max_m", "max_m"),
    [
        # k2 6 (ArduCopter SITL tipped over at 12): measured 3.87 cm RMS, 5.7 cm max.
        ("ardupilot-guided", ARDUCOPTER_GAINS, (0.15, 0.95), (0.0, 0.0, 0.0), 0.045, 0.065),
        # The goal, 3 cm RMS under the gust; measured 2.28 cm.
        ("px4-offboard", PX4_GAINS, (0.0, 1.0), (1 / 6.5, 1 / 6.5, 0.0), 0.03, 0.05),
    ],
)
def test_the_paper_circle_is_tracked_through_the_autopilots_inner_loop(  # type: ignore[no-untyped-def]
    config: Config, profile, gains, spin, lead, rms_max_m, max_m
) -> None:
    v = config.vehicle
    ctl = position_controller(v, config.gains_for(profile), Mixer(v))
    plant = Plant(v, config.sim, PaperGust(), Mixer(v))
    traj = paper_circle()
    plant.reset(pos_m=traj.sample(0.0).pos_m, hover=True)
    ctl.reset(plant.measure())
    inner = InnerLoop(gains, Mixer(v), ThrottleMap(v.pwm_min_us, v.pwm_max_us, *spin))
    rec = fly(ctl, plant, traj, 40.0, 250.0, inner=inner, lead_s=lead, link=LinkTiming())
    m = metrics(rec)
    assert m.rms_pos_err_m < rms_max_m, m
    assert m.max_pos_err_m < max_m, m


def test_px4_with_the_passthrough_gains_oscillates_against_its_attitude_loop(
    config: Config,
) -> None:
    """Why px4-offboard has its own k2: PX4's attitude loop (P 6.5, no roll/pitch rate
    feed-forward) is too slow for the horizontal k2 = 12 the SMC flies with."""
    v = config.vehicle
    ctl = position_controller(v, config.gains, Mixer(v))
    plant = Plant(v, config.sim, PaperGust(), Mixer(v))
    traj = paper_circle()
    plant.reset(pos_m=traj.sample(0.0).pos_m, hover=True)
    ctl.reset(plant.measure())
    inner = InnerLoop(PX4_GAINS, Mixer(v), ThrottleMap(v.pwm_min_us, v.pwm_max_us, 0.0, 1.0))
    m = metrics(fly(ctl, plant, traj, 30.0, 250.0, inner=inner, lead_s=(1 / 6.5, 1 / 6.5, 0.0)))
    assert m.rms_pos_err_m > 0.05, m  # measured 11 cm: more than twice the tuned flight's


def test_guided_audit_asks_for_thrust_as_thrust_and_the_script_and_passes_the_shipped_parm(
    config: Config,
) -> None:
    cfg = _with_profile(config, "ardupilot-guided")
    defaults = {k: DEFAULT_PARAMS.get(k) for k in
                ("FRAME_CLASS", "SCR_ENABLE", "MAV_GCS_SYSID", "GUID_OPTIONS", "GUID_TIMEOUT",
                 "ATC_ANGLE_BOOST", "ATC_INPUT_TC", "MOT_THST_EXPO", "MOT_SPIN_MIN",
                 "MOT_SPIN_MAX", "MOT_PWM_MIN", "MOT_PWM_MAX")}  # fmt: skip
    required = {f.param for f in audit(cfg, defaults) if f.required}
    assert required == {"SCR_ENABLE", "GUID_OPTIONS", "ATC_ANGLE_BOOST", "ATC_INPUT_TC",
                        "MOT_THST_EXPO"}  # fmt: skip
    loaded = {**defaults, **load_parm(GUIDED_PARM)}
    assert [f.param for f in audit(cfg, loaded) if f.required] == ["quadctl_failover.lua"]
    assert [f for f in audit(cfg, loaded, float(SCRIPT_VERSION)) if f.required] == []


def test_px4_audit_asks_for_land_on_offboard_loss_and_names_a_wrong_system_id(
    config: Config,
) -> None:
    """PX4's defaults hold everything but the offboard-loss action: Position (0) waits for a
    pilot's sticks; the shipped file's Land (4) lands."""
    defaults = dict(px4.DEFAULT_PARAMS)
    found = audit(_with_profile(config, "px4-offboard", 1), defaults)
    assert [(f.param, f.found) for f in found if f.required] == [("COM_OBL_RC_ACT", 0.0)]
    params: dict[str, float | None] = {**defaults, "COM_OBL_RC_ACT": 4.0}
    assert [f for f in audit(_with_profile(config, "px4-offboard", 1), params) if f.required] == []
    wrong = [f for f in audit(_with_profile(config, "px4-offboard", 255), params) if f.required]
    assert [f.param for f in wrong] == ["MAV_SYS_ID"]
    terminate = {**params, "COM_OBL_RC_ACT": 6.0}
    found = audit(_with_profile(config, "px4-offboard", 1), terminate)
    assert [f.param for f in found if f.required] == ["COM_OBL_RC_ACT"]
