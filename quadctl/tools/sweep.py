"""``quadctl sweep``: one config flown in process across scenarios and seeds, in parallel.

A flight is a pure function of (config, gains, scenario, seed): the in-process plant and
controller of ``sim.scenario``, faster than real time. ``fly_task`` takes and returns plain
data, so the same task runs in a local process pool (the default: all cores) or on a Ray
cluster (``ray_address``; ``pip install quadctl[cluster]``), and the results are the same
either way, bit for bit.

Per flight: tracking RMS and max over t ≥ 10 s (or the second half of a shorter flight),
the PWM step RMS (RMS of the tick-to-tick change, all motors: motor smoothness), single-
tick spikes per second (``summary.pwm_steps``), the time at a motor limit, and whether it
failed: non-finite commands, an error beyond ``FAIL_ERR_M``, or a tilt beyond
``FAIL_TILT_DEG`` (where the daemon would cut).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import ndo_controller
from quadctl.core.params import Gains
from quadctl.core.trajectory import paper_circle
from quadctl.settings import Config
from quadctl.sim.disturbance import Combined, Disturbance, PaperGust, Turbulence, Wind
from quadctl.sim.plant import Plant
from quadctl.sim.scenario import LinkTiming, fly, mismatched
from quadctl.tools.summary import pwm_steps

FAIL_ERR_M = 1.0  # a flight off its reference by this much has failed
FAIL_TILT_DEG = 60.0  # the daemon's default tilt cut (daemon.failsafe.tilt_max_deg)
SKIP_S = 10.0  # tracking is judged after this (the paper's transient)


@dataclass(frozen=True)
class Scenario:
    """One kind of flight: the paper's circle under some disturbance, link and plant."""

    name: str
    duration_s: float = 40.0
    paper_gust: bool = False
    wind_m_s: float = 0.0  # constant wind from the north
    turbulence_m_s: float = 0.0  # Dryden-like gusts (first order), per-axis std
    link: bool = False  # telemetry as a real link delivers it (sim.scenario.LinkTiming)
    latency_s: float = 0.002  # with ``link``: the largest delivery delay
    noise: tuple[float, float, float] = (0.0, 0.0, 0.0)  # position m, angle rad, rate rad/s
    motor_tau_s: float = 0.0  # first-order motor lag
    mass_factor: float = 1.0  # plant against controller
    inertia_factor: float = 1.0


# The default set: each of the issue's disturbances, and the plant off the model both ways.
SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("paper", paper_gust=True),
        Scenario("wind", wind_m_s=3.0, turbulence_m_s=1.0),
        Scenario("noisy-link", link=True, noise=(0.001, 0.0005, 0.003)),  # a quiet EKF
        Scenario("latency", paper_gust=True, link=True, latency_s=0.008),
        Scenario("motor-lag", paper_gust=True, motor_tau_s=0.02),
        Scenario("heavy", paper_gust=True, mass_factor=1.3, inertia_factor=1.3),
        Scenario("light", paper_gust=True, mass_factor=0.7, inertia_factor=0.7),
    )
}


# The realistic envelope (issue 22): what a real S500 has, each dimension at its extreme and
# then together. Motor lag 20–50 ms (ESC and rotor spin-up), 2–10 ms of UART and stream
# latency, an EKF with millimetres of position noise under motion capture and centimetres on
# GPS, ±30 % mass and inertia against the model, wind with turbulence. "quiet" is the
# smoothness goal's vehicle: a quiet EKF (1 mm, 0.5 mrad) on a real link with real motors.
QUIET_EKF = (0.001, 0.0005, 0.003)
NOISY_EKF = (0.005, 0.001, 0.005)  # position m, angle rad, rate rad/s
GPS_EKF = (0.02, 0.001, 0.005)


def _on_real_hardware(name: str, noise: tuple[float, float, float], **kw: Any) -> Scenario:
    """A real link (5 ms of latency) and real motors (30 ms of lag)."""
    return Scenario(name, link=True, latency_s=0.005, motor_tau_s=0.03, noise=noise, **kw)


ENVELOPE: dict[str, Scenario] = {
    s.name: s
    for s in (
        _on_real_hardware("quiet", QUIET_EKF),
        Scenario("lag-50ms", paper_gust=True, motor_tau_s=0.05),
        Scenario("latency-10ms", paper_gust=True, link=True, latency_s=0.010),
        Scenario("ekf-5mm", link=True, noise=NOISY_EKF),
        Scenario("ekf-gps", link=True, noise=GPS_EKF),
        Scenario("mass+30%", paper_gust=True, mass_factor=1.3, inertia_factor=1.3),
        Scenario("mass-30%", paper_gust=True, mass_factor=0.7, inertia_factor=0.7),
        _on_real_hardware("turbulence", QUIET_EKF, wind_m_s=3.0, turbulence_m_s=1.0),
        Scenario("worst-heavy", wind_m_s=3.0, turbulence_m_s=1.0, link=True, latency_s=0.010,
                 motor_tau_s=0.05, noise=NOISY_EKF, mass_factor=1.3, inertia_factor=1.3),
        Scenario("worst-light", wind_m_s=3.0, turbulence_m_s=1.0, link=True, latency_s=0.010,
                 motor_tau_s=0.05, noise=NOISY_EKF, mass_factor=0.7, inertia_factor=0.7),
        Scenario("worst-gps", wind_m_s=3.0, turbulence_m_s=1.0, link=True, latency_s=0.010,
                 motor_tau_s=0.05, noise=GPS_EKF),
    )
}  # fmt: skip


@dataclass(frozen=True)
class Task:
    """One flight to make: plain data, so it pickles to a process or a Ray worker."""

    config_path: str
    scenario: Scenario
    seed: int
    gains: dict[str, Any] | None = None  # Gains fields to use instead of the config's
    tag: str = ""  # the caller's label (e.g. a tuning trial)


@dataclass(frozen=True)
class Result:
    scenario: str
    seed: int
    tag: str
    rms_m: float
    max_m: float
    pwm_step_rms_us: float
    spikes_per_s: float
    motor_limit_fraction: float
    failed: str  # why it failed, "" if it did not
    cpu_s: float


def gains_from(base: Gains, fields: dict[str, Any] | None) -> Gains:
    """``base`` with ``fields`` over it; ``{"schedule": {"quiet": {...}}}`` replaces fields
    of the schedule's quiet set (``tune``'s search of it)."""
    if not fields:
        return base

    def values(of: dict[str, Any]) -> dict[str, Any]:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in of.items()}

    top = values({k: v for k, v in fields.items() if k != "schedule"})
    if "schedule" in fields:
        if base.schedule is None:
            raise ValueError("the gains have no schedule to set the quiet set of")
        quiet = replace(base.schedule.quiet, **values(fields["schedule"]["quiet"]))
        top["schedule"] = replace(base.schedule, quiet=quiet)
    return replace(base, **top)


def fly_task(task: Task) -> Result:
    """Fly one task; never raises for a bad flight (a failure is a result)."""
    t0 = time.process_time()
    config = load_config(task.config_path)
    gains = gains_from(config.gains, task.gains)
    sc = task.scenario
    v = config.vehicle
    sim = replace(config.sim, motor_time_constant_s=sc.motor_tau_s)
    parts: list[Disturbance] = []
    if sc.paper_gust:
        parts.append(PaperGust())
    if sc.wind_m_s or sc.turbulence_m_s:
        turb = (
            Turbulence((sc.turbulence_m_s,) * 3, airspeed_m_s=max(sc.wind_m_s, 1.0), seed=task.seed)
            if sc.turbulence_m_s
            else None
        )
        parts.append(Wind((0.0, -sc.wind_m_s, 0.0), sim.drag_n_per_m_s, v.mass_kg, turb))
    disturbance: Disturbance = Combined(parts) if parts else Combined([])
    plant_vehicle = mismatched(v, sc.mass_factor, sc.inertia_factor)
    plant = Plant(plant_vehicle, sim, disturbance, Mixer(plant_vehicle))
    traj = paper_circle()
    plant.reset(pos_m=traj.sample(0.0).pos_m, hover=True)
    ctl = ndo_controller(v, gains, Mixer(v))
    ctl.reset(plant.measure())
    link = LinkTiming(max_latency_s=sc.latency_s, seed=task.seed) if sc.link else None
    try:
        rec = fly(ctl, plant, traj, sc.duration_s, config.loop.rate_hz, link=link,
                  noise=sc.noise, noise_seed=task.seed)  # fmt: skip
    except (ValueError, ArithmeticError) as exc:  # a diverging flight may overflow
        return _failed(task, f"{type(exc).__name__}: {exc}", time.process_time() - t0)
    return _judge(task, config, rec, time.process_time() - t0)


def _failed(task: Task, why: str, cpu_s: float) -> Result:
    nan = math.nan
    return Result(task.scenario.name, task.seed, task.tag, nan, nan, nan, nan, nan, why, cpu_s)


def _judge(task: Task, config: Config, rec: Any, cpu_s: float) -> Result:
    t_from = min(SKIP_S, task.scenario.duration_s / 2)
    sel = rec.t_s >= t_from
    err = np.linalg.norm(rec.pos_ref_m - rec.pos_m, axis=1)
    tilt = np.degrees(
        np.arccos(np.clip(np.cos(rec.euler_rad[:, 0]) * np.cos(rec.euler_rad[:, 1]), -1, 1))
    )
    failed = ""
    if not np.all(np.isfinite(rec.pwm_us)) or not np.all(np.isfinite(err)):
        failed = "non-finite state or command"
    elif err.max() > FAIL_ERR_M:
        failed = f"off the reference by {err.max():.2f} m"
    elif tilt.max() > FAIL_TILT_DEG:
        failed = f"tilted {tilt.max():.0f} deg"
    if failed:
        return _failed(task, failed, cpu_s)
    pwm = rec.pwm_us[sel]
    steps = pwm_steps(pwm, 1.0 / config.loop.rate_hz)
    lo, hi = config.vehicle.pwm_min_us, config.vehicle.pwm_max_us
    at_limit = np.any((pwm <= lo + 1e-6) | (pwm >= hi - 1e-6), axis=1)
    return Result(
        scenario=task.scenario.name,
        seed=task.seed,
        tag=task.tag,
        rms_m=float(np.sqrt(np.mean(err[sel] ** 2))),
        max_m=float(err[sel].max()),
        pwm_step_rms_us=float(np.sqrt(np.mean(np.diff(pwm, axis=0) ** 2))),
        spikes_per_s=steps.spikes_per_s,
        motor_limit_fraction=float(at_limit.mean()),
        failed="",
        cpu_s=cpu_s,
    )


Progress = Callable[[int, int], None]


def eta_progress(label: str, stream: Any = None) -> Progress:
    """A one-line progress bar with the time left, redrawn on stderr (a terminal or not:
    a CI log gets a line per tenth)."""
    import sys

    out = stream if stream is not None else sys.stderr
    t0 = time.monotonic()
    shown = [-1]

    def show(done: int, total: int) -> None:
        frac = done / max(total, 1)
        tty = out.isatty()
        step = int(frac * (100 if tty else 10))
        if step == shown[0] and done < total:
            return
        shown[0] = step
        elapsed = time.monotonic() - t0
        left = elapsed / frac - elapsed if frac > 0 else math.nan
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        line = f"{label} [{bar}] {done}/{total}, {elapsed:.0f} s, ~{left:.0f} s left"
        print(("\r" + line) if tty else line, end="" if tty and done < total else "\n",
              file=out, flush=True)  # fmt: skip

    return show


def run(
    tasks: list[Task],
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Progress | None = None,
) -> list[Result]:
    """Every task's result, in the order of ``tasks``: on ``workers`` local processes (None:
    every core), or on the Ray cluster at ``ray_address`` ("auto" for the local one)."""
    if ray_address is not None:
        return _run_ray(tasks, ray_address, progress)
    results: list[Result | None] = [None] * len(tasks)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(fly_task, t): i for i, t in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futures), 1):
            results[futures[fut]] = fut.result()
            if progress is not None:
                progress(done, len(tasks))
    return [r for r in results if r is not None]


def _run_ray(tasks: list[Task], address: str, progress: Progress | None) -> list[Result]:
    try:
        import ray
    except ImportError as exc:  # an optional extra
        raise RuntimeError("--ray needs Ray: pip install 'quadctl[cluster]'") from exc
    ours = not ray.is_initialized()
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    try:
        return _ray_results(ray, tasks, progress)
    finally:
        if ours:
            ray.shutdown()


def _ray_results(ray: Any, tasks: list[Task], progress: Progress | None) -> list[Result]:
    remote = ray.remote(fly_task)
    refs = [remote.remote(t) for t in tasks]
    index = {ref: i for i, ref in enumerate(refs)}
    results: list[Result | None] = [None] * len(tasks)
    pending = list(refs)
    done = 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            results[index[ref]] = ray.get(ref)
            done += 1
            if progress is not None:
                progress(done, len(tasks))
    return [r for r in results if r is not None]


def tasks_for(
    config_path: str | Path,
    scenarios: Iterable[Scenario],
    seeds: int,
    gains: dict[str, Any] | None = None,
    tag: str = "",
) -> list[Task]:
    return [
        Task(str(config_path), sc, seed, gains, tag) for sc in scenarios for seed in range(seeds)
    ]


@dataclass(frozen=True)
class Distribution:
    """One scenario's flights: p50 / p95 / worst of each metric, and the failures."""

    scenario: str
    flights: int
    failures: int
    rms_m: tuple[float, float, float]
    max_m: tuple[float, float, float]
    pwm_step_rms_us: tuple[float, float, float]
    spikes_per_s: tuple[float, float, float]
    motor_limit_fraction: tuple[float, float, float]
    why_failed: list[str]


def _stats(values: list[float]) -> tuple[float, float, float]:
    a = np.array([v for v in values if math.isfinite(v)], dtype=float)
    if a.size == 0:
        return (math.nan,) * 3
    return (float(np.percentile(a, 50)), float(np.percentile(a, 95)), float(a.max()))


def distributions(results: list[Result]) -> list[Distribution]:
    names = list(dict.fromkeys(r.scenario for r in results))
    out = []
    for name in names:
        rs = [r for r in results if r.scenario == name]
        out.append(
            Distribution(
                scenario=name,
                flights=len(rs),
                failures=sum(1 for r in rs if r.failed),
                rms_m=_stats([r.rms_m for r in rs]),
                max_m=_stats([r.max_m for r in rs]),
                pwm_step_rms_us=_stats([r.pwm_step_rms_us for r in rs]),
                spikes_per_s=_stats([r.spikes_per_s for r in rs]),
                motor_limit_fraction=_stats([r.motor_limit_fraction for r in rs]),
                why_failed=[f"seed {r.seed}: {r.failed}" for r in rs if r.failed],
            )
        )
    return out


def format_table(dists: list[Distribution], label: str = "") -> str:
    """p50 / p95 / worst per scenario."""

    def trio(v: tuple[float, float, float], scale: float, fmt: str) -> str:
        return " / ".join(format(x * scale, fmt) for x in v)

    head = (f"{'scenario':<12} {'flights':>7} {'failed':>6}  {'RMS cm':^20}  {'max cm':^20}  "
            f"{'PWM step RMS us':^20}  {'spikes/s':^17}  {'at limit %':^17}")  # fmt: skip
    lines = [f"{label}p50 / p95 / worst per scenario", head]
    for d in dists:
        lines.append(
            f"{d.scenario:<12} {d.flights:>7} {d.failures:>6}  {trio(d.rms_m, 100, '6.2f'):^20}  "
            f"{trio(d.max_m, 100, '6.2f'):^20}  {trio(d.pwm_step_rms_us, 1, '6.1f'):^20}  "
            f"{trio(d.spikes_per_s, 1, '5.2f'):^17}  "
            f"{trio(d.motor_limit_fraction, 100, '5.1f'):^17}"
        )
        lines += [f"    failed: {w}" for w in d.why_failed]
    return "\n".join(lines)


def as_dicts(results: list[Result]) -> list[dict[str, Any]]:
    """Plain records; a metric a failed flight has not is None (null in JSON), not NaN."""
    return [
        {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(r).items()
        }
        for r in results
    ]
