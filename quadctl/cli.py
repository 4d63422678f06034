"""`quadctl …`: parses arguments, calls library code, prints. Nothing else lives here."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import quadctl
from quadctl.config import ConfigError, load_config

if TYPE_CHECKING:
    from quadctl.settings import Config
    from quadctl.sim.scenario import Metrics

DESCRIPTION = (
    "quadctl: MAVLink offboard flight control for a Pixhawk companion computer (NDO + "
    "backstepping + sliding-mode controller, per-motor PWM by ArduPilot RC passthrough)."
)
DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "s500.yaml"
# What a checkout's daemon flies without --config: the realistic vehicle's gains (scheduled
# on the EKF's noise), not the paper's, which chatter and tip a real S500 (tuning.md).
VEHICLE_CONFIG = DEFAULT_CONFIG.with_name("s500-realistic.yaml")
# The installed companion's config (scripts/install-companion.sh writes it, the unit runs
# with it). `run` and the operator's commands read it when neither --config nor
# $QUADCTL_CONFIG names another: an operator's bare `quadctl kill` reaches the daemon.
SYSTEM_CONFIG = Path("/etc/quadctl/quadctl.yaml")
CONFIG_ENV = "QUADCTL_CONFIG"
SOCKET_ENV = "QUADCTL_SOCKET"
# The control socket every shipped config names (and the unit's RuntimeDirectory): where the
# operator's commands that need nothing else try when no config can be read.
DEFAULT_SOCKET = "/run/quadctl/control.sock"


def _config_path(arg: str | None, default: Path = DEFAULT_CONFIG) -> Path:
    return Path(arg) if arg else default


def _vehicle_config_path(arg: str | None) -> Path:
    """The config of the vehicle this machine flies: --config, $QUADCTL_CONFIG, the
    installed SYSTEM_CONFIG, else (a checkout) the bundled VEHICLE_CONFIG."""
    import os

    if arg:
        return Path(arg)
    if os.environ.get(CONFIG_ENV):
        return Path(os.environ[CONFIG_ENV])
    return SYSTEM_CONFIG if SYSTEM_CONFIG.exists() else VEHICLE_CONFIG


def _plots_wanted(wanted: object, hint: str = "") -> None:
    """A command that will draw a figure says at once when it cannot, before its work."""
    if wanted:
        from quadctl.tools.client import EXIT_USAGE, ClientError
        from quadctl.tools.plotting import PlotUnavailable, require_plotting

        try:
            require_plotting()
        except PlotUnavailable as exc:
            raise ClientError(EXIT_USAGE, f"{exc}{hint}") from exc


def cmd_simulate(args: argparse.Namespace) -> int:
    from quadctl.sim.scenario import metrics, paper_scenario

    _plots_wanted(not args.no_plot, " (or --no-plot)")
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
        from quadctl.tools.plotting import pwm_figure, scenario_figure

        out = Path(args.out)
        fig = scenario_figure(records, out / "paper_scenario.png")
        pwm = pwm_figure(records, out / "paper_scenario_pwm.png")
        print(f"figures: {fig} {pwm}")
    return 0


def _refuse_placeholder(config: Config, allowed: bool) -> None:
    """A vehicle whose numbers are not a real one's (``vehicle.placeholder``) flies only a
    simulator, and only when asked for with --allow-placeholder."""
    if config.vehicle.placeholder and not allowed:
        raise ConfigError(
            f"{config.source}: vehicle.placeholder: {config.vehicle.placeholder}. Put in your "
            "vehicle's mass, inertia and motor curve and delete the key (--allow-placeholder "
            "for a simulator)"
        )


def cmd_check_config(args: argparse.Namespace) -> int:
    config = load_config(args.file)
    _refuse_placeholder(config, args.allow_placeholder)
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


def _range_arg(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected LO,HI in newtons, got {text!r}") from exc
    if not 0 <= lo < hi:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO < HI, got {text!r}")
    return (lo, hi)


def _outputs_arg(text: str) -> tuple[int, ...]:
    try:
        outputs = tuple(int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected four output numbers, got {text!r}") from exc
    if len(outputs) != 4 or len(set(outputs)) != 4 or not all(1 <= o <= 16 for o in outputs):
        raise argparse.ArgumentTypeError(f"expected four distinct outputs in 1..16, got {text!r}")
    return outputs


def _realtime(args: argparse.Namespace, command: str) -> None:
    if args.realtime is not None:
        from quadctl.daemon.sched import request_fifo

        why_not = request_fifo(args.realtime)
        if why_not is not None:
            print(f"quadctl {command}: {why_not}", file=sys.stderr)


def cmd_sim(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import logging
    import signal

    from quadctl.autopilot.parm import ParmError
    from quadctl.mavlink.signing import SigningKeyError, load_key
    from quadctl.sim.peer import PeerOptions, run_peer

    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr
    )
    _realtime(args, "sim")
    config = load_config(_config_path(args.config))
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


def cmd_run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from quadctl.control_socket import SocketSetupError
    from quadctl.daemon import ControlLoopFailed, FlightDaemon, LinkSetupError
    from quadctl.daemon.loop import precise_event_loop
    from quadctl.mavlink.signing import SigningKeyError

    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr
    )
    _realtime(args, "run")
    config = load_config(_vehicle_config_path(args.config))
    _refuse_placeholder(config, args.allow_placeholder)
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
        with asyncio.Runner(loop_factory=precise_event_loop) as runner:
            runner.run(daemon.run())
    except (SocketSetupError, LinkSetupError) as exc:
        print(f"quadctl run: {exc}", file=sys.stderr)
        return 2
    except ControlLoopFailed as exc:
        print(f"quadctl run: {exc}; the vehicle was left to the autopilot (the journal has "
              "the traceback, the flight's log the failsafe)", file=sys.stderr)  # fmt: skip
        return 1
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


def cmd_replay(args: argparse.Namespace) -> int:
    _plots_wanted(args.plot)
    from quadctl.recorder import read_log
    from quadctl.recorder.reader import platform_id, rewrite_complete
    from quadctl.tools.client import EXIT_INVALID_FILE, ClientError
    from quadctl.tools.replay import (
        RERUN_TOLERANCE_US,
        detail_table,
        export_csv,
        rerun,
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
        which = args.config or "the flight's own config"
        print(
            f"rerun with {which}: {result.ticks} controlled ticks, {result.identical} identical, "
            f"max |ΔPWM| {result.max_abs_diff_us:.6g} us"
            + (" — bit for bit" if result.exact else "")
        )
        if args.config and result.ticks:
            import numpy as np

            d = result.rerun_pwm_us - result.logged_pwm_us
            print(
                f"  other gains vs flown: ΔPWM RMS {np.sqrt(np.mean(d**2)):.1f} us; "
                f"PWM range flown "
                f"{result.logged_pwm_us.min():.0f}..{result.logged_pwm_us.max():.0f}, "
                f"rerun {result.rerun_pwm_us.min():.0f}..{result.rerun_pwm_us.max():.0f} us"
            )
        meta = log.metadata.get("quadctl", {})
        flown_by, flown_on = meta.get("version"), meta.get("platform")
        same = flown_by == quadctl.__version__ and flown_on == platform_id()
        if not result.exact:
            here = platform_id()
            verdict = (
                "the same, so it must be exact"
                if same
                else f"the last bits may differ; it must hold within {RERUN_TOLERANCE_US:g} us"
            )
            print(
                f"  (flown by quadctl {flown_by or 'unknown'} on "
                f"{flown_on or 'an unrecorded platform'}, re-run by {quadctl.__version__} on "
                f"{here}: {verdict})"
            )
        if not args.config and not result.holds(same):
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


def _socket_path(args: argparse.Namespace, config: Config | None = None) -> str:
    """--socket, $QUADCTL_SOCKET, else the vehicle config's (``config`` when the command has
    loaded it already). A command that needs nothing but the socket (above all ``kill``)
    does not fail on a config it cannot read when no --config named it: it says so and
    tries the shipped DEFAULT_SOCKET."""
    import os

    if args.socket:
        return str(args.socket)
    if os.environ.get(SOCKET_ENV):
        return os.environ[SOCKET_ENV]
    if config is not None:
        return config.daemon.socket_path
    path = _vehicle_config_path(args.config)
    try:
        return load_config(path).daemon.socket_path
    except ConfigError as exc:
        if args.config:
            raise
        print(f"quadctl {args.command}: {exc}; trying {DEFAULT_SOCKET}", file=sys.stderr)
        return DEFAULT_SOCKET


def cmd_status(args: argparse.Namespace) -> int:
    import json
    import time

    from quadctl.tools.client import call, format_status

    sock = _socket_path(args)
    while True:
        st = call(sock, {"cmd": "status"})
        if args.json:
            print(json.dumps(st), flush=True)
        else:
            if args.watch:
                print("\x1b[H\x1b[2J", end="")  # home + clear: refresh in place
            print(format_status(st), flush=True)
        if not args.watch:
            return 0
        time.sleep(args.interval)


ARM_WAIT_S = 40.0


def cmd_simple(args: argparse.Namespace) -> int:
    from quadctl.tools.client import call

    payload: dict[str, Any] = {"cmd": args.command}
    if args.command == "takeoff" and args.alt is not None:
        payload["alt_m"] = args.alt
    # An arm audits the autopilot first (up to ~15 s when it answers no parameter reads)
    # and waits for its heartbeat. If we give up, we hang up, and the daemon cancels it.
    reply = call(
        _socket_path(args), payload, timeout_s=ARM_WAIT_S if args.command == "arm" else 10.0
    )
    print(f"{args.command}: ok ({reply.get('state', '')})")
    return 0


MOTOR_TEST_GAP_S = 1.0  # between two motors: each one's stop is seen before the next spins


def cmd_motor_test(args: argparse.Namespace) -> int:
    import time

    from quadctl.tools.client import EXIT_USAGE, ClientError, call

    if not args.props_off:
        raise ClientError(EXIT_USAGE, "take the propellers off first, then run it with --props-off")
    sock = _socket_path(args)
    base = {"cmd": "motor_test", "props_off": True, "throttle_pct": args.throttle,
            "seconds": args.seconds}  # fmt: skip
    plan = call(sock, base)["plan"]
    print("motor test, props off: each motor in turn at "
          f"{args.throttle:g} % for {args.seconds:g} s. Expect:")  # fmt: skip
    for line in plan:
        print(f"  {line}")
    if args.motor is not None and not 1 <= args.motor <= len(plan):
        raise ClientError(EXIT_USAGE, f"--motor {args.motor}: one of 1..{len(plan)}")
    motors = [args.motor] if args.motor else list(range(1, len(plan) + 1))
    for i, m in enumerate(motors):
        if i:
            time.sleep(MOTOR_TEST_GAP_S)
        print(f"spinning {plan[m - 1]}", flush=True)
        call(sock, base | {"motor": m}, timeout_s=args.seconds + 10.0)
        print(f"Motor {m} stopped", flush=True)
    print("did each motor spin alone, where and the way it said? If not, do not fly: "
          "fix the wiring or the frame and run it again")  # fmt: skip
    return 0


def cmd_upload(args: argparse.Namespace) -> int:
    import yaml

    from quadctl.tools.client import EXIT_INVALID_FILE, ClientError, call
    from quadctl.trajectory_file import Limits, TrajectoryError, load_trajectory_file, validate

    config = load_config(_vehicle_config_path(args.config))
    try:  # the daemon's own checks, before anything is sent
        traj = load_trajectory_file(args.file)
        validate(traj, Limits.of(config), args.file)
    except TrajectoryError as exc:
        raise ClientError(EXIT_INVALID_FILE, f"invalid trajectory: {exc}") from exc
    doc = yaml.safe_load(Path(args.file).read_text())
    reply = call(
        _socket_path(args, config),
        {"cmd": "upload", "trajectory": doc, "source": Path(args.file).name},
    )
    print(f"upload: ok ({args.file}, {reply['duration_s']:.1f} s)")
    return 0


def cmd_preflight(args: argparse.Namespace) -> int:
    import asyncio

    from quadctl.autopilot.preflight import audit_over_link
    from quadctl.autopilot.profiles import facts
    from quadctl.mavlink.param_protocol import NoAnswer
    from quadctl.mavlink.signing import SigningKeyError
    from quadctl.tools.client import (
        EXIT_MISMATCH,
        EXIT_NO_ANSWER,
        EXIT_NOT_RUNNING,
        ClientError,
        call,
        format_audit,
    )

    config = load_config(_vehicle_config_path(args.config))
    if not facts(config.daemon.link.profile).sends:
        print(f"preflight: profile {config.daemon.link.profile!r} sends nothing; nothing to "
              f"check ({config.source})")  # fmt: skip
        return 0
    result = None
    checked = f"{config.daemon.link.profile} for {config.source}"
    if not args.link:  # a running daemon owns the link (a serial port has one owner)
        sock = _socket_path(args, config)
        try:
            reply = call(sock, {"cmd": "preflight"}, timeout_s=30.0)
            result, via = reply["audit"], f"through the daemon on {sock}"
            # What the daemon checked: its own profile and config, not this command's.
            checked = f"{reply.get('profile')} for {reply.get('config')}"
        except ClientError as exc:
            if exc.code != EXIT_NOT_RUNNING or not exc.message.startswith("daemon not running"):
                if exc.code == EXIT_NOT_RUNNING or "no autopilot" in exc.message:
                    raise ClientError(EXIT_NO_ANSWER, exc.message) from exc
                raise
    if result is None:
        url = args.link or config.daemon.link.url
        via = f"over {url}"
        try:
            result = asyncio.run(audit_over_link(config, url))
        except (NoAnswer, SigningKeyError) as exc:
            raise ClientError(EXIT_NO_ANSWER, f"no answer from the autopilot: {exc}") from exc
        except OSError as exc:
            raise ClientError(
                EXIT_NO_ANSWER, f"cannot open the MAVLink link {url}: {exc.strerror or exc}"
            ) from exc
    print(f"preflight: {checked}, {via}")
    if result.get("error"):
        raise ClientError(EXIT_NO_ANSWER, f"no answer from the autopilot: {result['error']}")
    print(format_audit(result))
    return 0 if result["ok"] else EXIT_MISMATCH


def cmd_sweep(args: argparse.Namespace) -> int:
    _plots_wanted(args.plot)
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

    path = _config_path(args.config)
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

    path = _config_path(args.config)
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
    _plots_wanted(args.plot)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadctl", description=DESCRIPTION)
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
    peer.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        default="ardupilot",
        help="the autopilot it is: ArduCopter's rules (default) or PX4's",
    )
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
    peer.add_argument(
        "--params",
        metavar="FILE.parm",
        help="load this parameter file over ArduCopter's defaults at start "
        "(e.g. config/ardupilot/quadctl-passthrough.parm)",
    )
    peer.add_argument(
        "--esc-outputs",
        type=_outputs_arg,
        default=(1, 2, 3, 4),
        help="servo outputs wired to the ESCs of motors 1..4 (default 1,2,3,4)",
    )
    peer.add_argument(
        "--no-failover-script",
        action="store_true",
        help="ArduPilot: no quadctl_failover.lua on its SD card (it runs when SCR_ENABLE is 1 "
        "at start otherwise)",
    )
    peer.add_argument("--duration", type=float, default=None, help="exit after this many s")
    peer.add_argument(
        "--realtime",
        type=int,
        metavar="PRIORITY",
        help="run SCHED_FIFO at this priority (1-99), so that a busy machine does not starve it",
    )
    peer.set_defaults(func=cmd_sim)

    run = sub.add_parser("run", help="the flight daemon (systemd runs this)")
    run.add_argument(
        "--config",
        help=f"config file (default: ${CONFIG_ENV}, else {SYSTEM_CONFIG} where installed, else "
        f"the bundled {VEHICLE_CONFIG.name}, a real vehicle's)",
    )
    run.add_argument(
        "--allow-placeholder", action="store_true",
        help="fly a vehicle.placeholder config (the paper's S500): simulators only",
    )  # fmt: skip
    run.add_argument("--link", help="override daemon.link.url, e.g. udpout:127.0.0.1:14550")
    run.add_argument("--socket", help="override daemon.socket_path")
    run.add_argument("--log-dir", help="override daemon.log_dir")
    run.add_argument(
        "--socket-group", help="override daemon.socket_group ('none': service user only)"
    )
    run.add_argument(
        "--dry-run", action="store_true", help="run everything, send no motor commands"
    )
    run.add_argument(
        "--realtime",
        type=int,
        metavar="PRIORITY",
        help="run SCHED_FIFO at this priority (1-99), as the systemd unit runs it",
    )
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="sim + daemon on loopback: the paper's circle end to end")
    demo.add_argument("--config", help="config file (default: the bundled s500.yaml)")
    demo.add_argument("--out", default="out", help="directory for logs and figures (default ./out)")
    demo.add_argument(
        "--autopilot",
        choices=("ardupilot", "ardupilot-guided", "px4"),
        default="ardupilot",
        help="ardupilot: per-motor passthrough (default); ardupilot-guided: attitude target in "
        "GUIDED_NOGPS; px4: attitude target in OFFBOARD (the sim as PX4)",
    )
    demo.add_argument(
        "--live",
        action="store_true",
        help="serve the flight live to Foxglove (ws://127.0.0.1:8765 unless the config says "
        "otherwise; needs foxglove-sdk)",
    )
    demo.add_argument(
        "--sitl",
        action="store_true",
        help="fly the real firmware (ArduCopter SITL, PX4 SIH) instead of the built-in sim, "
        "in a private network namespace; the build from $QUADCTL_ARDUCOPTER_SITL / "
        "$QUADCTL_PX4_SITL, the vehicle config from config/sitl/ unless --config",
    )
    demo.add_argument(
        "--duration", type=float, default=40.0, help="seconds on the circle (default 40)"
    )
    demo.set_defaults(func=cmd_demo)

    def operator(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text)
        p.add_argument("--socket", help="control socket (default: $QUADCTL_SOCKET or the config's)")
        p.add_argument(
            "--config",
            help=f"config file, for the socket path and upload limits (default: ${CONFIG_ENV}, "
            f"else {SYSTEM_CONFIG} where installed, else the bundled {VEHICLE_CONFIG.name})",
        )
        return p

    st = operator("status", "state, link health, battery, trajectory, last failsafe")
    st.add_argument("--watch", action="store_true", help="refresh in place")
    st.add_argument("--interval", type=float, default=0.5, help="--watch period, s")
    st.add_argument("--json", action="store_true", help="one JSON object per line, for scripts")
    st.set_defaults(func=cmd_status)
    for name, text in [
        ("arm", "arm the autopilot (from ready); opens the flight log"),
        ("disarm", "disarm (on the ground only)"),
        ("start", "fly the uploaded trajectory (from hold)"),
        ("hold", "hover where the vehicle is"),
        ("land", "land where the vehicle is, then disarm"),
        ("kill", "EMERGENCY STOP: all motors to minimum now, disarm; asks nothing"),
    ]:
        operator(name, text).set_defaults(func=cmd_simple)
    to = operator("takeoff", "take off from armed and hold")
    to.add_argument("--alt", type=float, default=None, help="height above the start point, m")
    to.set_defaults(func=cmd_simple)
    mt = operator(
        "motor-test",
        "PROPS OFF: spin each motor in turn with the autopilot's motor test, saying where it "
        "should be and which way it should turn",
    )
    mt.add_argument("--props-off", action="store_true", help="confirm the propellers are off")
    mt.add_argument("--throttle", type=float, default=10.0, help="percent (default 10, at most 20)")
    mt.add_argument("--seconds", type=float, default=2.0, help="per motor (default 2, at most 5)")
    mt.add_argument("--motor", type=int, default=None, help="only the autopilot's Motor N")
    mt.set_defaults(func=cmd_motor_test)
    pre = operator(
        "preflight",
        "check the autopilot's parameters against the config's profile (exit 0 all hold, "
        "7 mismatches, 8 no answer)",
    )
    pre.add_argument(
        "--link", help="ask the autopilot over this link, not through a running daemon"
    )
    pre.set_defaults(func=cmd_preflight)
    up = operator("upload", "validate a trajectory file locally, then upload it")
    up.add_argument("file")
    up.set_defaults(func=cmd_upload)

    rep = sub.add_parser("replay", help="summarize a flight's MCAP log (also one cut short)")
    rep.add_argument("log")
    rep.add_argument("--repair", metavar="OUT", help="rewrite the log as a complete, indexed MCAP")
    rep.add_argument("--plot", metavar="OUT.png", help="position, errors, observer, PWM figure")
    rep.add_argument("--csv", metavar="DIR", help="export one CSV per channel")
    rep.add_argument(
        "--rerun", action="store_true", help="re-run the controller on the logged telemetry"
    )
    rep.add_argument("--config", help="with --rerun: other gains/params (default: the flight's)")
    rep.set_defaults(func=cmd_replay)

    ident = sub.add_parser("identify", help="fit eq. 82/83 from motor test-stand CSV data")
    ident.add_argument(
        "csv", help="RCbenchmark 1580 export, or columns pwm_us, thrust_n, torque_n_m"
    )
    ident.add_argument(
        "--thrust-range",
        type=_range_arg,
        metavar="LO,HI",
        help="fit only the points with thrust in LO..HI N (per motor): the range the vehicle "
        "flies in, e.g. hover ± its roll authority; a quadratic rarely fits 0..100 %%",
    )
    ident.add_argument("--out", help="write the vehicle config fragment (YAML) here")
    ident.add_argument("--plot", metavar="OUT.png", help="data and fits")
    ident.set_defaults(func=cmd_identify)

    sw = sub.add_parser(
        "sweep", help="Monte-Carlo: one config's in-process flights across scenarios"
    )
    sw.add_argument("config", nargs="?", help=f"config file (default {DEFAULT_CONFIG})")
    sw.add_argument(
        "--scenarios", help="comma-separated (default: all of quadctl.tools.sweep.SCENARIOS)"
    )
    sw.add_argument(
        "--envelope", action="store_true",
        help="the realistic envelope instead (quadctl.tools.sweep.ENVELOPE: motor lag, latency, "
        "EKF noise, mass, wind, each at its extreme and together)",
    )  # fmt: skip
    sw.add_argument("--seeds", type=int, default=3, help="flights per scenario (default 3)")
    sw.add_argument("--workers", type=int, help="local processes (default: every core)")
    sw.add_argument("--ray", metavar="ADDRESS", help="run on this Ray cluster (quadctl[cluster])")
    sw.add_argument("--json", metavar="FILE", help="every flight's metrics as JSON")
    sw.add_argument("--plot", metavar="OUT.png", help="the distributions per scenario")
    sw.set_defaults(func=cmd_sweep)

    tn = sub.add_parser("tune", help="search the gains: paper tracking against motor smoothness")
    tn.add_argument("config", nargs="?", help=f"starting config (default {DEFAULT_CONFIG})")
    tn.add_argument("--trials", type=int, default=96, help="finished trials to reach (default 96)")
    tn.add_argument("--storage", help="optuna storage URL (default sqlite:///OUT/tune.db)")
    tn.add_argument("--study", default="quadctl", help="study name (resumed if it exists)")
    tn.add_argument("--seed", type=int, default=0)
    tn.add_argument("--max-rms-cm", type=float, default=2.0,
                    help="the chosen point's paper RMS at most this (default 2)")  # fmt: skip
    tn.add_argument("--workers", type=int, help="local processes (default: every core)")
    tn.add_argument("--ray", metavar="ADDRESS", help="run on this Ray cluster (quadctl[cluster])")
    tn.add_argument(
        "--envelope", action="store_true",
        help="track the paper and every corner of quadctl.tools.sweep.ENVELOPE (the worst RMS "
        "counts), smooth in its 'quiet' flight",
    )  # fmt: skip
    tn.add_argument("--out", default="out/tune", help="directory for tuned.yaml and figures")
    tn.add_argument(
        "--sweep-seeds", type=int, default=2,
        help="then sweep the start and the chosen gains, this many seeds (0: skip)",
    )  # fmt: skip
    tn.set_defaults(func=cmd_tune)

    chk = sub.add_parser("check-config", help="validate a config file without flying")
    chk.add_argument("file")
    chk.add_argument(
        "--allow-placeholder", action="store_true",
        help="accept a vehicle.placeholder (the paper's S500, for a simulator)",
    )  # fmt: skip
    chk.set_defaults(func=cmd_check_config)
    return parser


def main(argv: list[str] | None = None) -> int:
    from quadctl.tools.client import ClientError

    args = build_parser().parse_args(argv)
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # a reader gone away shows here, not as a traceback at exit
        return code
    except ConfigError as exc:
        print(f"quadctl: invalid config: {exc}", file=sys.stderr)
        return 2
    except ClientError as exc:
        print(f"quadctl {args.command}: {exc.message}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`quadctl status | grep -q hold`): exit quietly, as a Unix
        # tool does, and keep Python from complaining again when it flushes stdout at exit.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by it


if __name__ == "__main__":
    sys.exit(main())
