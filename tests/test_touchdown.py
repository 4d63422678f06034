"""Touchdown while landing (``Flight._touchdown``): by the estimate's height, or by the
autopilot's own land detector when a barometer's drift holds the estimate above the ground,
never from higher than AUTOPILOT_LANDED_TRUSTED_M."""

from __future__ import annotations

from typing import Any

import pytest

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import ndo_controller
from quadctl.core.types import VehicleState
from quadctl.daemon.flight import (
    AUTOPILOT_LANDED_TRUSTED_M,
    TOUCHDOWN_HEIGHT_M,
    TOUCHDOWN_HOLD_S,
    Flight,
    State,
)
from tests.conftest import DEFAULT_CONFIG

CONFIG = load_config(DEFAULT_CONFIG)


def landing(on_ground: bool) -> tuple[Flight, list[dict[str, Any]], list[bool]]:
    """A flight landing, the take-off point at 0; its events and its disarm requests."""
    mixer = Mixer(CONFIG.vehicle)
    events: list[dict[str, Any]] = []
    disarms: list[bool] = []
    flight = Flight(CONFIG, ndo_controller(CONFIG.vehicle, CONFIG.gains, mixer), mixer,
                    t0_s=0.0, emit=lambda kind, **f: events.append({"kind": kind, **f}),
                    on_disarm=disarms.append)  # fmt: skip
    flight.confirm_armed(mode=20, at_s=0.0)
    flight.state = State.LANDING
    flight.autopilot_on_ground = on_ground
    return flight, events, disarms


def at(height_m: float, climb_m_s: float = 0.0) -> VehicleState:
    return VehicleState((0.0, 0.0, height_m), (0.0, 0.0, climb_m_s), (0.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0))  # fmt: skip


def hold(flight: Flight, state: VehicleState, seconds: float) -> bool:
    """``_touchdown`` at 250 Hz for ``seconds``: whether the last tick was on the ground."""
    touched = False
    for k in range(round(seconds * 250)):
        touched = flight._touchdown(k / 250, state)
    return touched


@pytest.mark.parametrize(
    ("height_m", "on_ground", "landed", "by"),
    [
        (0.0, False, True, "height"),  # the estimate at the ground
        (0.3, False, False, None),  # a barometer 0.3 m high, no word from the autopilot
        (0.3, True, True, "autopilot"),  # ...and its land detector says on the ground
        (AUTOPILOT_LANDED_TRUSTED_M + 0.1, True, False, None),  # too high to trust it
    ],
)
def test_touchdown_by_height_or_by_the_autopilots_land_detector_near_the_ground(
    height_m: float, on_ground: bool, landed: bool, by: str | None
) -> None:
    flight, events, disarms = landing(on_ground)
    hold(flight, at(height_m), TOUCHDOWN_HOLD_S + 0.1)
    assert flight.landed is landed
    assert disarms == ([False] if landed else [])  # a disarm asked once, not forced
    assert [e.get("by") for e in events if e["kind"] == "landed"] == ([by] if landed else [])


def test_a_vehicle_still_moving_has_not_touched_down_whatever_the_autopilot_says() -> None:
    """The estimate sinking at 0.2 m/s (a barometer running away on the ground, or still
    descending): no touchdown, by height or by the land detector."""
    flight, _, _ = landing(on_ground=True)
    assert not hold(flight, at(TOUCHDOWN_HEIGHT_M - 0.1, climb_m_s=-0.2), 1.0)
    assert not flight.landed
