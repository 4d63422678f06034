"""The operator's commands against a running daemon (status, arm, take-off, upload, start,
hold, land, disarm, kill, motor-test) and the checks before a flight (preflight,
check-config)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quadctl.cli.common import refuse_placeholder, socket_path, vehicle_config_path
from quadctl.config import load_config

if TYPE_CHECKING:
    pass


def cmd_check_config(args: argparse.Namespace) -> int:
    config = load_config(args.file)
    refuse_placeholder(config, args.allow_placeholder)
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


def cmd_status(args: argparse.Namespace) -> int:
    import json

    from quadctl.tools.client import call, format_status

    sock = socket_path(args)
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
        socket_path(args), payload, timeout_s=ARM_WAIT_S if args.command == "arm" else 10.0
    )
    print(f"{args.command}: ok ({reply.get('state', '')})")
    return 0


MOTOR_TEST_GAP_S = 1.0  # between two motors: each one's stop is seen before the next spins


def cmd_motor_test(args: argparse.Namespace) -> int:

    from quadctl.tools.client import EXIT_USAGE, ClientError, call

    if not args.props_off:
        raise ClientError(EXIT_USAGE, "take the propellers off first, then run it with --props-off")
    sock = socket_path(args)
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

    config = load_config(vehicle_config_path(args.config))
    try:  # the daemon's own checks, before anything is sent
        traj = load_trajectory_file(args.file)
        validate(traj, Limits.of(config), args.file)
    except TrajectoryError as exc:
        raise ClientError(EXIT_INVALID_FILE, f"invalid trajectory: {exc}") from exc
    doc = yaml.safe_load(Path(args.file).read_text())
    reply = call(
        socket_path(args, config),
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

    config = load_config(vehicle_config_path(args.config))
    if not facts(config.daemon.link.profile).sends:
        print(f"preflight: profile {config.daemon.link.profile!r} sends nothing; nothing to "
              f"check ({config.source})")  # fmt: skip
        return 0
    result = None
    checked = f"{config.daemon.link.profile} for {config.source}"
    if not args.link:  # a running daemon owns the link (a serial port has one owner)
        sock = socket_path(args, config)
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
