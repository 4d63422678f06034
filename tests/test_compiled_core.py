"""The flight core compiled with mypyc (scripts/compile-core, as install-companion.sh does
on the companion) computes what the interpreted core computes, bit for bit."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# The paper's circle under its gust for 10 s, the controller stepped with sample times
# 0–2 ms old and every fifth tick without a new position (as the daemon runs it); prints
# every tick's PWM, d̂ and torques, as exact float reprs.
RUN = r"""
import json, sys
import numpy as np
import quadctl.core.control.controller as controller_module
from quadctl.config import load_config
from quadctl.core.control.controller import ndo_controller
from quadctl.core.trajectory import paper_circle
from quadctl.core.types import SampleTimes, VehicleState
from quadctl.sim.scenario import metrics, paper_scenario

cfg = load_config(sys.argv[1])
rate = cfg.loop.rate_hz
rec = paper_scenario(cfg, "ndo", duration_s=10.0)
traj = paper_circle()
rates = np.gradient(rec.euler_rad, 1 / rate, axis=0)
ctl = ndo_controller(cfg.vehicle, cfg.gains)
rows, pos_s = [], 0.0
for k, (p, e, r, t) in enumerate(zip(rec.pos_m.tolist(), rec.euler_rad.tolist(),
                                     rates.tolist(), rec.t_s.tolist())):
    tick_s = k / rate
    pos_s = pos_s if k % 5 == 4 else tick_s - 0.001 * (k % 2)
    out = ctl.step(VehicleState(tuple(p), (0.1, -0.05, 0.02), tuple(e), tuple(r)),
                   traj.sample(t), 1 / rate, SampleTimes(tick_s, pos_s, tick_s - 0.001 * (k % 3)))
    rows.append([repr(v) for v in (*out.pwm_us, *out.dist_pos_m_s2, *out.dist_att_rad_s2,
                                   *out.torque_cmd_n_m)])
print(json.dumps({"module": controller_module.__file__,
                  "rms": repr(metrics(rec, t_from_s=2.0).rms_pos_err_m),
                  "rows": rows}))
"""


def _run(where: Path) -> dict:  # type: ignore[type-arg]
    res = subprocess.run([sys.executable, "-c", RUN, str(REPO / "config" / "s500.yaml")],
                         cwd=where, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)  # type: ignore[no-any-return]


def test_the_compiled_core_gives_the_interpreted_cores_bits(tmp_path: Path) -> None:
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here: the core stays interpreted")
    copy = tmp_path / "copy"
    shutil.copytree(REPO / "quadctl", copy / "quadctl",
                    ignore=shutil.ignore_patterns("__pycache__", "*.so"))  # fmt: skip
    res = subprocess.run([str(REPO / "scripts" / "compile-core"), sys.executable, str(copy)],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    compiled, interpreted = _run(copy), _run(REPO)
    assert compiled["module"].endswith(".so") and interpreted["module"].endswith(".py")
    assert len(compiled["rows"]) == 2500
    assert compiled["rows"] == interpreted["rows"]  # every value of every tick, exactly
    assert compiled["rms"] == interpreted["rms"]  # the in-process flight (plant compiled too)
