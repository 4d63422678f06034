"""``quadctl tune``: a multi-objective search of the controller's gains with optuna.

Two objectives, both from in-process flights (``sweep``): the tracking RMS of the paper's
scenario (the circle under the Sec. VII gust, which wants stiff gains) and the PWM step RMS
under a real link's timing with a quiet EKF's noise (``noisy-link``, which wants soft
ones). With several tracking flights (``--envelope``: the realistic envelope's corners,
``sweep.ENVELOPE``) the first objective is their worst RMS. A trial that fails any flight
(``sweep.fly_task``'s rules) is infeasible (optuna's constraints). NSGA-II, seeded: the
same seed and batch size give the same trials. The study lives in optuna's storage (SQLite
by default) and resumes from it.

Trials are evaluated in batches on the sweep's executor (local processes, or Ray), so a
cluster serves the search the same way it serves a sweep.

The chosen point: the feasible trial with the lowest PWM step RMS whose (worst) RMS is at
most ``max_rms_m``; it is written as a whole config (the input's, with its gains), which
``check-config`` accepts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from quadctl.config import load_config
from quadctl.core.params import Gains
from quadctl.tools.sweep import ENVELOPE, SCENARIOS, Progress, Result, Scenario, Task, run

# name → (Gains field, the axes it sets (None: a scalar), low, high); log-uniform.
SPACE: dict[str, tuple[str, tuple[int, ...] | None, float, float]] = {
    "k1_xy": ("k1", (0, 1), 0.5, 6.0),
    "k1_z": ("k1", (2,), 0.5, 6.0),
    "k2_xy": ("k2", (0, 1), 3.0, 30.0),
    "k2_z": ("k2", (2,), 3.0, 30.0),
    "k3_rp": ("k3", (0, 1), 3.0, 30.0),
    "k3_yaw": ("k3", (2,), 2.0, 20.0),
    "k4_rp": ("k4", (0, 1), 4.0, 40.0),
    "k4_yaw": ("k4", (2,), 2.0, 20.0),
    "a_smc": ("a_smc", (0, 1, 2), 0.01, 2.0),
    "boundary_layer": ("boundary_layer", (0, 1, 2), 0.05, 2.0),
    "l_pos": ("l_pos", (0, 1, 2), 5.0, 150.0),  # L·dt < 1 at 250 Hz needs < 250
    "l_att_rp": ("l_att", (0, 1), 5.0, 150.0),
    "l_att_yaw": ("l_att", (2,), 3.0, 100.0),
    "cmd_filter_bw_rad_s": ("cmd_filter_bw_rad_s", None, 10.0, 150.0),
}
# Searched only when the starting gains have it on: off (0) is the paper's law, and a
# log-uniform range cannot hold 0 (the start must be trial 0 exactly).
OPTIONAL_SPACE = {"dist_filter_bw_rad_s": ("dist_filter_bw_rad_s", None, 5.0, 150.0)}


# With a gain schedule (core.control.schedule), its quiet set too: QuietGains fields.
SCHEDULE_SPACE = {
    "quiet_k2_xy": ("k2", (0, 1), 3.0, 40.0),
    "quiet_l_pos": ("l_pos", (0, 1, 2), 5.0, 150.0),
    "quiet_cmd_filter_bw_rad_s": ("cmd_filter_bw_rad_s", None, 10.0, 150.0),
    "quiet_motor_lead_s": ("motor_lead_s", None, 0.002, 0.06),
}
QUIET_OPTIONAL_SPACE = {"quiet_dist_filter_bw_rad_s": ("dist_filter_bw_rad_s", None, 5.0, 150.0)}


def space_for(gains: Gains) -> dict[str, tuple[str, tuple[int, ...] | None, float, float]]:
    """The search's dimensions from these starting gains."""
    on = {n: d for n, d in OPTIONAL_SPACE.items() if getattr(gains, d[0]) > 0.0}
    if gains.schedule is None:
        return {**SPACE, **on}
    quiet = gains.schedule.quiet
    on |= {n: d for n, d in QUIET_OPTIONAL_SPACE.items() if getattr(quiet, d[0]) > 0.0}
    return {**SPACE, **SCHEDULE_SPACE, **on}


def _is_quiet(name: str) -> bool:
    return name in SCHEDULE_SPACE or name in QUIET_OPTIONAL_SPACE


TRACKING, SMOOTHNESS = SCENARIOS["paper"], SCENARIOS["noisy-link"]
# --envelope: every corner of the envelope tracks (the worst counts), "quiet" is smooth.
ENVELOPE_FLIGHTS: tuple[Scenario, ...] = (
    TRACKING,
    *(sc for name, sc in ENVELOPE.items() if name != "quiet"),
    ENVELOPE["quiet"],
)


def params_of(gains: Gains) -> dict[str, float]:
    """The search's coordinates of a gain set (the first axis of each group)."""
    g = asdict(gains)
    out = {}
    for name, (field, axes, _, _) in space_for(gains).items():
        of = g["schedule"]["quiet"] if _is_quiet(name) else g
        out[name] = float(of[field] if axes is None else of[field][axes[0]])
    return out


def gains_fields(base: Gains, params: dict[str, float]) -> dict[str, Any]:
    """Gains fields (as ``sweep.Task.gains`` takes them) for a point of the search."""
    g = asdict(base)
    fields: dict[str, Any] = {}
    quiet: dict[str, Any] = {}  # the schedule's quiet set, as ``{"schedule": {"quiet": …}}``
    every = {**SPACE, **OPTIONAL_SPACE, **SCHEDULE_SPACE, **QUIET_OPTIONAL_SPACE}
    for name, (field, axes, _, _) in every.items():
        if name not in params:
            continue
        into, of = (quiet, g["schedule"]["quiet"]) if _is_quiet(name) else (fields, g)
        if axes is None:
            into[field] = params[name]
            continue
        vec = list(into.get(field, of[field]))
        for i in axes:
            vec[i] = params[name]
        into[field] = vec
    if quiet:
        fields["schedule"] = {"quiet": quiet}
    return fields


@dataclass(frozen=True)
class TrialResult:
    number: int
    params: dict[str, float]
    rms_m: float
    pwm_step_rms_us: float
    failed: str


def evaluate(config_path: str, base: Gains, batch: list[tuple[int, dict[str, float]]],
             seed: int, workers: int | None, ray_address: str | None,
             scenarios: tuple[Scenario, ...] = (TRACKING, SMOOTHNESS),
             progress: Progress | None = None) -> list[TrialResult]:  # fmt: skip
    """Every flight of each (trial number, params), on the executor: ``scenarios`` are the
    tracking flights (their worst RMS counts) and, last, the smoothness flight."""
    tasks = []
    for number, params in batch:
        fields = gains_fields(base, params)
        tasks += [Task(config_path, sc, seed, fields, str(number)) for sc in scenarios]
    results = run(tasks, workers, ray_address, progress)
    n = len(scenarios)
    out = []
    for k, (number, params) in enumerate(batch):
        flights = results[n * k : n * (k + 1)]
        *track, smooth = flights
        failed = "; ".join(f"{r.scenario}: {r.failed}" for r in flights if r.failed)
        worst = max(r.rms_m for r in track)
        out.append(TrialResult(number, params, worst, smooth.pwm_step_rms_us, failed))
    return out


def _import_optuna() -> Any:
    try:
        import optuna
    except ImportError as exc:
        raise RuntimeError("quadctl tune needs optuna: pip install 'quadctl[tune]'") from exc
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def study(storage: str, name: str, seed: int) -> Any:
    optuna = _import_optuna()
    sampler = optuna.samplers.NSGAIISampler(seed=seed)  # constraints: Trial.set_constraint
    return optuna.create_study(
        study_name=name, storage=storage, load_if_exists=True, sampler=sampler,
        directions=["minimize", "minimize"],
    )  # fmt: skip


def tune(
    config_path: str | Path,
    trials: int,
    storage: str,
    name: str = "quadctl",
    seed: int = 0,
    workers: int | None = None,
    ray_address: str | None = None,
    batch_size: int = 8,
    progress: Callable[[int, int], None] | None = None,
    scenarios: tuple[Scenario, ...] = (TRACKING, SMOOTHNESS),
) -> Any:
    """Run the study until it holds ``trials`` finished trials (resuming a stored one).

    ``scenarios``: the tracking flights and, last, the smoothness flight (default:
    ``paper`` and ``noisy-link``); the batch size is part of what the seed reproduces."""
    optuna = _import_optuna()
    config = load_config(config_path)
    st = study(storage, name, seed)
    if not st.trials:  # the starting gains first: the front is measured against them
        st.enqueue_trial(params_of(config.gains))
    dists = {n: optuna.distributions.FloatDistribution(lo, hi, log=True)
             for n, (_, _, lo, hi) in space_for(config.gains).items()}  # fmt: skip
    finished = sum(1 for t in st.trials if t.state.is_finished())
    while finished < trials:
        asked = [st.ask(dists) for _ in range(min(batch_size, trials - finished))]
        batch = [(t.number, t.params) for t in asked]
        results = evaluate(
            str(config_path), config.gains, batch, seed, workers, ray_address, scenarios
        )
        for trial, r in zip(asked, results, strict=True):
            trial.set_constraint("failed", 1.0 if r.failed else 0.0)  # > 0: infeasible
            trial.set_user_attr("failed", r.failed)
            if r.failed:  # constraints decide; the values only need to be finite
                st.tell(trial, [1.0, 1e4])
            else:
                st.tell(trial, [r.rms_m, r.pwm_step_rms_us])
        finished += len(asked)
        if progress is not None:
            progress(finished, trials)
    return st


def feasible(st: Any) -> list[Any]:
    return [t for t in st.trials if t.values is not None and not t.user_attrs.get("failed")]


def choose(st: Any, max_rms_m: float) -> Any:
    """The smoothest feasible trial within ``max_rms_m`` (else the best tracker)."""
    ok = feasible(st)
    if not ok:
        raise RuntimeError("no feasible trial: every gain set tried failed a flight")
    within = [t for t in ok if t.values[0] <= max_rms_m]
    if within:
        return min(within, key=lambda t: t.values[1])
    return min(ok, key=lambda t: t.values[0])


def pareto(st: Any) -> list[Any]:
    """The non-dominated feasible trials, by tracking RMS."""
    ok = feasible(st)
    front = [
        t for t in ok
        if not any(o.values[0] <= t.values[0] and o.values[1] <= t.values[1]
                   and o.values != t.values for o in ok)
    ]  # fmt: skip
    return sorted(front, key=lambda t: t.values[0])


def write_config(config_path: str | Path, base: Gains, params: dict[str, float], out: Path) -> Path:
    """The input config with the chosen gains, as a whole file ``check-config`` accepts (a
    config with a ``base``: the merged whole, so the file stands alone wherever it goes)."""
    doc = yaml.safe_load(load_config(config_path).document)

    def rounded(value: Any) -> Any:
        return [round(v, 4) for v in value] if isinstance(value, list) else round(value, 4)

    for field, value in gains_fields(base, params).items():
        if field == "schedule":
            for key, v in value["quiet"].items():
                doc["gains"]["schedule"]["quiet"][key] = rounded(v)
        else:
            doc["gains"][field] = rounded(value)
    out.write_text(
        "# quadctl tune: the gains of the chosen trial over "
        f"{config_path}\n" + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    )
    load_config(out)  # what check-config does: refuse to write what would not load
    return out


def format_front(front: list[Any], start: Any | None) -> str:
    lines = [f"{'trial':>6} {'RMS cm':>13} {'PWM step RMS us':>16}  gains"]
    for t in front:
        mark = " (the starting gains)" if start is not None and t.number == start.number else ""
        gains = ", ".join(f"{k} {v:.3g}" for k, v in t.params.items())
        lines.append(
            f"{t.number:>6} {100 * t.values[0]:>13.2f} {t.values[1]:>16.1f}  {gains}{mark}"
        )
    return "\n".join(lines)


def results_table(before: list[Result], after: list[Result]) -> str:
    """Sweep distributions of the starting and the chosen gains, side by side (p50)."""
    from quadctl.tools.sweep import distributions

    rows = [f"{'scenario':<11} {'RMS cm (start → tuned)':>24} {'PWM step RMS us':>22} "
            f"{'failed':>9}"]  # fmt: skip
    for a, b in zip(distributions(before), distributions(after), strict=True):
        rows.append(
            f"{a.scenario:<11} {100 * a.rms_m[0]:>10.2f} → {100 * b.rms_m[0]:<10.2f} "
            f"{a.pwm_step_rms_us[0]:>9.1f} → {b.pwm_step_rms_us[0]:<9.1f} "
            f"{a.failures:>4} → {b.failures:<3}"
        )
    return "\n".join(rows) + "\n(p50 over the seeds)"
