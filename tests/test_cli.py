"""The `quadctl` entry point as a subprocess: simulate prints the table; bad config exits 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from quadctl.config import load_config
from tests.conftest import DEFAULT_CONFIG, REPO


def _quadctl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "quadctl.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_simulate_prints_side_by_side_table_and_writes_figures(tmp_path: Path) -> None:
    res = _quadctl("simulate", "--duration", "12", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "NDO+BS+SMC" in res.stdout and "baseline BS" in res.stdout
    assert "position error RMS (cm)" in res.stdout
    for name in ("paper_scenario.png", "paper_scenario_pwm.png"):
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_check_config_accepts_default_and_rejects_broken(tmp_path: Path) -> None:
    ok = _quadctl("check-config", str(DEFAULT_CONFIG), "--allow-placeholder")
    assert ok.returncode == 0 and "hover 1629 us" in ok.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text(DEFAULT_CONFIG.read_text().replace("mass_kg: 1.3", "mass_kg: -1.3"))
    res = _quadctl("check-config", str(bad))
    assert res.returncode == 2
    assert f"{bad}: vehicle.mass_kg: must be > 0" in res.stderr


def test_help_describes_the_program_not_the_module() -> None:
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "--help"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 0
    assert "MAVLink offboard flight control" in res.stdout
    assert "Nothing else lives here" not in res.stdout
    assert "preflight" in res.stdout


def test_a_reader_that_goes_away_ends_the_cli_quietly() -> None:
    """`quadctl … | grep -q …`: the pipe closes before quadctl writes; no traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadctl.cli", "identify", str(REPO / "tests/data/bench_rcbenchmark.csv")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait(60) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


def test_realtime_that_may_not_be_had_is_said_and_the_sim_runs_on() -> None:
    """--realtime asks for SCHED_FIFO; refused (here: a priority no kernel has), the process
    says why on stderr and runs on at normal priority."""
    out = subprocess.run(
        [sys.executable, "-m", "quadctl.cli", "sim", "--listen", "udpin:127.0.0.1:0",
         "--realtime", "500", "--duration", "0.2"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "quadctl sim: SCHED_FIFO 500 refused" in out.stderr
    assert "running at normal priority" in out.stderr


def test_the_demo_finds_every_file_it_loads() -> None:
    """`quadctl demo` names its trajectory, each autopilot's parameter file and the real
    firmware's vehicle configs by path from its own module: they must exist where it looks
    (quadctl/tools/ moved it a level down once, and only a demo run would have said so)."""
    from quadctl.tools import demo

    paths = [demo.TRAJECTORY, demo.FOXGLOVE_LAYOUT]
    paths += [p for _, p, _, _ in demo.AUTOPILOTS.values() if p is not None]
    paths += [demo.DEFAULT_CONFIG, *demo.SITL_CONFIGS.values()]
    assert all(p.exists() for p in paths), [p for p in paths if not p.exists()]


def test_without_matplotlib_a_figure_is_refused_before_the_work(tmp_path: Path) -> None:
    """A companion installed without the plot extra: `simulate` and `replay --plot` say what
    is missing and exit 2 before they fly or read anything (no traceback, no table first);
    `simulate --no-plot` still runs."""
    import os

    shadow = tmp_path / "shadow"  # a matplotlib that is not there, ahead of the real one
    (shadow / "matplotlib").mkdir(parents=True)
    (shadow / "matplotlib" / "__init__.py").write_text("raise ImportError('not installed')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(shadow), str(REPO)]))

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "quadctl.cli", *args],
            capture_output=True, text=True, timeout=120, env=env,
        )  # fmt: skip

    need = "figures need matplotlib: pip install 'quadctl[plot]'"
    sim = run("simulate", "--duration", "2", "--out", str(tmp_path / "out"))
    assert (sim.returncode, sim.stdout) == (2, "")
    assert sim.stderr.strip() == f"quadctl simulate: {need} (or --no-plot)"
    log = REPO / "tests" / "data" / "flight-0.5.mcap"
    rep = run("replay", str(log), "--plot", str(tmp_path / "f.png"))
    assert (rep.returncode, rep.stdout, rep.stderr.strip()) == (2, "", f"quadctl replay: {need}")
    table = run("simulate", "--duration", "2", "--no-plot")
    assert table.returncode == 0 and "baseline / NDO position RMS" in table.stdout, table.stderr


def test_a_placeholder_vehicle_is_refused_unless_asked_for(tmp_path: Path) -> None:
    """The paper's S500 (vehicle.placeholder) is no real vehicle: `check-config` and `run`
    refuse it (exit 2, before any link or socket), --allow-placeholder is for simulators,
    and a file over it that clears the key is a vehicle of its own."""
    why = load_config(DEFAULT_CONFIG).vehicle.placeholder
    assert why and "Table 1" in why
    expected = (
        f"quadctl: invalid config: {DEFAULT_CONFIG}: vehicle.placeholder: {why}. Put in your "
        "vehicle's mass, inertia and motor curve and delete the key (--allow-placeholder "
        "for a simulator)"
    )
    check = _quadctl("check-config", str(DEFAULT_CONFIG))
    assert (check.returncode, check.stderr.strip()) == (2, expected)
    sock = tmp_path / "c.sock"
    run = _quadctl("run", "--config", str(DEFAULT_CONFIG), "--link", "udpout:127.0.0.1:9",
                   "--socket", str(sock), "--socket-group", "none")  # fmt: skip
    assert (run.returncode, run.stderr.strip().splitlines()[-1]) == (2, expected)
    assert not sock.exists()
    mine = tmp_path / "mine.yaml"
    mine.write_text(f"base: {DEFAULT_CONFIG}\nvehicle:\n  placeholder: null\n  mass_kg: 1.45\n")
    ok = _quadctl("check-config", str(mine))
    assert ok.returncode == 0 and "mass 1.45 kg" in ok.stdout, ok.stderr
