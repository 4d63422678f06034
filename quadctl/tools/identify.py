"""Motor identification from test-stand data: the eq. 82 polynomial and the eq. 83 line.

Input: a CSV exported by an RCbenchmark Series 1580 (columns "ESC signal (µs)",
"Thrust (kgf)" or "Thrust (N)" or "Thrust (gf)", "Torque (N·m)" or "Torque (N·mm)"), or a
plain CSV with columns ``pwm_us``, ``thrust_n``, ``torque_n_m``. Fits, by least squares:

    eq. 82   PW(µs) = a2 f² + a1 f + a0        (f = thrust, N)
    eq. 83   f = slope · τ + offset            (τ = reaction torque, N m)

and refuses a polynomial that is not increasing over the measured thrust range (the
mixer needs its inverse there). The result is a YAML fragment for the vehicle config.

A quadratic cannot follow every motor over 0..100 % thrust (ArduPilot's own motor model,
thrust ∝ 0.35 c + 0.65 c², leaves 12 µs RMS and a0 40 µs off). ``thrust_range_n`` fits
only the points in the range the vehicle flies in (hover ± its control authority), and
the report says where the fit is worst.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

G0 = 9.80665  # standard gravity: kgf → N

_PWM = {"esc signal (µs)": 1.0, "esc signal (us)": 1.0, "pwm_us": 1.0}
_THRUST = {"thrust (kgf)": G0, "thrust (n)": 1.0, "thrust (gf)": G0 / 1000.0, "thrust_n": 1.0}
_TORQUE = {
    "torque (n·m)": 1.0,
    "torque (n m)": 1.0,
    "torque (nm)": 1.0,
    "torque (n·mm)": 1e-3,
    "torque_n_m": 1.0,
}
MIN_POINTS = 6


class IdentifyError(ValueError):
    """Unusable bench data or fit; the message names file, column or row."""


@dataclass(frozen=True)
class Fit:
    a2: float
    a1: float
    a0: float
    pwm_r2: float
    pwm_rms_us: float
    slope: float
    offset: float
    torque_r2: float
    torque_rms_n: float
    thrust_range_n: tuple[float, float]  # of the points fitted
    pwm_range_us: tuple[float, float]
    points: int  # fitted
    worst_residual_us: float  # measured − fitted PW at the fitted point farthest from the fit
    worst_thrust_n: float  # where that is
    points_outside: int = 0  # measured but outside the thrust range asked for
    outside_rms_us: float = math.nan  # the fit's RMS residual there (it was not fitted)

    def yaml_fragment(self) -> str:
        return (
            f"# identified from {self.points} test-stand points, "
            f"thrust {self.thrust_range_n[0]:.2f}..{self.thrust_range_n[1]:.2f} N, "
            f"PW {self.pwm_range_us[0]:.0f}..{self.pwm_range_us[1]:.0f} us\n"
            f"# eq. 82 fit: R^2 {self.pwm_r2:.5f}, RMS residual {self.pwm_rms_us:.2f} us; "
            f"eq. 83 fit: R^2 {self.torque_r2:.5f}, RMS residual {self.torque_rms_n:.4f} N\n"
            "vehicle:\n"
            "  pwm_poly_us:\n"
            f"    a2: {self.a2:.6g}\n"
            f"    a1: {self.a1:.6g}\n"
            f"    a0: {self.a0:.6g}\n"
            f"  reaction_torque_slope_n_per_n_m: {self.slope:.6g}\n"
            f"  reaction_torque_offset_n: {self.offset:.6g}\n"
        )


def _column(
    header: list[str], names: dict[str, float], what: str, source: str
) -> tuple[int, float]:
    lowered = [h.strip().lower() for h in header]
    for name, scale in names.items():
        if name in lowered:
            return lowered.index(name), scale
    raise IdentifyError(
        f"{source}: no {what} column (looked for {', '.join(names)}); found {', '.join(header)}"
    )


def load_bench_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pwm_us, thrust_n, torque_n_m) from a bench CSV, units converted to µs, N, N m."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise IdentifyError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise IdentifyError(f"{p}: empty file")
    header = rows[0]
    ip, sp = _column(header, _PWM, "ESC signal (pulse width)", str(p))
    it, st = _column(header, _THRUST, "thrust", str(p))
    iq, sq = _column(header, _TORQUE, "torque", str(p))
    data = []
    for line, row in enumerate(rows[1:], start=2):
        try:
            values = [float(row[i]) for i in (ip, it, iq)]
        except (ValueError, IndexError) as exc:
            raise IdentifyError(f"{p}: line {line}: not a number in {row!r}") from exc
        if not all(math.isfinite(v) for v in values):
            raise IdentifyError(f"{p}: line {line}: non-finite value in {row!r}")
        data.append((values[0] * sp, values[1] * st, abs(values[2] * sq)))
    if len(data) < MIN_POINTS:
        raise IdentifyError(f"{p}: {len(data)} data rows; a fit needs at least {MIN_POINTS}")
    arr = np.array(data)
    return arr[:, 0], arr[:, 1], arr[:, 2]


def _r2(y: np.ndarray, fitted: np.ndarray) -> float:
    ss_res = float(np.sum((y - fitted) ** 2))
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - ss_res / ss_tot if ss_tot > 0 else math.nan


def fit(
    pwm_us: np.ndarray,
    thrust_n: np.ndarray,
    torque_n_m: np.ndarray,
    source: str = "data",
    thrust_range_n: tuple[float, float] | None = None,
) -> Fit:
    """Least-squares fits of eq. 82 and eq. 83; with ``thrust_range_n`` (N), over the points
    whose thrust lies in it only."""
    all_pwm, all_thrust = pwm_us, thrust_n
    outside = np.zeros(len(thrust_n), dtype=bool)
    if thrust_range_n is not None:
        lo, hi = thrust_range_n
        outside = (thrust_n < lo) | (thrust_n > hi)
        if int((~outside).sum()) < MIN_POINTS:
            raise IdentifyError(
                f"{source}: {int((~outside).sum())} points with thrust in {lo:g}..{hi:g} N; "
                f"a fit needs at least {MIN_POINTS}"
            )
        pwm_us, thrust_n, torque_n_m = pwm_us[~outside], thrust_n[~outside], torque_n_m[~outside]
    if np.ptp(thrust_n) <= 0 or np.ptp(torque_n_m) <= 0:
        raise IdentifyError(f"{source}: thrust and torque must vary over the test")
    a2, a1, a0 = np.polyfit(thrust_n, pwm_us, 2)
    fmin, fmax = float(thrust_n.min()), float(thrust_n.max())
    # Increasing over [fmin, fmax]: the derivative 2 a2 f + a1 is linear, so check the ends.
    if min(2 * a2 * fmin + a1, 2 * a2 * fmax + a1) <= 0:
        raise IdentifyError(
            f"{source}: fitted PW = {a2:.4g} f² + {a1:.4g} f + {a0:.4g} is not increasing over "
            f"the measured thrust {fmin:.2f}..{fmax:.2f} N: the mixer could not invert it"
        )
    pw_fit = np.polyval([a2, a1, a0], thrust_n)
    slope, offset = np.polyfit(torque_n_m, thrust_n, 1)
    if slope <= 0:
        raise IdentifyError(f"{source}: thrust does not grow with torque (slope {slope:.4g})")
    f_fit = np.polyval([slope, offset], torque_n_m)
    residual = pwm_us - pw_fit
    worst = int(np.argmax(np.abs(residual)))
    outside_rms = math.nan
    if outside.any():
        off = all_pwm[outside] - np.polyval([a2, a1, a0], all_thrust[outside])
        outside_rms = float(np.sqrt(np.mean(off**2)))
    return Fit(
        float(a2), float(a1), float(a0),
        _r2(pwm_us, pw_fit), float(np.sqrt(np.mean(residual**2))),
        float(slope), float(offset),
        _r2(thrust_n, f_fit), float(np.sqrt(np.mean((thrust_n - f_fit) ** 2))),
        (fmin, fmax), (float(pwm_us.min()), float(pwm_us.max())), len(pwm_us),
        float(residual[worst]), float(thrust_n[worst]), int(outside.sum()), outside_rms,
    )  # fmt: skip


def plot_fit(
    pwm_us: np.ndarray, thrust_n: np.ndarray, torque_n_m: np.ndarray, result: Fit, out: Path
) -> Path:
    from quadctl.tools.plotting import _pyplot

    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    f = np.linspace(result.thrust_range_n[0], result.thrust_range_n[1], 200)
    a.plot(thrust_n, pwm_us, ".", ms=4, label="bench")
    a.plot(
        f,
        np.polyval([result.a2, result.a1, result.a0], f),
        label=f"eq. 82 fit (R² {result.pwm_r2:.4f})",
    )
    a.set_xlabel("thrust (N)")
    a.set_ylabel("pulse width (µs)")
    t = np.linspace(torque_n_m.min(), torque_n_m.max(), 200)
    b.plot(torque_n_m, thrust_n, ".", ms=4, label="bench")
    b.plot(t, result.slope * t + result.offset, label=f"eq. 83 fit (R² {result.torque_r2:.4f})")
    b.set_xlabel("reaction torque (N m)")
    b.set_ylabel("thrust (N)")
    for ax in (a, b):
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
