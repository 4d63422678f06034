"""A guard for the guard: break a safety rule on purpose and show the suite goes red.

    .venv/bin/python scripts/mutation_check.py [--only NAME] [--list]

Each mutation below replaces one line of the flight path (a failsafe's action, the gate,
the telemetry timeout, the tick's order) in the working tree, runs the tests that should
see it, and puts the file back byte for byte (also on Ctrl-C). A mutation is *caught*
when those tests fail; the tests are a part of ``scripts/test``, so a caught mutation
turns the whole suite red. The script refuses to start with uncommitted changes in a file
it mutates. Not part of every run (it takes minutes); its last result is in the README.
Exit 0 when every mutation is caught, 1 when one survives.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str  # in the repo
    old: str  # exactly once in the file
    new: str
    tests: tuple[str, ...]  # pytest node ids or files that should fail


MUTATIONS = (
    Mutation(
        "gate: thrust before the arm is confirmed",
        "quadctl/daemon/output.py",
        "        or not flight.armed_confirmed\n",
        "",
        ("tests/test_gate.py", "tests/test_flight_virtual.py", "tests/test_daemon_failsafes.py"),
    ),
    Mutation(
        "gate: no idle cap while armed on the ground",
        "quadctl/daemon/output.py",
        "        hi = config.daemon.flight.idle_pwm_us\n",
        "        pass\n",
        ("tests/test_gate.py", "tests/test_flight_virtual.py", "tests/test_control_socket.py"),
    ),
    Mutation(
        "telemetry timeout ten times too long",
        "quadctl/daemon/supervisor.py",
        "    if att_age_s > fs.telemetry_timeout_s or pos_age_s > fs.telemetry_timeout_s:\n",
        "    if att_age_s > 10 * fs.telemetry_timeout_s"
        " or pos_age_s > 10 * fs.telemetry_timeout_s:\n",
        ("tests/test_flight_virtual.py", "tests/test_link_faults.py"),
    ),
    Mutation(
        "failsafe action: telemetry loss always lands (the configured action ignored)",
        "quadctl/daemon/supervisor.py",
        "    return None if obs.fresh else (fs.on_telemetry_loss, obs.why_not_fresh)\n",
        '    return None if obs.fresh else ("land", obs.why_not_fresh)\n',
        ("tests/test_flight_virtual.py", "tests/test_daemon_failsafes.py"),
    ),
    Mutation(
        "failsafe action: a tilt beyond the limit lands instead of cutting",
        "quadctl/daemon/supervisor.py",
        "        return fs.on_tilt, (\n",
        '        return "land", (\n',
        ("tests/test_flight_virtual.py", "tests/test_daemon_failsafes.py"),
    ),
    Mutation(
        "tick order: the gate skipped (commands sent as computed)",
        "quadctl/daemon/decide.py",
        "    return Decision(pwm_cmd, gate(config, flight, pwm_cmd, obs.autopilot_armed)"
        ", out, ref)\n",
        "    return Decision(pwm_cmd, pwm_cmd, out, ref)\n",
        ("tests/test_gate.py", "tests/test_flight_virtual.py"),
    ),
    Mutation(
        "tick order: failsafes judged after the command is made (one tick late)",
        "quadctl/daemon/decide.py",
        "    supervisor.step(obs, flight)\n"
        '    lap("supervise")\n'
        "    pwm_cmd, out, ref = flight.command(obs.now_s, obs.state, obs.fresh, dt_s, times)\n",
        '    lap("supervise")\n'
        "    pwm_cmd, out, ref = flight.command(obs.now_s, obs.state, obs.fresh, dt_s, times)\n"
        "    supervisor.step(obs, flight)\n",
        ("tests/test_flight_virtual.py", "tests/test_daemon_failsafes.py"),
    ),
    Mutation(
        "observation: the autopilot's heartbeat never ages",
        "quadctl/daemon/daemon.py",
        "            heartbeat_age_s=link.heartbeat_age_s(),\n",
        "            heartbeat_age_s=0.0,\n",
        ("tests/test_flight_virtual.py",),
    ),
    Mutation(
        "observation: the autopilot's armed flag not read (always armed)",
        "quadctl/daemon/daemon.py",
        "            and bool(hb.value.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED),\n",
        "            and True,\n",
        ("tests/test_flight_virtual.py",),
    ),
)


def run(m: Mutation) -> tuple[bool, float, str]:
    """Apply ``m``, run its tests, restore the file: (caught, seconds, the failing test)."""
    path = REPO / m.path
    original = path.read_bytes()
    text = original.decode()
    if text.count(m.old) != 1:
        raise SystemExit(f"{m.name}: the line to mutate is not in {m.path} exactly once")
    try:
        path.write_text(text.replace(m.old, m.new))
        t0 = time.monotonic()
        res = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                              *m.tests], cwd=REPO, capture_output=True, text=True)  # fmt: skip
        failed = [ln for ln in res.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
        return res.returncode != 0, time.monotonic() - t0, (failed[0] if failed else "")
    finally:
        path.write_bytes(original)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="run the mutations whose name contains this")
    parser.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if args.only is None or args.only in m.name]
    if args.list:
        for m in chosen:
            print(f"{m.name}  ({m.path}; {', '.join(m.tests)})")
        return 0
    dirty = subprocess.run(["git", "status", "--porcelain", *{m.path for m in chosen}],
                           cwd=REPO, capture_output=True, text=True).stdout.strip()  # fmt: skip
    if dirty:
        print(f"uncommitted changes in files this mutates:\n{dirty}", file=sys.stderr)
        return 2
    survived = 0
    print("| mutation | caught | by | s |\n| --- | --- | --- | --- |")
    for m in chosen:
        caught, seconds, by = run(m)
        survived += not caught
        by = by.removeprefix("FAILED ").removeprefix("ERROR ").split(" - ")[0]
        print(f"| {m.name} | {'yes' if caught else '**no**'} | {by or '—'} | {seconds:.0f} |",
              flush=True)  # fmt: skip
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
