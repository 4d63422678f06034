"""Motor identification recovers the paper's eq. 82/83 from synthetic bench data."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from quadctl.tools.identify import IdentifyError, fit, load_bench_csv
from tests.conftest import REPO

BENCH = REPO / "tests" / "data" / "bench_rcbenchmark.csv"


def test_fit_recovers_the_paper_coefficients() -> None:
    """Tolerances are 4σ of the fit's scatter over 200 noise seeds of the same generator
    (σ: a2 0.12, a1 0.87, a0 1.3 µs, slope 0.13, offset 0.006)."""
    r = fit(*load_bench_csv(BENCH))
    assert r.a2 == pytest.approx(-13.0701, abs=0.5)
    assert r.a1 == pytest.approx(227.6249, abs=3.5)
    assert r.a0 == pytest.approx(1036.3, abs=5.5)
    assert r.slope == pytest.approx(72.17, abs=0.55)
    assert r.offset == pytest.approx(-0.047, abs=0.025)
    assert r.pwm_r2 > 0.999 and r.torque_r2 > 0.999
    assert r.points == 86 and r.thrust_range_n[1] > 6.0


def test_cli_writes_a_config_fragment_that_loads(tmp_path: Path) -> None:
    out = tmp_path / "motors.yaml"
    png = tmp_path / "fit.png"
    res = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "identify", str(BENCH), "--out", str(out), "--plot", str(png)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "eq. 82: PW = -13.1" in res.stdout and "R^2 0.99" in res.stdout
    frag = yaml.safe_load(out.read_text())["vehicle"]
    # The fragment drops into the vehicle config and passes its checks.
    config = yaml.safe_load((REPO / "config" / "s500.yaml").read_text())
    config["vehicle"].update(frag)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump(config))
    check = subprocess.run([sys.executable, "-m", "quadctl.cli", "check-config", str(cfg_path), "--allow-placeholder"],
                           capture_output=True, text=True, timeout=60)  # fmt: skip
    assert check.returncode == 0, check.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("ESC signal (µs),Torque (N·m)\n1100,0.01\n", "no thrust column"),
        (
            "pwm_us,thrust_n,torque_n_m\n1100,abc,0.01\n" + "1200,1,0.02\n" * 6,
            "line 2: not a number",
        ),
        (
            "pwm_us,thrust_n,torque_n_m\n1100,0.5,0.01\n1200,1.0,0.02\n",
            "2 data rows; a fit needs at least 6",
        ),
        ("pwm_us,thrust_n,torque_n_m\n1100,nan,0.01\n" + "1200,1,0.02\n" * 6, "line 2: non-finite"),
        ("", "empty file"),
    ],
)
def test_bad_csv_is_rejected_clearly(tmp_path: Path, content: str, message: str) -> None:
    p = tmp_path / "bench.csv"
    p.write_text(content)
    with pytest.raises(IdentifyError, match=message) as info:
        load_bench_csv(p)
    assert str(info.value).startswith(str(p))


def test_non_monotonic_fit_is_refused(tmp_path: Path) -> None:
    import numpy as np

    f = np.linspace(0.5, 8.0, 20)
    pwm = 1000 + 300 * f - 30 * f**2  # peaks at 5 N: not invertible over 0.5..8 N
    with pytest.raises(IdentifyError, match="not increasing over the measured thrust"):
        fit(pwm, f, f / 72.0)


def test_cli_bad_csv_exits_6(tmp_path: Path) -> None:
    p = tmp_path / "bad.csv"
    p.write_text("a,b\n1,2\n")
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "identify", str(p)],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 6
    assert f"{p}: no ESC signal (pulse width) column" in res.stderr


def _ardupilot_motor_model() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ArduPilot SITL's motor (SIM_Motor.cpp): c = (PW − 1150)/800, thrust ∝ 0.35 c + 0.65 c²
    (MOT_THST_EXPO 0.65), 7 N at full command; noise-free, so the residuals are the model's."""
    pwm = np.linspace(1150.0, 1950.0, 81)
    c = (pwm - 1150.0) / 800.0
    thrust = 7.0 * (0.35 * c + 0.65 * c**2)
    return pwm, thrust, thrust / 72.0 + 0.0005


def test_a_fit_over_the_flown_thrust_range_follows_a_motor_the_quadratic_cannot() -> None:
    """Over 0..100 % the quadratic is 13 µs RMS off and its a0 38 µs high; over the range a
    vehicle flies in (here 1..5.5 N) it is within 2.5 µs RMS and 6.5 µs at worst."""
    full = fit(*_ardupilot_motor_model())
    assert full.pwm_rms_us == pytest.approx(13.0, abs=0.5)
    assert full.a0 - 1150.0 == pytest.approx(37.8, abs=0.5)
    assert full.worst_thrust_n == 0.0 and full.points_outside == 0  # worst at zero thrust
    flown = fit(*_ardupilot_motor_model(), thrust_range_n=(1.0, 5.5))
    assert flown.pwm_rms_us < 2.5 and abs(flown.worst_residual_us) < 6.5
    assert flown.thrust_range_n[0] >= 1.0 and flown.thrust_range_n[1] <= 5.5
    assert flown.points_outside == 81 - flown.points and flown.outside_rms_us > 20.0
    with pytest.raises(
        IdentifyError, match=r"bench.csv: 2 points with thrust in 6.8..7 N; a fit needs at least 6"
    ):
        fit(*_ardupilot_motor_model(), "bench.csv", thrust_range_n=(6.8, 7.0))


def test_cli_thrust_range_reports_where_the_fit_is_worst(tmp_path: Path) -> None:
    pwm, thrust, torque = _ardupilot_motor_model()
    csv = tmp_path / "ap.csv"
    csv.write_text("pwm_us,thrust_n,torque_n_m\n" + "".join(
        f"{p},{f},{q}\n" for p, f, q in zip(pwm, thrust, torque, strict=True)))  # fmt: skip
    res = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "identify", str(csv), "--thrust-range", "1,5.5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "eq. 82 worst: " in res.stdout and "points outside --thrust-range" in res.stdout
