"""Real-time scheduling for the processes that keep time: the daemon and the simulated peer.

Under systemd the unit gives the daemon SCHED_FIFO (``CPUSchedulingPolicy=fifo``); a
daemon or a simulator started by hand, by ``quadctl demo`` or by the test rig asks for it
with ``--realtime PRIORITY``. A busy machine then takes its CPU from everything else
first: a compile or a browser at normal priority cannot starve a flight. Without the
privilege (CAP_SYS_NICE or an RLIMIT_RTPRIO, as ``LimitRTPRIO`` gives) it runs on at
normal priority and says so.
"""

from __future__ import annotations

import os


def request_fifo(priority: int) -> str | None:
    """Run this process SCHED_FIFO at ``priority`` (1–99); returns why not, or None."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:  # EPERM without the privilege; EINVAL for a bad priority
        return f"SCHED_FIFO {priority} refused ({exc.strerror or exc}): running at normal priority"
    return None
