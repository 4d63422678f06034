from __future__ import annotations

from pathlib import Path

import pytest

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.core.params import Config

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO / "config" / "s500.yaml"
# What the README tells a user to load into ArduPilot; the simulated one gets it too.
AUTOPILOT_PARAMS = REPO / "config" / "ardupilot" / "quadctl-passthrough.parm"


@pytest.fixture(scope="session")
def config() -> Config:
    return load_config(DEFAULT_CONFIG)


@pytest.fixture(scope="session")
def mixer(config: Config) -> Mixer:
    return Mixer(config.vehicle)
