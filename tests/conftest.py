from __future__ import annotations

from pathlib import Path

import pytest

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.core.params import Config

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO / "config" / "s500.yaml"


@pytest.fixture(scope="session")
def config() -> Config:
    return load_config(DEFAULT_CONFIG)


@pytest.fixture(scope="session")
def mixer(config: Config) -> Mixer:
    return Mixer(config.vehicle)
