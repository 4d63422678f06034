"""The paper's central claim, in process: eq. 84 circle under the Sec. VII gust for 40 s at 250 Hz.

The paper's claims (NDO RMS ≤ 2.0 cm, max ≤ 4.0 cm over t ∈ [10, 40] s; ≤ 3.0 cm with +20 %
mass and inertia in the plant; baseline ≥ 5× the NDO RMS) hold with room: with
config/s500.yaml this deterministic run (no noise: the same numbers on any load) measures
1.54 / 2.22 cm, 1.86 cm, 7.5× and the observer leaving 5.6 % of the gust. Each bound below
is the tighter of the claim and 1.5× the measured value, so a change that costs the
controller half its margin fails here before the claim itself breaks.
"""

from __future__ import annotations

import pytest

from quadctl.settings import Config
from quadctl.sim.scenario import metrics, paper_scenario


@pytest.fixture(scope="module")
def nominal(config: Config):  # type: ignore[no-untyped-def]
    return {kind: metrics(paper_scenario(config, kind), 10.0, 40.0) for kind in ("ndo", "baseline")}


def test_ndo_controller_tracks_within_2cm_rms_and_3_3cm_max(nominal) -> None:  # type: ignore[no-untyped-def]
    m = nominal["ndo"]
    assert m.rms_pos_err_m <= 0.020  # the claim (1.5 × 1.54 cm = 2.3 cm is looser)
    assert m.max_pos_err_m <= 0.033  # 1.5 × 2.22 cm, inside the claimed 4 cm


def test_baseline_error_is_at_least_five_times_the_ndo_error(nominal) -> None:  # type: ignore[no-untyped-def]
    assert nominal["baseline"].rms_pos_err_m >= 5.0 * nominal["ndo"].rms_pos_err_m


def test_observer_estimates_the_gust(nominal) -> None:  # type: ignore[no-untyped-def]
    # The gust's d_p has an RMS norm of ~3.6 m/s²; the observer must remove most of it:
    # 5.6 % of it left, bound 1.5 times that.
    assert nominal["ndo"].rms_dist_pos_err_m_s2 < 0.083 * nominal["baseline"].rms_dist_pos_err_m_s2


def test_motor_commands_stay_inside_the_pwm_range(config: Config, nominal) -> None:  # type: ignore[no-untyped-def]
    m = nominal["ndo"]
    assert config.vehicle.pwm.a0_us <= m.pwm_min_us and m.pwm_max_us <= config.vehicle.pwm_max_us


def test_ndo_controller_with_20_percent_heavier_plant(config: Config) -> None:
    m = metrics(paper_scenario(config, "ndo", mass_factor=1.2, inertia_factor=1.2), 10.0, 40.0)
    assert m.rms_pos_err_m <= 0.028  # 1.5 × 1.86 cm, inside the claimed 3 cm
