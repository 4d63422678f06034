#!/usr/bin/env python3
"""Benchmark: what one wake-up a period costs in CPU, by how the loop waits.

Usage: .venv/bin/python scripts/bench_wake.py [--rate 250] [--seconds 3] [--runs 4]

Each way of waiting runs in a process of its own, doing nothing else at ``--rate`` for
``--seconds``; printed is its ``time.process_time`` per period, per run and the median:

- ``sleep``: ``time.sleep`` to the deadline (what the plain pymavlink loop of
  ``bench_cpu.py`` does);
- ``select``: ``select.select`` on one socket with the time to the deadline as timeout;
- ``asyncio``: a timer callback on the daemon's event loop (``loop.precise_event_loop``,
  ``select`` underneath) that schedules the next with ``call_at``, as ``FixedRateLoop``
  does;
- ``thread``: a thread that sleeps to the deadline and takes a lock that the event loop's
  thread gives up only while it waits in ``select`` (a control thread beside the event
  loop), with a 20 Hz asyncio timer running as the daemon's stopper does.

The differences bound what a change of how the daemon waits can save a tick.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from select import select

REPO = Path(__file__).resolve().parents[1]


def _periods(
    period_s: float, seconds: float, wait: Callable[[float], object], each: Callable[[], None]
) -> float:
    """CPU per period of a loop that waits with ``wait(s)`` to each deadline, then ``each()``."""
    t0, cpu0, n = time.monotonic(), time.process_time(), 0
    deadline = t0 + period_s
    while time.monotonic() - t0 < seconds:
        remaining = deadline - time.monotonic()
        if remaining > 0:
            wait(remaining)
        each()
        deadline += period_s
        n += 1
    return (time.process_time() - cpu0) / n


def _sleep(period_s: float, seconds: float) -> float:
    return _periods(period_s, seconds, time.sleep, lambda: None)


def _select(period_s: float, seconds: float) -> float:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        return _periods(period_s, seconds, lambda s: select([sock], [], [], s), lambda: None)


def _asyncio(period_s: float, seconds: float) -> float:
    sys.path.insert(0, str(REPO))
    from quadctl.daemon.loop import precise_event_loop

    loop = precise_event_loop()
    result: list[float] = []

    async def main() -> None:
        done = loop.create_future()
        t0, cpu0 = time.monotonic(), time.process_time()
        n, deadline = 0, t0 + period_s

        def fire() -> None:
            nonlocal n, deadline
            n += 1
            deadline += period_s
            if time.monotonic() - t0 > seconds:
                result.append((time.process_time() - cpu0) / n)
                done.set_result(None)
                return
            loop.call_at(deadline, fire)

        loop.call_at(deadline, fire)
        await done

    loop.run_until_complete(main())
    loop.close()
    return result[0]


def _thread(period_s: float, seconds: float) -> float:
    sys.path.insert(0, str(REPO))
    from quadctl.daemon.loop import precise_event_loop

    lock = threading.Lock()
    loop = precise_event_loop()
    selector = loop._selector  # type: ignore[attr-defined]
    wait = selector.select

    def select_unlocked(timeout: float | None = None) -> list[object]:
        lock.release()  # the event loop's thread holds the lock except while it waits
        try:
            return list(wait(timeout))
        finally:
            lock.acquire()

    selector.select = select_unlocked
    result: list[float] = []

    def ticker(finished: asyncio.Event) -> None:
        def take_lock() -> None:
            with lock:
                pass

        result.append(_periods(period_s, seconds, time.sleep, take_lock))  # both threads' CPU
        loop.call_soon_threadsafe(finished.set)

    async def main() -> None:
        finished = asyncio.Event()

        async def stopper() -> None:
            while not finished.is_set():
                await asyncio.sleep(0.05)

        task = asyncio.ensure_future(stopper())
        threading.Thread(target=ticker, args=(finished,), daemon=True).start()
        await finished.wait()
        await task

    lock.acquire()
    loop.run_until_complete(main())
    loop.close()
    return result[0]


WAYS = {"sleep": _sleep, "select": _select, "asyncio": _asyncio, "thread": _thread}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--one", choices=sorted(WAYS), help=argparse.SUPPRESS)  # a child's way
    args = ap.parse_args()
    if args.one:
        print(json.dumps(WAYS[args.one](1.0 / args.rate, args.seconds)))
        return
    results: dict[str, list[float]] = {way: [] for way in WAYS}
    for k in range(args.runs):  # the ways interleaved, so the VM's drift hits them alike
        for way in WAYS:
            out = subprocess.run(
                [sys.executable, __file__, "--one", way, "--rate", str(args.rate),
                 "--seconds", str(args.seconds)],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            results[way].append(1e6 * json.loads(out.stdout))
        print(f"run {k + 1}: " + ", ".join(f"{w} {v[-1]:.0f} µs" for w, v in results.items()))
    print(
        f"median CPU per period at {args.rate:g} Hz: "
        + ", ".join(f"{w} {statistics.median(v):.0f} µs" for w, v in results.items())
    )


if __name__ == "__main__":
    main()
