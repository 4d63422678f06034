"""`quadctl simulate | sim | demo`: flights in process, the simulated autopilot, the demo."""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from quadctl.cli.common import config_path, plots_wanted, realtime
from quadctl.config import load_config

if TYPE_CHECKING:
    from quadctl.sim.scenario import Metrics


def cmd_simulate(args: argparse.Namespace) -> int:
    from quadctl.sim.scenario import metrics, paper_scenario

    plots_wanted(not args.no_plot, " (or --no-plot)")
    config = load_config(config_path(args.config))
    factor = 1.0 + args.mismatch
    records = {}
    for kind in ("ndo", "baseline"):
        records[kind] = paper_scenario(
            config, kind, args.duration, args.rate, mass_factor=factor, inertia_factor=factor
        )
    t_from = min(10.0, args.duration / 2)
    ms = {k: metrics(r, t_from) for k, r in records.items()}
    rate = args.rate or config.loop.rate_hz
    print(
        f"paper scenario (eq. 84 circle, Sec. VII gust): {args.duration:g} s at {rate:g} Hz, "
        f"plant mass and inertia x{factor:g}, metrics over t in [{t_from:g}, {args.duration:g}] s"
    )
    rows: list[tuple[str, Callable[[Metrics], str]]] = [
        ("position error RMS (cm)", lambda m: f"{100 * m.rms_pos_err_m:.2f}"),
        ("position error max (cm)", lambda m: f"{100 * m.max_pos_err_m:.2f}"),
        (
            "  RMS x / y / z (cm)",
            lambda m: " / ".join(f"{100 * v:.2f}" for v in m.rms_pos_err_axis_m),
        ),
        ("attitude error RMS (deg)", lambda m: f"{m.rms_att_err_deg:.2f}"),
        ("observer error d_p RMS (m/s^2)", lambda m: f"{m.rms_dist_pos_err_m_s2:.3f}"),
        ("observer error d_att RMS (rad/s^2)", lambda m: f"{m.rms_dist_att_err_rad_s2:.3f}"),
        ("time in saturation (%)", lambda m: f"{100 * m.saturated_fraction:.1f}"),
        ("PWM range (us)", lambda m: f"{m.pwm_min_us:.0f} .. {m.pwm_max_us:.0f}"),
        ("PWM tick-to-tick std (us)", lambda m: f"{m.pwm_step_std_us:.1f}"),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"{'':{width}}  {'NDO+BS+SMC':>16}  {'baseline BS':>16}")
    for label, fmt in rows:
        print(f"{label:{width}}  {fmt(ms['ndo']):>16}  {fmt(ms['baseline']):>16}")
    ratio = ms["baseline"].rms_pos_err_m / ms["ndo"].rms_pos_err_m
    print(f"baseline / NDO position RMS: {ratio:.1f}x")
    if not args.no_plot:
        from quadctl.tools.plotting import pwm_figure, scenario_figure

        out = Path(args.out)
        fig = scenario_figure(records, out / "paper_scenario.png")
        pwm = pwm_figure(records, out / "paper_scenario_pwm.png")
        print(f"figures: {fig} {pwm}")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import logging
    import signal

    from quadctl.autopilot.parm import ParmError
    from quadctl.mavlink.signing import SigningKeyError, load_key
    from quadctl.sim.options import PeerOptions
    from quadctl.sim.peer import run_peer

    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr
    )
    realtime(args, "sim")
    config = load_config(config_path(args.config))
    try:
        key = load_key(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        print(f"quadctl sim: {exc}", file=sys.stderr)
        return 2
    options = PeerOptions(
        endpoints=args.listen or ["udpin:127.0.0.1:14550"],
        system_id=args.sysid,
        autopilot=args.autopilot,
        ekf_settle_s=args.ekf_settle,
        refuse_disarmed_motors=args.refuse_disarmed_motors,
        wind_speed_m_s=args.wind_speed,
        wind_dir_deg=args.wind_dir,
        turbulence_m_s=args.turbulence,
        noise_pos_m=args.noise_pos,
        noise_att_rad=args.noise_att,
        noise_rate_rad_s=args.noise_rate,
        latency_s=args.latency,
        seed=args.seed,
        signing_key=key,
        truth_mcap=Path(args.truth_mcap) if args.truth_mcap else None,
        start_pos_m=args.start,
        battery_start_fraction=args.battery,
        paper_gust=args.gust == "paper",
        param_file=Path(args.params) if args.params else None,
        esc_outputs=args.esc_outputs,
        failover_script=not args.no_failover_script,
    )

    async def main() -> None:
        task = asyncio.create_task(run_peer(config, options, args.duration))
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        with contextlib.suppress(asyncio.CancelledError):
            await task

    from quadctl.daemon.loop import precise_event_loop

    try:
        # select()'s microsecond timeouts: the streams go out on their grid, as from an
        # autopilot's steady loop, not up to a millisecond late by epoll's rounding.
        with asyncio.Runner(loop_factory=precise_event_loop) as runner:
            runner.run(main())
    except ParmError as exc:
        print(f"quadctl sim: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from quadctl.sim import sitl
    from quadctl.tools.demo import run_demo

    config = Path(args.config) if args.config else None
    if args.sitl:
        personality = "px4" if args.autopilot == "px4" else "ardupilot"
        if sitl.binary_for(personality) is None:
            print(f"quadctl demo --sitl: {sitl.missing_reason(personality)}", file=sys.stderr)
            return 2
        if not sitl.in_private_netns():
            # The firmware's fixed ports and its traffic stay in a namespace of their own.
            try:
                argv = sitl.netns_command([sys.executable, "-m", "quadctl.cli", *sys.argv[1:]])
            except sitl.SitlError as exc:
                print(f"quadctl demo --sitl: {exc}", file=sys.stderr)
                return 2
            return subprocess.call(argv)
    return run_demo(
        config, Path(args.out), args.duration, args.autopilot, sitl=args.sitl, live=args.live
    )
