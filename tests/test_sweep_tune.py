"""`quadctl sweep` and `quadctl tune`: in-process flights on local processes and on a Ray
head the test starts, failures as results, studies that resume and reproduce."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from quadctl.config import load_config
from quadctl.sim.ports import free_loopback_port
from quadctl.tools import tune as tu
from quadctl.tools.sweep import (
    ENVELOPE,
    SCENARIOS,
    Task,
    distributions,
    fly_task,
    gains_from,
    run,
    tasks_for,
)
from tests.conftest import DEFAULT_CONFIG, REALISTIC_CONFIG

# Short flights: what is tested is the machinery, not the tracking (the README's figures
# come from the full-length scenarios).
SHORT = [replace(SCENARIOS["paper"], duration_s=12.0),
         replace(SCENARIOS["noisy-link"], duration_s=12.0)]  # fmt: skip
CONFIG = str(DEFAULT_CONFIG)


def test_parallel_flights_equal_the_same_flights_in_process() -> None:
    tasks = tasks_for(CONFIG, SHORT, seeds=2)
    here = [fly_task(t) for t in tasks]
    pooled = run(tasks, workers=2)
    strip = [replace(r, cpu_s=0.0) for r in here]
    assert [replace(r, cpu_s=0.0) for r in pooled] == strip  # bit for bit, in task order
    # The noisy link's seeds differ; the paper's gust has no randomness in it.
    paper, noisy = distributions(pooled)
    assert paper.rms_m[0] == paper.rms_m[2]
    assert noisy.pwm_step_rms_us[0] != noisy.pwm_step_rms_us[2]


def test_a_diverging_gain_set_is_a_failure_with_its_reason_not_a_crash() -> None:
    soft = {"k3": [0.05, 0.05, 0.05], "k4": [0.05, 0.05, 0.05], "l_att": [1.0, 1.0, 1.0]}
    (r,) = run([Task(CONFIG, SHORT[0], 0, soft)], workers=1)
    assert r.failed, r
    assert any(w in r.failed for w in ("tilted", "off the reference", "non-finite")), r.failed
    assert r.rms_m != r.rms_m  # NaN: no metric for a failed flight


def test_sweep_cli_prints_the_table_and_writes_strict_json(tmp_path: Path) -> None:
    out, png = tmp_path / "sweep.json", tmp_path / "sweep.png"
    proc = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "sweep", CONFIG, "--scenarios", "paper,latency",
         "--seeds", "1", "--workers", "2", "--json", str(out), "--plot", str(png)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "p50 / p95 / worst per scenario" in proc.stdout
    assert "flights/s" in proc.stdout
    rows = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert [r["scenario"] for r in rows] == ["paper", "latency"]
    # The paper's circle under its gust with the shipped gains: 1.54 cm in process (README);
    # 1.6 allows for nothing but this machine's floating point being the same.
    assert rows[0]["rms_m"] < 0.016 and rows[0]["failed"] == ""

    bad = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "sweep", CONFIG, "--scenarios", "paper,gale"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "unknown scenario 'gale'" in bad.stderr


def test_the_envelope_reaches_each_dimensions_extreme_alone_and_together() -> None:
    """Issue 22's envelope: motor lag up to 50 ms, latency up to 10 ms, EKF noise up to
    5 mm / 1 mrad / 5 mrad/s and a GPS-grade case, mass and inertia ±30 %, wind with
    turbulence; each alone, and corners with all of them at once."""
    scs = list(ENVELOPE.values())
    assert max(s.motor_tau_s for s in scs) == 0.05
    assert max(s.latency_s for s in scs if s.link) == 0.010
    assert (0.005, 0.001, 0.005) in [s.noise for s in scs]
    assert max(s.noise[0] for s in scs) >= 0.02  # GPS grade: centimetres
    assert {s.mass_factor for s in scs} >= {0.7, 1.3} and all(
        s.mass_factor == s.inertia_factor for s in scs
    )
    assert any(s.turbulence_m_s > 0 and s.wind_m_s > 0 for s in scs)
    corners = [s for s in scs if s.name.startswith("worst")]
    assert corners and all(
        s.motor_tau_s == 0.05 and s.latency_s == 0.010 and s.link and s.noise[0] >= 0.005
        and s.turbulence_m_s > 0 for s in corners
    )  # fmt: skip
    quiet = ENVELOPE["quiet"]  # the smoothness goal's vehicle: 1 mm, 0.5 mrad, real motors
    assert quiet.noise[:2] == (0.001, 0.0005) and quiet.link and quiet.motor_tau_s > 0
    assert set(ENVELOPE).isdisjoint(SCENARIOS)  # one name, one scenario


def test_the_realistic_config_holds_the_envelope_its_quiet_goal_and_the_paper() -> None:
    """config/s500-realistic.yaml (issue 22), its gains scheduled on the measured noise:
    every corner flies within the issue's 3 cm (measured 0.28, 0.23, 0.96 cm), the 50 ms
    motors under the paper gust fly (1.32 cm; they leave s500.yaml's reference by metres),
    the quiet vehicle's motors meet the smoothness goal, ≤ 20 µs PWM step RMS and ≤ 1
    spike/s (measured 5.4 µs, none), and the paper's scenario stays within the issue's
    1.5 cm (measured 1.33 cm: its telemetry is noise-free, so the quiet set flies it). One
    seed, so the same numbers on any load: each bound is the tighter of the goal and 1.5x
    what this seed gives (the paper's 13 %: three seeds give the same 1.33 cm, it has no
    random part)."""
    names = ["worst-heavy", "worst-light", "worst-gps", "lag-50ms", "quiet"]
    tasks = [Task(str(REALISTIC_CONFIG), ENVELOPE[n], 0) for n in names]
    tasks.append(Task(str(REALISTIC_CONFIG), SCENARIOS["paper"], 0))
    got = {r.scenario: r for r in run(tasks, workers=2)}
    assert not [r for r in got.values() if r.failed], [r.failed for r in got.values()]
    assert max(got[n].rms_m for n in names if n.startswith("worst")) <= 0.0145  # 1.5 × 0.96 cm
    assert got["lag-50ms"].rms_m <= 0.020  # 1.5 × 1.32 cm
    assert got["quiet"].pwm_step_rms_us <= 8.0 and got["quiet"].spikes_per_s <= 1.0  # 1.5 × 5.4
    assert got["paper"].rms_m <= 0.015


def test_with_several_tracking_flights_the_worst_counts() -> None:
    short = [replace(SCENARIOS["paper"], duration_s=12.0),
             replace(ENVELOPE["mass+30%"], duration_s=12.0),
             replace(SCENARIOS["noisy-link"], duration_s=12.0)]  # fmt: skip
    base = load_config(CONFIG).gains
    start = tu.params_of(base)
    (trial,) = tu.evaluate(CONFIG, base, [(0, start)], 0, 2, None, tuple(short))
    flights = run([Task(CONFIG, sc, 0, tu.gains_fields(base, start)) for sc in short], 2)
    assert trial.rms_m == max(flights[0].rms_m, flights[1].rms_m)
    assert trial.pwm_step_rms_us == flights[2].pwm_step_rms_us  # the last one is smoothness
    assert tu.ENVELOPE_FLIGHTS[0] == SCENARIOS["paper"]
    assert tu.ENVELOPE_FLIGHTS[-1] == ENVELOPE["quiet"]


def test_tune_resumes_from_its_storage_reproduces_by_seed_and_writes_a_loadable_config(
    tmp_path: Path,
) -> None:
    scenarios = (SHORT[0], SHORT[1])
    db = f"sqlite:///{tmp_path / 'a.db'}"
    st = tu.tune(CONFIG, 4, db, seed=7, workers=2, batch_size=2, scenarios=scenarios)
    first = [(t.number, t.params) for t in st.trials]
    assert len(first) == 4
    assert first[0][1] == pytest.approx(tu.params_of(load_config(CONFIG).gains))  # the start
    st = tu.tune(CONFIG, 6, db, seed=7, workers=2, batch_size=2, scenarios=scenarios)
    assert [(t.number, t.params) for t in st.trials][:4] == first  # resumed, not restarted
    assert len(st.trials) == 6
    other = tu.tune(CONFIG, 4, f"sqlite:///{tmp_path / 'b.db'}", seed=7, workers=1,
                    batch_size=2, scenarios=scenarios)  # fmt: skip
    assert [(t.number, t.params) for t in other.trials] == first  # same seed, same trials
    chosen = tu.choose(st, max_rms_m=1.0)
    path = tu.write_config(CONFIG, load_config(CONFIG).gains, chosen.params, tmp_path / "t.yaml")
    check = subprocess.run([sys.executable, "-m", "quadctl.cli", "check-config", str(path), "--allow-placeholder"],
                           capture_output=True, text=True, timeout=60)  # fmt: skip
    assert check.returncode == 0, check.stdout + check.stderr
    assert load_config(path).gains.k2[0] == pytest.approx(chosen.params["k2_xy"], rel=1e-3)


@pytest.fixture
def ray_head(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A local Ray head (2 CPUs) with a token of its own, as a cluster's would have."""
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    ray = str(Path(sys.executable).with_name("ray"))
    port = free_loopback_port()  # a free number; Ray's GCS listens on TCP there
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token)}
    # Ray's Unix sockets live under its temp dir: a pytest path is longer than they may be.
    temp = tempfile.mkdtemp(prefix="qray", dir="/tmp")
    started = subprocess.run(
        [ray, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
         "--disable-usage-stats", f"--temp-dir={temp}"],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert started.returncode == 0, started.stdout + started.stderr
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, timeout=120, env=env)
        shutil.rmtree(temp, ignore_errors=True)


def test_a_sweep_on_a_ray_cluster_equals_the_local_one(ray_head: str) -> None:
    tasks = tasks_for(CONFIG, SHORT, seeds=2)
    on_ray = run(tasks, ray_address=ray_head)
    local = run(tasks, workers=2)
    assert [replace(r, cpu_s=0.0) for r in on_ray] == [replace(r, cpu_s=0.0) for r in local]


def test_tune_cli_writes_the_front_the_config_and_the_figure(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "tune", CONFIG, "--trials", "2", "--workers", "2",
         "--sweep-seeds", "0", "--max-rms-cm", "100", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Pareto front" in proc.stdout and "(the starting gains)" in proc.stdout
    assert load_config(tmp_path / "tuned.yaml").loop.rate_hz == 250
    assert (tmp_path / "tune_pareto.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "tune.db").exists()  # the study, for a later run to resume


def test_tune_writes_a_config_with_a_base_as_a_whole_that_loads_anywhere(tmp_path: Path) -> None:
    # The tuned file goes to another directory, where s500-realistic.yaml's relative base
    # would not resolve: it is written from the merged whole, the tuned gains over it.
    config = load_config(REALISTIC_CONFIG)
    out = tu.write_config(REALISTIC_CONFIG, config.gains, {"k1_xy": 2.5}, tmp_path / "tuned.yaml")
    tuned = load_config(out)
    assert tuned.gains.k1[:2] == (2.5, 2.5) and tuned.gains.k2 == config.gains.k2
    assert tuned.gains.schedule == config.gains.schedule
    # a point of the schedule's quiet set goes into its own mapping
    quiet = load_config(tu.write_config(REALISTIC_CONFIG, config.gains, {"quiet_k2_xy": 16.0},
                                        tmp_path / "tuned-quiet.yaml")).gains.schedule  # fmt: skip
    assert quiet is not None and quiet.quiet.k2 == (16.0, 16.0, 12.0)
    assert (tuned.vehicle, tuned.daemon, tuned.sim) == (config.vehicle, config.daemon, config.sim)


def test_tune_searches_a_schedules_quiet_set_and_its_start_is_the_config() -> None:
    """With a gain schedule the quiet set's gains are dimensions of the search too; the
    start (trial 0) is the config's gains exactly, and a point sets the quiet set's fields
    and nothing else of it."""
    base = load_config(REALISTIC_CONFIG).gains
    assert base.schedule is not None
    start = tu.params_of(base)
    assert {"quiet_k2_xy", "quiet_l_pos", "quiet_cmd_filter_bw_rad_s",
            "quiet_motor_lead_s"} <= set(start)  # fmt: skip
    assert "quiet_dist_filter_bw_rad_s" not in start  # off in the quiet set: not searched
    assert gains_from(base, tu.gains_fields(base, start)) == base
    moved = gains_from(base, tu.gains_fields(base, {**start, "quiet_k2_xy": 20.0}))
    assert moved.schedule is not None and moved.schedule.quiet.k2 == (20.0, 20.0, 12.0)
    assert moved.k2 == base.k2 and moved.schedule.noise_low_m == base.schedule.noise_low_m
