"""Closed loop over real MAVLink: telemetry in, the core controller, passthrough PWM out.

A small harness, not the daemon: it reads ATTITUDE and LOCAL_POSITION_NED through
quadctl's link, runs the controller at 250 Hz on absolute deadlines, sends
RC_CHANNELS_OVERRIDE through the ardupilot-passthrough profile, and takes the simulated
vehicle (a separate process, real time) from the ground to 1 m and holds it for 10 s.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.config import load_config
from quadctl.core.control.controller import ndo_controller
from quadctl.core.trajectory import Hover, TrajectorySequence, takeoff
from quadctl.mavlink.codec import vehicle_state
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.profiles import ArduPilotPassthrough
from tests.conftest import AUTOPILOT_PARAMS, DEFAULT_CONFIG
from tests.simproc import sim_process

MAV = mavlink2
RATE_HZ = 250.0
TAKEOFF_S = 3.0
HOLD_S = 10.0


async def hover_over_link(port: int) -> tuple[np.ndarray, np.ndarray]:
    cfg = load_config(DEFAULT_CONFIG)
    v = cfg.vehicle
    profile = ArduPilotPassthrough(
        tuple(m.output_channel for m in v.motors), v.pwm_min_us, v.pwm_max_us
    )
    link = MavlinkLink(
        f"udpout:127.0.0.1:{port}",
        system_id=profile.system_id,
        streams={"ATTITUDE": RATE_HZ, "LOCAL_POSITION_NED": RATE_HZ},
    )
    async with link:
        deadline = time.monotonic() + 5
        while (
            link.latest_attitude() is None or link.latest_position() is None
        ) and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert await link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
        att, pos = link.latest_attitude(), link.latest_position()
        assert att is not None and pos is not None
        state = vehicle_state(att, pos)
        ground = state.pos_m
        traj = TrajectorySequence(
            [
                takeoff(ground, 1.0, TAKEOFF_S, yaw_rad=state.euler_rad[2]),
                Hover((ground[0], ground[1], ground[2] + 1.0), yaw_rad=state.euler_rad[2]),
            ]
        )
        ctl = ndo_controller(v, cfg.gains)
        ctl.reset(state, thrust_n=v.weight_n)
        period = 1.0 / RATE_HZ
        t0 = time.monotonic()
        last = t0 - period
        times, errors = [], []
        k = 0
        while True:
            now = time.monotonic()
            t = now - t0
            if t > TAKEOFF_S + HOLD_S:
                break
            att, pos = link.latest_attitude(), link.latest_position()
            assert att is not None and pos is not None
            state = vehicle_state(att, pos)
            ref = traj.sample(t)
            out = ctl.step(state, ref, min(max(now - last, 0.5 * period), 2 * period))
            last = now
            for msg in profile.motor_messages(
                out.pwm_us, link.target_system or 1, link.target_component
            ):
                link.send(msg)
            times.append(t)
            errors.append(np.subtract(ref.pos_m, state.pos_m))
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period - time.monotonic()))
        for msg in profile.stop_messages(link.target_system or 1, link.target_component):
            link.send(msg)
        await link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    return np.array(times), np.array(errors)


def test_harness_hovers_the_simulated_vehicle_at_1m_within_5cm() -> None:
    with sim_process("--ekf-settle", "0", "--params", str(AUTOPILOT_PARAMS)) as (port,):
        t, err = asyncio.run(hover_over_link(port))
    hold = t >= TAKEOFF_S + 1.0  # a second after the take-off segment ends
    dist = np.linalg.norm(err[hold], axis=1)
    assert hold.sum() > 0.9 * RATE_HZ * (HOLD_S - 1.0)  # the loop kept (nearly) its rate
    assert dist.max() < 0.05, f"max hover error {dist.max():.3f} m"
    assert math.isfinite(dist.mean())
