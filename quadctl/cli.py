"""`quadctl …`: parses arguments, calls library code, prints. Nothing else lives here."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from quadctl.config import ConfigError, load_config

if TYPE_CHECKING:
    from quadctl.sim.scenario import Metrics

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "s500.yaml"


def _config_path(arg: str | None) -> Path:
    return Path(arg) if arg else DEFAULT_CONFIG


def cmd_simulate(args: argparse.Namespace) -> int:
    from quadctl.sim.scenario import metrics, paper_scenario

    config = load_config(_config_path(args.config))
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
        from quadctl.plotting import pwm_figure, scenario_figure

        out = Path(args.out)
        fig = scenario_figure(records, out / "paper_scenario.png")
        pwm = pwm_figure(records, out / "paper_scenario_pwm.png")
        print(f"figures: {fig} {pwm}")
    return 0


def cmd_check_config(args: argparse.Namespace) -> int:
    config = load_config(args.file)
    from quadctl.core.allocation import Mixer

    mixer = Mixer(config.vehicle)
    hover = config.vehicle.weight_n / 4
    print(
        f"{args.file}: ok (frame {config.vehicle.frame}, mass {config.vehicle.mass_kg:g} kg, "
        f"f_max {mixer.thrust_max_n:.2f} N/motor, "
        f"hover {mixer.pwm.thrust_to_pwm_us(hover):.0f} us, "
        f"loop {config.loop.rate_hz:g} Hz)"
    )
    return 0


def _vec3_arg(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from exc
    return (x, y, z)


def cmd_sim(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import logging
    import signal

    from quadctl.mavlink.signing import SigningKeyError, load_key
    from quadctl.sim.peer import PeerOptions, run_peer

    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr
    )
    config = load_config(_config_path(args.config))
    try:
        key = load_key(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        print(f"quadctl sim: {exc}", file=sys.stderr)
        return 2
    options = PeerOptions(
        endpoints=args.listen or ["udpin:127.0.0.1:14550"],
        system_id=args.sysid,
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
    )

    async def main() -> None:
        task = asyncio.create_task(run_peer(config, options, args.duration))
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        with contextlib.suppress(asyncio.CancelledError):
            await task

    asyncio.run(main())
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from quadctl.control_socket import SocketSetupError
    from quadctl.daemon import FlightDaemon
    from quadctl.mavlink.signing import SigningKeyError

    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr
    )
    config = load_config(_config_path(args.config))
    try:
        group = {None: "", "none": None}.get(args.socket_group, args.socket_group)
        daemon = FlightDaemon(
            config,
            link_url=args.link,
            socket_path=args.socket,
            log_dir=args.log_dir,
            socket_group=group,
            dry_run=args.dry_run,
        )
    except SigningKeyError as exc:
        print(f"quadctl run: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(daemon.run())
    except SocketSetupError as exc:
        print(f"quadctl run: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from quadctl.demo import run_demo

    return run_demo(_config_path(args.config), Path(args.out), args.duration)


def cmd_replay(args: argparse.Namespace) -> int:
    from quadctl.recorder import read_log, rewrite_complete
    from quadctl.summary import format_summary, summarize

    try:
        log = read_log(args.log)
    except OSError as exc:
        print(f"quadctl replay: {args.log}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"{args.log}: {'complete' if log.complete else 'cut short (read by streaming)'}")
    try:
        print(format_summary(summarize(log)))
    except ValueError as exc:
        print(f"quadctl replay: {exc}", file=sys.stderr)
        return 2
    if args.repair:
        print(f"rewrote as a complete, indexed file: {rewrite_complete(log, args.repair)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadctl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="fly the paper's scenario in process, NDO vs baseline")
    sim.add_argument("--config", help=f"vehicle/gain config (default {DEFAULT_CONFIG})")
    sim.add_argument("--duration", type=float, default=40.0, help="seconds (default 40)")
    sim.add_argument("--rate", type=float, default=None, help="control rate, Hz (default: config)")
    sim.add_argument(
        "--mismatch", type=float, default=0.0, help="plant mass/inertia error, e.g. 0.2 for +20%%"
    )
    sim.add_argument("--out", default="out", help="directory for the figures (default ./out)")
    sim.add_argument("--no-plot", action="store_true", help="print the table only")
    sim.set_defaults(func=cmd_simulate)

    peer = sub.add_parser("sim", help="run the simulated ArduPilot peer (real MAVLink, real time)")
    peer.add_argument("--config", help="vehicle config the simulated airframe uses")
    peer.add_argument(
        "--listen", action="append", help="endpoint, repeatable (default udpin:127.0.0.1:14550)"
    )
    peer.add_argument("--sysid", type=int, default=1, help="autopilot system id (default 1)")
    peer.add_argument("--ekf-settle", type=float, default=1.0, help="s before pre-arm passes")
    peer.add_argument(
        "--refuse-disarmed-motors",
        action="store_true",
        help="hold passthrough motors at minimum while disarmed (real ArduPilot does not)",
    )
    peer.add_argument("--wind-speed", type=float, default=0.0, help="m/s (SIM_WIND_SPD)")
    peer.add_argument("--wind-dir", type=float, default=0.0, help="deg, from (SIM_WIND_DIR)")
    peer.add_argument("--turbulence", type=float, default=0.0, help="m/s std (SIM_WIND_TURB)")
    peer.add_argument("--noise-pos", type=float, default=0.0, help="position noise std, m")
    peer.add_argument("--noise-att", type=float, default=0.0, help="attitude noise std, rad")
    peer.add_argument("--noise-rate", type=float, default=0.0, help="body-rate noise std, rad/s")
    peer.add_argument("--latency", type=float, default=0.0, help="fixed telemetry latency, s")
    peer.add_argument("--seed", type=int, default=0)
    peer.add_argument("--signing-key", help="MAVLink 2 signing key file (mode 600)")
    peer.add_argument("--truth-mcap", help="write ground truth at 100 Hz to this MCAP file")
    peer.add_argument("--start", type=_vec3_arg, default=(0.0, 0.0, 0.0), help="X,Y,Z start (z up)")
    peer.add_argument("--battery", type=float, default=1.0, help="start charge fraction 0..1")
    peer.add_argument(
        "--gust", choices=("none", "paper"), default="none", help="add the Sec. VII gust"
    )
    peer.add_argument("--duration", type=float, default=None, help="exit after this many s")
    peer.set_defaults(func=cmd_sim)

    run = sub.add_parser("run", help="the flight daemon (systemd runs this)")
    run.add_argument("--config", help="config file (default: the bundled s500.yaml)")
    run.add_argument("--link", help="override daemon.link.url, e.g. udpout:127.0.0.1:14550")
    run.add_argument("--socket", help="override daemon.socket_path")
    run.add_argument("--log-dir", help="override daemon.log_dir")
    run.add_argument(
        "--socket-group", help="override daemon.socket_group ('none': service user only)"
    )
    run.add_argument(
        "--dry-run", action="store_true", help="run everything, send no motor commands"
    )
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="sim + daemon on loopback: the paper's circle end to end")
    demo.add_argument("--config", help="config file (default: the bundled s500.yaml)")
    demo.add_argument("--out", default="out", help="directory for logs and figures (default ./out)")
    demo.add_argument(
        "--duration", type=float, default=40.0, help="seconds on the circle (default 40)"
    )
    demo.set_defaults(func=cmd_demo)

    rep = sub.add_parser("replay", help="summarize a flight's MCAP log (also one cut short)")
    rep.add_argument("log")
    rep.add_argument("--repair", metavar="OUT", help="rewrite the log as a complete, indexed MCAP")
    rep.set_defaults(func=cmd_replay)

    chk = sub.add_parser("check-config", help="validate a config file without flying")
    chk.add_argument("file")
    chk.set_defaults(func=cmd_check_config)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"quadctl: invalid config: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
