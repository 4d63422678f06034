#!/usr/bin/env python3
"""Benchmark: the daemon's loop timing in a real hover, at 250 Hz and 500 Hz.

Usage: .venv/bin/python scripts/bench_loop.py [--seconds 60] [--rates 250 500] [--busy]

For each rate: the simulated peer and the daemon start as separate processes on loopback
UDP; the daemon arms, takes off to 1 m and holds for --seconds, then lands. Reported from
the flight's MCAP (ticks in hold only): tick-start lateness median and p99, overruns; from
/proc: the daemon's CPU share over the hold and its resident memory (max of 1 Hz samples),
and the log writer's CPU share. --busy keeps one core busy with a spinning process.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from quadctl.control_socket import request_sync
from quadctl.recorder import read_log

REPO = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _wait(sock: Path, states: set[str], timeout: float) -> dict:  # type: ignore[type-arg]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            st = request_sync(sock, {"cmd": "status"}, 2.0)
            if st["state"] in states:
                return st
        except (OSError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.1)
    raise RuntimeError(f"timeout waiting for {states}")


def _spin() -> None:
    while True:
        pass


def run(rate: float, seconds: float, tmp: Path, rt: bool) -> dict[str, float]:
    cfg = yaml.safe_load((REPO / "config" / "s500.yaml").read_text())
    cfg["loop"]["rate_hz"] = rate
    cfg_path = tmp / f"bench-{rate:g}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sock = tmp / f"c{rate:g}.sock"
    py = [sys.executable, "-m", "quadctl.cli"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    sim = subprocess.Popen(
        [*py, "sim", "--config", str(cfg_path), "--listen", f"udpin:127.0.0.1:{port}",
         "--turbulence", "0.5", "--wind-speed", "2"],
        **quiet,
    )  # fmt: skip
    # --rt: SCHED_FIFO 50, as the systemd unit's CPUSchedulingPolicy gives the daemon.
    chrt = ["chrt", "-f", "50"] if rt else []
    daemon = subprocess.Popen(
        [*chrt, *py, "run", "--config", str(cfg_path), "--link", f"udpout:127.0.0.1:{port}",
         "--socket", str(sock), "--socket-group", "none", "--log-dir", str(tmp / "logs")],
        **quiet,
    )  # fmt: skip
    try:
        _wait(sock, {"ready"}, 20)
        while True:
            reply = request_sync(sock, {"cmd": "arm"})
            if reply["ok"]:
                break
            time.sleep(0.5)
            _wait(sock, {"ready"}, 10)
        log_path = reply["log"]
        request_sync(sock, {"cmd": "takeoff", "alt_m": 1.0})
        _wait(sock, {"hold"}, 15)
        writer = int(
            subprocess.run(
                ["pgrep", "-P", str(daemon.pid)], capture_output=True, text=True
            ).stdout.split()[0]
        )
        t0_ns = time.time_ns()
        cpu0, wcpu0, w0 = _cpu_s(daemon.pid), _cpu_s(writer), time.monotonic()
        rss = []
        while time.monotonic() - w0 < seconds:
            rss.append(_rss_mb(daemon.pid))
            time.sleep(1.0)
        cpu1, wcpu1, w1 = _cpu_s(daemon.pid), _cpu_s(writer), time.monotonic()
        t1_ns = time.time_ns()
        request_sync(sock, {"cmd": "land"})
        _wait(sock, {"disarmed", "ready"}, 30)
    finally:
        for p in (daemon, sim):
            p.send_signal(signal.SIGTERM)
            p.wait(40)
    log = read_log(log_path)
    timing = [m for t, m in log.messages["/timing"] if t0_ns <= t <= t1_ns]
    lat = np.array([m["lateness_s"] for m in timing]) * 1e3
    return {
        "rate_hz": rate,
        "ticks": len(timing),
        "lateness_median_ms": float(np.median(lat)),
        "lateness_p99_ms": float(np.percentile(lat, 99)),
        "lateness_max_ms": float(lat.max()),
        "overruns": timing[-1]["overruns"] - timing[0]["overruns"],
        "cpu_pct": 100 * (cpu1 - cpu0) / (w1 - w0),
        "writer_cpu_pct": 100 * (wcpu1 - wcpu0) / (w1 - w0),
        "rss_max_mb": max(rss),
        "log_mb_per_min": Path(log_path).stat().st_size
        / 1e6
        / (len(log.messages["/timing"]) / rate / 60),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0])
    ap.add_argument("--busy", action="store_true", help="keep one core busy meanwhile")
    ap.add_argument("--rt", action="store_true", help="run the daemon SCHED_FIFO 50 (needs root)")
    args = ap.parse_args()
    spinner = mp.Process(target=_spin, daemon=True) if args.busy else None
    if spinner:
        spinner.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for rate in args.rates:
                r = run(rate, args.seconds, Path(tmp), args.rt)
                print(
                    f"{r['rate_hz']:.0f} Hz, {r['ticks']} ticks in hold: "
                    f"lateness median {r['lateness_median_ms']:.3f} ms, "
                    f"p99 {r['lateness_p99_ms']:.3f} ms, max {r['lateness_max_ms']:.2f} ms, "
                    f"overruns {r['overruns']}, "
                    f"daemon CPU {r['cpu_pct']:.1f} %, writer CPU {r['writer_cpu_pct']:.1f} %, "
                    f"RSS max {r['rss_max_mb']:.1f} MB, log {r['log_mb_per_min']:.1f} MB/min"
                    + (" [one core busy]" if args.busy else "")
                    + (" [SCHED_FIFO]" if args.rt else ""),
                    flush=True,
                )
    finally:
        if spinner:
            spinner.kill()


if __name__ == "__main__":
    main()
