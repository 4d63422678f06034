"""`quadctl run`: the flight daemon."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from quadctl.cli.common import realtime, refuse_placeholder, vehicle_config_path
from quadctl.config import load_config

if TYPE_CHECKING:
    pass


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
    realtime(args, "run")
    config = load_config(vehicle_config_path(args.config))
    refuse_placeholder(config, args.allow_placeholder)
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
