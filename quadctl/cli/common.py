"""What the commands share: where the config and the control socket are, argument types,
real-time scheduling, the plotting check."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from quadctl.config import ConfigError, load_config

if TYPE_CHECKING:
    from quadctl.settings import Config


DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "s500.yaml"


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


def config_path(arg: str | None, default: Path = DEFAULT_CONFIG) -> Path:
    return Path(arg) if arg else default


def vehicle_config_path(arg: str | None) -> Path:
    """The config of the vehicle this machine flies: --config, $QUADCTL_CONFIG, the
    installed SYSTEM_CONFIG, else (a checkout) the bundled VEHICLE_CONFIG."""

    if arg:
        return Path(arg)
    if os.environ.get(CONFIG_ENV):
        return Path(os.environ[CONFIG_ENV])
    return SYSTEM_CONFIG if SYSTEM_CONFIG.exists() else VEHICLE_CONFIG


def plots_wanted(wanted: object, hint: str = "") -> None:
    """A command that will draw a figure says at once when it cannot, before its work."""
    if wanted:
        from quadctl.tools.client import EXIT_USAGE, ClientError
        from quadctl.tools.plotting import PlotUnavailable, require_plotting

        try:
            require_plotting()
        except PlotUnavailable as exc:
            raise ClientError(EXIT_USAGE, f"{exc}{hint}") from exc


def refuse_placeholder(config: Config, allowed: bool) -> None:
    """A vehicle whose numbers are not a real one's (``vehicle.placeholder``) flies only a
    simulator, and only when asked for with --allow-placeholder."""
    if config.vehicle.placeholder and not allowed:
        raise ConfigError(
            f"{config.source}: vehicle.placeholder: {config.vehicle.placeholder}. Put in your "
            "vehicle's mass, inertia and motor curve and delete the key (--allow-placeholder "
            "for a simulator)"
        )


def vec3_arg(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from exc
    return (x, y, z)


def range_arg(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected LO,HI in newtons, got {text!r}") from exc
    if not 0 <= lo < hi:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO < HI, got {text!r}")
    return (lo, hi)


def outputs_arg(text: str) -> tuple[int, ...]:
    try:
        outputs = tuple(int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected four output numbers, got {text!r}") from exc
    if len(outputs) != 4 or len(set(outputs)) != 4 or not all(1 <= o <= 16 for o in outputs):
        raise argparse.ArgumentTypeError(f"expected four distinct outputs in 1..16, got {text!r}")
    return outputs


def realtime(args: argparse.Namespace, command: str) -> None:
    if args.realtime is not None:
        from quadctl.daemon.sched import request_fifo

        why_not = request_fifo(args.realtime)
        if why_not is not None:
            print(f"quadctl {command}: {why_not}", file=sys.stderr)


def socket_path(args: argparse.Namespace, config: Config | None = None) -> str:
    """--socket, $QUADCTL_SOCKET, else the vehicle config's (``config`` when the command has
    loaded it already). A command that needs nothing but the socket (above all ``kill``)
    does not fail on a config it cannot read when no --config named it: it says so and
    tries the shipped DEFAULT_SOCKET."""

    if args.socket:
        return str(args.socket)
    if os.environ.get(SOCKET_ENV):
        return os.environ[SOCKET_ENV]
    if config is not None:
        return config.daemon.socket_path
    path = vehicle_config_path(args.config)
    try:
        return load_config(path).daemon.socket_path
    except ConfigError as exc:
        if args.config:
            raise
        print(f"quadctl {args.command}: {exc}; trying {DEFAULT_SOCKET}", file=sys.stderr)
        return DEFAULT_SOCKET
