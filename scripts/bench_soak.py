#!/usr/bin/env python3
"""Soak benchmark: a long hover at 250 Hz in turbulence; memory growth, overruns, log size.

Usage: .venv/bin/python scripts/bench_soak.py [--minutes 30] [--busy]

The simulated peer (3 m/s wind, 1 m/s turbulence) and the daemon run as processes on
loopback UDP; the daemon arms, takes off and holds for --minutes. Every 10 s the daemon's
resident memory is sampled. Reported: RSS at the start of the hold, at its end and the
growth; overruns and lateness median/p99 over the hold (from the flight's MCAP); log
size per minute. --busy keeps one core busy with a spinning process throughout.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from quadctl.control_socket import request_sync

REPO = Path(__file__).resolve().parent.parent


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _wait(sock: Path, states: set[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if request_sync(sock, {"cmd": "status"}, 2.0)["state"] in states:
                return
        except (OSError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"timeout waiting for {states}")


def _spin() -> None:
    while True:
        pass


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--busy", action="store_true")
    args = ap.parse_args()
    spinner = mp.Process(target=_spin, daemon=True) if args.busy else None
    if spinner:
        spinner.start()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        sock = tmp / "c.sock"
        py = [sys.executable, "-m", "quadctl.cli"]
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        sim = subprocess.Popen(
            [*py, "sim", "--listen", f"udpin:127.0.0.1:{port}", "--wind-speed", "3",
             "--turbulence", "1.0", "--seed", "7"],
            **quiet,
        )  # fmt: skip
        daemon = subprocess.Popen(
            [*py, "run", "--link", f"udpout:127.0.0.1:{port}", "--socket", str(sock),
             "--socket-group", "none", "--log-dir", str(tmp / "logs")],
            **quiet,
        )  # fmt: skip
        try:
            _wait(sock, {"ready"}, 30)
            while not (reply := request_sync(sock, {"cmd": "arm"}))["ok"]:
                time.sleep(0.5)
                _wait(sock, {"ready"}, 10)
            request_sync(sock, {"cmd": "takeoff", "alt_m": 1.0})
            _wait(sock, {"hold"}, 20)
            t0_ns = time.time_ns()
            rss = [_rss_mb(daemon.pid)]
            end = time.monotonic() + 60 * args.minutes
            while time.monotonic() < end:
                time.sleep(10)
                rss.append(_rss_mb(daemon.pid))
                st = request_sync(sock, {"cmd": "status"})
                if st["state"] != "hold":
                    raise RuntimeError(f"left hold: {st['state']} ({st['reason']})")
            t1_ns = time.time_ns()
            request_sync(sock, {"cmd": "land"})
            _wait(sock, {"ready", "disarmed"}, 30)
        finally:
            for p in (daemon, sim):
                p.send_signal(signal.SIGTERM)
                p.wait(60)
            if spinner:
                spinner.kill()
        path = Path(reply["log"])
        # Only /timing is needed: read that channel alone (the whole log is ~350 MB of JSON).
        with path.open("rb") as f:
            all_timing = [
                (m.log_time, json.loads(m.data))
                for _, _, m in make_reader(f).iter_messages(topics=["/timing"])
            ]
        timing = [m for t, m in all_timing if t0_ns <= t <= t1_ns]
        lat = np.array([m["lateness_s"] for m in timing]) * 1e3
        flight_min = len(all_timing) / 250 / 60
        print(
            f"{args.minutes:g} min hold at 250 Hz{' [one core busy]' if args.busy else ''}: "
            f"{len(timing)} ticks, overruns {timing[-1]['overruns'] - timing[0]['overruns']:.0f}, "
            f"lateness median {np.median(lat):.3f} ms p99 {np.percentile(lat, 99):.3f} ms "
            f"max {lat.max():.1f} ms; RSS {rss[0]:.1f} -> {rss[-1]:.1f} MB "
            f"(growth {rss[-1] - rss[0]:+.2f} MB, max {max(rss):.1f}); "
            f"log {path.stat().st_size / 1e6 / flight_min:.1f} MB/min "
            "(complete)",
            flush=True,
        )


if __name__ == "__main__":
    main()
