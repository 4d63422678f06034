"""The real daemon (``quadctl ...``, its arguments after the first) with one bug planted: once
the file the first argument names exists, every tick raises, as a bug in a tick would. No
input produces one, so the test of what the daemon does then plants it here, in the
process, and changes nothing else."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from quadctl import cli
from quadctl.daemon.daemon import FlightDaemon

PLANTED = "a bug planted in the tick (tests/planted_bug.py)"


def main() -> int:
    trigger = Path(sys.argv.pop(1))
    real_tick = FlightDaemon.tick

    def tick(self: FlightDaemon, now: float, lateness_s: float) -> Any:
        if trigger.exists():
            raise ZeroDivisionError(PLANTED)
        return real_tick(self, now, lateness_s)

    FlightDaemon.tick = tick  # type: ignore[method-assign]
    return cli.main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
