#!/usr/bin/env python3
"""Benchmark: what the live view costs the control tick, and what a bad client costs.

Usage: .venv/bin/python scripts/bench_live.py [--seconds 15] [--runs 3] [--stall 10]

One hover of the real daemon against the simulated peer (scripts/_bench.py) per case, the
cases in turn within each run (the VM's speed drifts; each run sees all of them):

- off: ``daemon.live`` off (the shipped config);
- on: on, no client connected;
- client: on, one Foxglove WebSocket client (tests/foxglove_client.py) subscribed to every
  channel and reading;
- stalled: on, the same client subscribed, then reading nothing for --stall seconds of the
  window (a laptop on a jammed Wi-Fi).

The order of the cases turns by one each run (a case that always ran first would carry the
machine's state of the moment).

Per case, over --seconds of hold (the first second after the hold left out): the daemon's
CPU per tick (from /proc, over the ticks ``status`` counts), its tick-start lateness p99
(from the flight's MCAP), the tick's own "log" stage per tick (the daemon's StageClock: the
record packed and handed to the log's and the live view's pipes: the live view's cost to
the tick, apart from the machine's noise), the log writer's and the live server's CPU per
tick, the frames
the log dropped (its "log closed" record) and the messages the client decoded. Printed per
run, then the median over --runs, and each case's median against off as a ratio. The
client runs in this process, on the same cores as the daemon (a laptop's, in the field).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from _bench import REPO, cpu_s, hover_flight

sys.path.insert(0, str(REPO))

from quadctl.control_socket import request_sync
from quadctl.recorder import read_log
from quadctl.sim.ports import free_loopback_port
from tests.foxglove_client import FoxgloveClient

CASES = ("off", "on", "client", "stalled")


def _config(tmp: Path, live: bool, port: int) -> Path:
    doc = yaml.safe_load((REPO / "config" / "s500.yaml").read_text())
    doc["daemon"]["live"] = {"enabled": live, "host": "127.0.0.1", "port": port,
                             "tick_rate_hz": 50}  # fmt: skip
    path = tmp / f"live-{live}-{port}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def one_case(case: str, seconds: float, stall_s: float, tmp: Path) -> dict[str, float]:
    port = free_loopback_port()
    config = _config(tmp, case != "off", port)
    client = None
    with hover_flight(tmp, [], config) as flight:
        if case in ("client", "stalled"):
            client = FoxgloveClient(f"ws://127.0.0.1:{port}")
            assert client.connected.wait(20), client.got.errors
            client.wait_for({"/tick"}, 10.0)
        time.sleep(1.0)  # past the hold's first second
        pids = [flight.daemon_pid, flight.writer_pid, flight.live_pid]
        loop0 = request_sync(flight.sock, {"cmd": "status"})["loop"]
        cpu0 = [cpu_s(p) if p else 0.0 for p in pids]
        t0_ns = time.time_ns()
        if client is not None and case == "stalled":
            client.stall()
            time.sleep(stall_s)
            client.resume()
            time.sleep(max(0.0, seconds - stall_s))
        else:
            time.sleep(seconds)
        t1_ns = time.time_ns()
        cpu1 = [cpu_s(p) if p else 0.0 for p in pids]
        loop1 = request_sync(flight.sock, {"cmd": "status"})["loop"]
        ticks = loop1["ticks"] - loop0["ticks"]
        log_stage_us = (loop1["stages_us"]["log"] - loop0["stages_us"]["log"]) / ticks
    got = client.close() if client is not None else None
    log = read_log(flight.log_path)
    times = np.array([t for t, _ in log.messages["/timing"]])
    lateness = np.array([m["lateness_s"] for _, m in log.messages["/timing"]])
    window = (times >= t0_ns) & (times <= t1_ns)
    closed = [e for e in log.topic("/events") if e.get("message") == "log closed"]
    us = [(b - a) / ticks * 1e6 for a, b in zip(cpu0, cpu1, strict=True)]
    return {
        "daemon_us": us[0], "log_stage_us": log_stage_us, "writer_us": us[1], "live_us": us[2],
        "p99_ms": float(np.percentile(lateness[window], 99) * 1e3),
        "dropped": float(closed[-1]["dropped"]) if closed else float("nan"),
        "received": float(sum(len(v) for v in got.messages.values())) if got else 0.0,
    }  # fmt: skip


def _line(case: str, r: dict[str, float]) -> str:
    return (f"  {case:8s} daemon {r['daemon_us']:6.1f} µs/tick (its log stage "
            f"{r['log_stage_us']:4.1f})  p99 {r['p99_ms']:5.2f} ms  "
            f"writer {r['writer_us']:5.1f}  live {r['live_us']:5.1f} µs/tick  "
            f"log dropped {r['dropped']:.0f}  client got {r['received']:.0f}")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--stall", type=float, default=10.0)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    results: dict[str, list[dict[str, float]]] = {c: [] for c in CASES}
    with tempfile.TemporaryDirectory(prefix="bench-live-") as d:
        for run in range(args.runs):
            print(f"run {run + 1}")
            for case in CASES[run % len(CASES) :] + CASES[: run % len(CASES)]:  # each first once
                r = one_case(case, args.seconds, args.stall, Path(d))
                results[case].append(r)
                print(_line(case, r), flush=True)
    print(f"median of {args.runs} runs")
    med: dict[str, dict[str, Any]] = {
        c: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for c, rs in results.items()
    }
    for case in CASES:
        print(_line(case, med[case]))
    off = med["off"]
    for case in CASES[1:]:
        m = med[case]
        print(f"  {case} / off: daemon CPU per tick {m['daemon_us'] / off['daemon_us']:.2f}, "
              f"its log stage {m['log_stage_us'] / off['log_stage_us']:.2f}, "
              f"lateness p99 {m['p99_ms'] / off['p99_ms']:.2f}")  # fmt: skip
    spread = [r["daemon_us"] for r in results["off"]]
    print(f"  off's run-to-run spread: daemon {min(spread):.1f}-{max(spread):.1f} µs/tick")
    return 0


if __name__ == "__main__":
    sys.exit(main())
