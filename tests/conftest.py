from __future__ import annotations

from pathlib import Path

import pytest

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.settings import Config

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO / "config" / "s500.yaml"
# s500.yaml with the realistic envelope's gains over it (issue 22)
REALISTIC_CONFIG = REPO / "config" / "s500-realistic.yaml"
# What the README tells a user to load into ArduPilot; the simulated one gets it too.
AUTOPILOT_PARAMS = REPO / "config" / "ardupilot" / "quadctl-passthrough.parm"
PX4_PARAMS = REPO / "config" / "px4" / "quadctl-offboard.params"  # the same, for PX4
# The telemetry timeout the real-time flights on the built-in sim run with (tests.rig), where
# the shipped config has 0.1 s. (The real-firmware tier flies the shipped 0.1 s, its firmware
# at SCHED_FIFO as an autopilot's own board: tests/sitl/session.py.) On a busy 2-vCPU VM the
# host holds one vCPU for up to ~0.1 s (measured with a spinner per core: a SCHED_FIFO
# sleeper woke 99.5 ms late, steal 3.5 %; in another hour the same load gave 1.1 ms and
# 0.1 %). The peer on the held vCPU goes silent while the daemon on the other one is awake
# to see it, and the 0.1 s rule fires as designed, on a stall that a Pixhawk's UART does not
# have. 0.3 s rides three such stalls.
# The tests about the timeout itself fly the shipped value (``telemetry_timeout_s=None``),
# and tests/test_flight_virtual.py pins it in virtual time, where no host can stall.
RIG_TELEMETRY_TIMEOUT_S = 0.3
# The state transitions of a flight from arm to disarm with nothing gone wrong, in order.
A_WHOLE_FLIGHT = [
    ("ready", "armed"),
    ("armed", "takeoff"),
    ("takeoff", "hold"),
    ("hold", "tracking"),
    ("tracking", "hold"),
    ("hold", "landing"),
    ("landing", "disarmed"),
]


@pytest.fixture(scope="session")
def config() -> Config:
    return load_config(DEFAULT_CONFIG)


@pytest.fixture(scope="session")
def mixer(config: Config) -> Mixer:
    return Mixer(config.vehicle)


@pytest.fixture(scope="session")
def circle_flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two real flights, flown once for the suite (the end-to-end test and replay's tests
    read them): the paper's circle for 22 s under the gust, landed and disarmed
    ("complete"); then a second take-off, its daemon and writer SIGKILLed in hold ("cut")."""
    from tests.rig import rig

    tmp = tmp_path_factory.mktemp("circle")
    with rig(tmp, "--gust", "paper") as r:
        complete = Path(r.fly_to_hold(1.0))
        circle = {"trajectory": {"type": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 0.5,
                                 "period_s": 40.0, "duration_s": 22.0}}  # fmt: skip
        assert r.upload(circle, "paper circle")["ok"]
        start = r.ok("start")
        r.wait_state({"hold"}, start["duration_s"] + 10)
        r.ok("land")
        r.wait_state({"disarmed", "ready"}, 30)
        cut = Path(r.fly_to_hold())
        r.wait_ticks(250)  # a second of hold logged
        r.kill_daemon_and_writer()
    return {"complete": complete, "cut": cut, "tmp": tmp}
