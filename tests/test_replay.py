"""Replay on logs of real flights in this suite (one complete, one cut by SIGKILL): the summary
matches numbers computed independently from the raw MCAP, and --rerun reproduces the
logged motor commands exactly."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from quadctl.recorder import read_log
from quadctl.summary import summarize
from tests.conftest import DEFAULT_CONFIG

TRACKING = 5  # State.TRACKING's index in the log


@pytest.fixture(scope="module")
def flights(circle_flights: dict[str, Path]) -> dict[str, Path]:
    return circle_flights


def _raw_timing(path: Path) -> list[dict]:  # type: ignore[type-arg]
    """/timing straight from the file with the mcap library (not our reader)."""
    with path.open("rb") as f:
        return [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages(topics=["/timing"])]


def test_summary_matches_an_independent_computation(flights: dict[str, Path]) -> None:
    path = flights["complete"]
    s = summarize(read_log(path), skip_tracking_s=2.0)
    timing = _raw_timing(path)
    lat = np.array([t["lateness_s"] for t in timing]) * 1e3
    t = np.array([t["t_s"] for t in timing])
    assert s.ticks == len(timing)
    assert s.duration_s == pytest.approx(t[-1] - t[0], abs=1e-12)
    assert s.lateness_p99_ms == pytest.approx(np.percentile(lat, 99), abs=1e-12)
    assert s.overruns == timing[-1]["overruns"]
    # tracking RMS from /state and /reference, the same ticks chosen by hand
    with path.open("rb") as f:
        msgs: dict[str, list[dict]] = {}  # type: ignore[type-arg]
        for _, ch, m in make_reader(f).iter_messages(topics=["/state", "/reference"]):
            msgs.setdefault(ch.topic, []).append(json.loads(m.data))
    state = np.array([x["state"] for x in timing])
    idx = np.flatnonzero(state == TRACKING)
    sel = idx[t[idx] >= t[idx[0]] + 2.0]
    err = np.array([msgs["/reference"][i]["pos_m"] for i in sel]) - np.array(
        [msgs["/state"][i]["pos_m"] for i in sel]
    )
    assert s.rms_err_m == pytest.approx(float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), rel=1e-12)
    assert s.rms_err_m < 0.05


def test_rerun_with_the_flights_config_is_bit_for_bit(flights: dict[str, Path]) -> None:
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["complete"]), "--rerun"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("rerun"))
    n = int(line.split(": ")[1].split()[0])
    assert n > 2000 and f"{n} identical" in line and line.endswith("bit for bit")


def test_rerun_with_other_gains_shows_the_difference(flights: dict[str, Path]) -> None:
    cfg = yaml.safe_load(DEFAULT_CONFIG.read_text())
    cfg["gains"]["k2"] = [6.0, 6.0, 6.0]
    other = flights["tmp"] / "other.yaml"
    other.write_text(yaml.safe_dump(cfg))
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["complete"]), "--rerun",
                          "--config", str(other)], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "other gains vs flown: ΔPWM RMS" in res.stdout
    assert "bit for bit" not in res.stdout


def test_cut_log_replays_and_exports(flights: dict[str, Path]) -> None:
    out = flights["tmp"] / "csv"
    png = flights["tmp"] / "cut.png"
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["cut"]), "--csv", str(out),
                          "--plot", str(png), "--rerun"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    assert "cut short (read by streaming)" in res.stdout
    assert "bit for bit" in res.stdout  # what survived the cut still re-runs exactly
    log = read_log(flights["cut"])
    with (out / "motors.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0][:3] == ["log_time_ns", "thrust_n_0", "thrust_n_1"]
    assert len(rows) - 1 == len(log.messages["/motors"])
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert {p.name for p in out.iterdir()} >= {
        "state.csv",
        "reference.csv",
        "events.csv",
        "timing.csv",
    }


def test_replay_of_a_missing_file_exits_6(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(tmp_path / "no.mcap")],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 6 and "no.mcap: No such file or directory" in res.stderr


def _reject(constant: str) -> float:
    raise ValueError(f"not JSON: {constant}")


def test_every_message_of_a_flight_is_strict_json(flights: dict[str, Path]) -> None:
    """A viewer's JSON.parse (Foxglove's) accepts no NaN or Infinity: every message and
    schema of a real flight's MCAP parses with a strict parser, and a value the tick did
    not have is null in the file, NaN again through read_log."""
    path = flights["complete"]
    nulls = 0
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            json.loads(schema.data, parse_constant=_reject)
        for _, channel, message in reader.iter_messages():
            msg = json.loads(message.data, parse_constant=_reject)
            if channel.topic == "/reference" and msg["pos_m"][0] is None:
                nulls += 1
    assert nulls > 0  # the idle ticks after the arm and after touchdown have no reference
    uncontrolled = [
        ref for ref, m in zip(read_log(path).topic("/reference"), read_log(path).topic("/motors"),
                              strict=True) if not m["controlled"]
    ]  # fmt: skip
    assert len(uncontrolled) == nulls
    assert all(np.isnan(ref["pos_m"]).all() for ref in uncontrolled)
