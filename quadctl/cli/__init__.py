"""`quadctl …`: parses arguments, calls library code, prints. Nothing else lives here.

The commands by group: ``simulation`` (simulate, sim, demo), ``service`` (run),
``operator`` (status, the flight's commands, motor-test, preflight, check-config),
``analysis`` (replay, sweep, tune, identify); ``common`` holds what they share. This module
builds the parser and runs the command.

May import anything (it wires the daemon, the tools and the simulators); nothing imports it.
"""

from __future__ import annotations

import argparse
import sys

from quadctl.cli.analysis import cmd_identify, cmd_replay, cmd_sweep, cmd_tune
from quadctl.cli.common import (
    CONFIG_ENV,
    DEFAULT_CONFIG,
    SYSTEM_CONFIG,
    VEHICLE_CONFIG,
    outputs_arg,
    range_arg,
    vec3_arg,
)
from quadctl.cli.operator import (
    cmd_check_config,
    cmd_motor_test,
    cmd_preflight,
    cmd_simple,
    cmd_status,
    cmd_upload,
)
from quadctl.cli.service import cmd_run
from quadctl.cli.simulation import cmd_demo, cmd_sim, cmd_simulate
from quadctl.config import ConfigError
from quadctl.sim.options import PeerOptions

DESCRIPTION = (
    "quadctl: MAVLink offboard flight control for a Pixhawk companion computer (NDO + "
    "backstepping + sliding-mode controller, per-motor PWM by ArduPilot RC passthrough)."
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadctl", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)

    simulate = sub.add_parser(
        "simulate", help="fly the paper's scenario in process, NDO vs baseline"
    )
    simulate.add_argument("--config", help=f"vehicle/gain config (default {DEFAULT_CONFIG})")
    simulate.add_argument("--duration", type=float, default=40.0, help="seconds (default 40)")
    simulate.add_argument(
        "--rate", type=float, default=None, help="control rate, Hz (default: config)"
    )
    simulate.add_argument(
        "--mismatch", type=float, default=0.0, help="plant mass/inertia error, e.g. 0.2 for +20%%"
    )
    simulate.add_argument("--out", default="out", help="directory for the figures (default ./out)")
    simulate.add_argument("--no-plot", action="store_true", help="print the table only")
    simulate.set_defaults(func=cmd_simulate)

    peer = sub.add_parser(
        "sim", help="run the simulated autopilot, ArduCopter or PX4 (real MAVLink, real time)"
    )
    peer.add_argument("--config", help="vehicle config the simulated airframe uses")
    peer.add_argument(
        "--listen", action="append", help="endpoint, repeatable (default udpin:127.0.0.1:14550)"
    )
    o = PeerOptions(endpoints=[])  # the defaults, from the options themselves
    peer.add_argument(
        "--sysid",
        type=int,
        default=o.system_id,
        help=f"autopilot system id (default {o.system_id})",
    )
    peer.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        default=o.autopilot,
        help=f"the autopilot it is: ArduCopter's rules or PX4's (default {o.autopilot})",
    )
    peer.add_argument(
        "--ekf-settle", type=float, default=o.ekf_settle_s, help="s before pre-arm passes"
    )
    peer.add_argument(
        "--refuse-disarmed-motors",
        action="store_true",
        help="hold passthrough motors at minimum while disarmed (real ArduPilot does not)",
    )
    for flag, default, what in (
        ("--wind-speed", o.wind_speed_m_s, "m/s (SIM_WIND_SPD)"),
        ("--wind-dir", o.wind_dir_deg, "deg, from (SIM_WIND_DIR)"),
        ("--turbulence", o.turbulence_m_s, "m/s std (SIM_WIND_TURB)"),
        ("--noise-pos", o.noise_pos_m, "position noise std, m"),
        ("--noise-att", o.noise_att_rad, "attitude noise std, rad"),
        ("--noise-rate", o.noise_rate_rad_s, "body-rate noise std, rad/s"),
        ("--latency", o.latency_s, "fixed telemetry latency, s"),
    ):
        peer.add_argument(flag, type=float, default=default, help=what)
    peer.add_argument("--seed", type=int, default=o.seed)
    peer.add_argument("--signing-key", help="MAVLink 2 signing key file (mode 600)")
    peer.add_argument("--truth-mcap", help="write ground truth at 100 Hz to this MCAP file")
    peer.add_argument("--start", type=vec3_arg, default=o.start_pos_m, help="X,Y,Z start (z up)")
    peer.add_argument(
        "--battery", type=float, default=o.battery_start_fraction,
        help="start charge fraction 0..1",
    )  # fmt: skip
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
        type=outputs_arg,
        default=o.esc_outputs,
        help="servo outputs wired to the ESCs of motors 1..4 (default "
        + ",".join(map(str, o.esc_outputs))
        + ")",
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
        type=range_arg,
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
