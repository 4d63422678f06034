"""`quadctl replay | sweep | tune | identify`: logs read back and flights in bulk."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from quadctl.cli.common import config_path, plots_wanted
from quadctl.config import load_config

if TYPE_CHECKING:
    pass


def cmd_replay(args: argparse.Namespace) -> int:
    plots_wanted(args.plot)
    from quadctl.recorder import read_log
    from quadctl.recorder.reader import rewrite_complete
    from quadctl.tools.client import EXIT_INVALID_FILE, ClientError
    from quadctl.tools.replay import (
        detail_table,
        export_csv,
        rerun,
        rerun_report,
        stderr_progress,
    )
    from quadctl.tools.summary import format_summary, summarize

    try:
        log = read_log(args.log)
        summary = summarize(log)
    except (OSError, ValueError) as exc:
        raise ClientError(
            EXIT_INVALID_FILE, f"{args.log}: {getattr(exc, 'strerror', None) or exc}"
        ) from exc
    print(f"{args.log}: {'complete' if log.complete else 'cut short (read by streaming)'}")
    print(format_summary(summary))
    print(detail_table(log))
    if args.rerun:
        import tempfile

        if args.config:
            config = load_config(args.config)
        else:  # the flight's own config, as attached to the log
            if "config.yaml" not in log.attachments:
                raise ClientError(
                    EXIT_INVALID_FILE, f"{args.log}: no config attached; pass --config"
                )
            with tempfile.NamedTemporaryFile("wb", suffix=".yaml") as f:
                f.write(log.attachments["config.yaml"])
                f.flush()
                config = load_config(f.name)
        result = rerun(log, config, stderr_progress("rerun"))
        lines, holds = rerun_report(log, result, args.config)
        print("\n".join(lines))
        if not args.config and not holds:
            return 1
    if args.csv:
        files = export_csv(log, args.csv, stderr_progress("csv"))
        print(f"csv: {len(files)} files in {args.csv}")
    if args.plot:
        from quadctl.tools.plotting import flight_figure

        print(f"figure: {flight_figure(log, Path(args.plot))}")
    if args.repair:
        print(f"rewrote as a complete, indexed file: {rewrite_complete(log, args.repair)}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    plots_wanted(args.plot)
    import json

    from quadctl.tools.sweep import (
        ENVELOPE,
        SCENARIOS,
        as_dicts,
        distributions,
        eta_progress,
        format_table,
        run,
        tasks_for,
    )

    path = config_path(args.config)
    load_config(path)  # a bad config is named here, not in every worker
    known = {**SCENARIOS, **ENVELOPE}
    default = ENVELOPE if args.envelope else SCENARIOS
    names = args.scenarios.split(",") if args.scenarios else list(default)
    unknown = [n for n in names if n not in known]
    if unknown:
        print(f"quadctl sweep: unknown scenario {unknown[0]!r}; one of {', '.join(known)}",
              file=sys.stderr)  # fmt: skip
        return 2
    tasks = tasks_for(path, [known[n] for n in names], args.seeds)
    where = f"Ray at {args.ray}" if args.ray else f"{args.workers or os.cpu_count()} processes"
    print(f"sweep of {path}: {len(names)} scenarios x {args.seeds} seeds on {where}")
    t0 = time.monotonic()
    results = run(tasks, args.workers, args.ray, eta_progress("flights"))
    wall = time.monotonic() - t0
    print(format_table(distributions(results)))
    cpu = sum(r.cpu_s for r in results)
    print(f"{len(results)} flights in {wall:.1f} s: {len(results) / wall:.2f} flights/s "
          f"({cpu / len(results):.2f} s of CPU each)")  # fmt: skip
    if args.json:  # strict JSON: a failed flight's metrics are null
        Path(args.json).write_text(json.dumps(as_dicts(results), indent=1, allow_nan=False))
    if args.plot:
        from quadctl.tools.plotting import sweep_figure

        print(f"figure: {sweep_figure(results, Path(args.plot))}")
    return 1 if any(r.failed for r in results) else 0


def cmd_tune(args: argparse.Namespace) -> int:
    from quadctl.tools import tune as tu
    from quadctl.tools.sweep import ENVELOPE, SCENARIOS, eta_progress, run, tasks_for

    path = config_path(args.config)
    config = load_config(path)
    flights = tu.ENVELOPE_FLIGHTS if args.envelope else (tu.TRACKING, tu.SMOOTHNESS)
    tracked = "worst envelope RMS" if args.envelope else "paper RMS"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    storage = args.storage or f"sqlite:///{out / 'tune.db'}"
    print(f"tune {path}: study {args.study!r} in {storage}, {args.trials} trials, seed {args.seed}")
    try:
        st = tu.tune(path, args.trials, storage, args.study, args.seed, args.workers, args.ray,
                     progress=eta_progress("trials"), scenarios=flights)  # fmt: skip
        chosen = tu.choose(st, args.max_rms_cm / 100)
    except RuntimeError as exc:
        print(f"quadctl tune: {exc}", file=sys.stderr)
        return 1
    start = st.trials[0]
    print("Pareto front (feasible, non-dominated):")
    print(tu.format_front(tu.pareto(st), start))
    print(f"chosen: trial {chosen.number}: {tracked} {100 * chosen.values[0]:.2f} cm, "
          f"PWM step RMS {chosen.values[1]:.1f} us (start: {100 * start.values[0]:.2f} cm, "
          f"{start.values[1]:.1f} us)")  # fmt: skip
    written = tu.write_config(path, config.gains, chosen.params, out / "tuned.yaml")
    print(f"config: {written} (check-config accepts it)")
    try:
        from quadctl.tools.plotting import pareto_figure

        print(f"figure: {pareto_figure(st, chosen, out / 'tune_pareto.png')}")
    except RuntimeError:
        pass
    if args.sweep_seeds:
        scenarios = list((ENVELOPE if args.envelope else SCENARIOS).values())
        before = run(tasks_for(path, scenarios, args.sweep_seeds), args.workers, args.ray,
                     eta_progress("sweep, start"))  # fmt: skip
        after = run(tasks_for(written, scenarios, args.sweep_seeds), args.workers, args.ray,
                    eta_progress("sweep, tuned"))  # fmt: skip
        print(tu.results_table(before, after))
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    plots_wanted(args.plot)
    from quadctl.tools.client import EXIT_INVALID_FILE, ClientError
    from quadctl.tools.identify import IdentifyError, fit, load_bench_csv, plot_fit

    try:
        pwm, thrust, torque = load_bench_csv(args.csv)
        result = fit(pwm, thrust, torque, args.csv, args.thrust_range)
    except IdentifyError as exc:
        raise ClientError(EXIT_INVALID_FILE, str(exc)) from exc
    print(
        f"eq. 82: PW = {result.a2:.4f} f^2 + {result.a1:.4f} f + {result.a0:.2f} us "
        f"(R^2 {result.pwm_r2:.5f}, RMS residual {result.pwm_rms_us:.2f} us)"
    )
    print(
        f"eq. 83: f = {result.slope:.3f} tau + {result.offset:.4f} N "
        f"(R^2 {result.torque_r2:.5f}, RMS residual {result.torque_rms_n:.4f} N)"
    )
    print(
        f"range: thrust {result.thrust_range_n[0]:.2f}..{result.thrust_range_n[1]:.2f} N, "
        f"PW {result.pwm_range_us[0]:.0f}..{result.pwm_range_us[1]:.0f} us, {result.points} points"
    )
    print(
        f"eq. 82 worst: {result.worst_residual_us:+.1f} us at f = {result.worst_thrust_n:.2f} N"
        + (
            f"; {result.points_outside} points outside --thrust-range, where the fit is off by "
            f"{result.outside_rms_us:.1f} us RMS"
            if result.points_outside
            else ""
        )
    )
    if args.out:
        Path(args.out).write_text(result.yaml_fragment())
        print(f"config fragment: {args.out}")
    else:
        print(result.yaml_fragment(), end="")
    if args.plot:
        print(f"figure: {plot_fit(pwm, thrust, torque, result, Path(args.plot))}")
    return 0
