# ruff: noqa: E501  (the mutations quote whole source lines, which must match exactly)
"""A guard for the guard: break each safety rule on purpose and show its own test goes red.

    .venv/bin/python scripts/mutation_check.py [--jobs N] [--only TEXT] [--list] [--table]

Each mutation below replaces one line of the flight path (a failsafe rule of
docs/pages/failsafes.md, the output gate, the tick's order, the observation) in a copy of
the tree, never in the checkout, and runs the one test that names the rule. A mutation is
*caught* only when that test fails on an assertion: an error, an import failure or another
test's failure is not a catch. First the same tests run on the unmutated copy, and must
pass there, so a flaky or broken test cannot pass for a catch. The tests are in virtual time
or pure, so the check costs CPU, not wall-clock waits, but two (a bug planted in the real
daemon's tick) fly the rig in real time; ``scripts/test`` runs the check beside the suite at
nice 19 and, with ``--after``, those two once the real-firmware tier is done. Exit 0 when
every mutation is caught, 1 when one is not, 2 when the unmutated tests fail or a mutation's
line is not in its file exactly once.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# What a test run needs of the tree (the copy imports quadctl from itself: no compiled
# modules are copied, so the interpreted code, which the mutation changes, is what runs).
COPIED = ("quadctl", "tests", "config", "scripts", "pyproject.toml")
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", "*.so", "build", ".mypy_cache")
FV = "tests/test_flight_virtual.py::"


@dataclass(frozen=True)
class Mutation:
    rule: str  # as the docs name it
    path: str  # in the repo
    old: str  # exactly once in the file
    new: str
    test: str  # the test that names the rule (a node id; all its parameters count)
    # its test flies the rig in real time (a SCHED_FIFO daemon and sim): run after the
    # real-firmware tier (--after), whose PX4 SIH flew 2.9 cm instead of 1.3 beside it
    realtime: bool = False


def _never(line: str) -> str:
    """``line`` (an ``if`` at its indentation) made an ``if False:``: the rule never fires."""
    return line[: len(line) - len(line.lstrip())] + "if False:\n"


_TELEMETRY_AGE = (
    "    if att_age_s > fs.telemetry_timeout_s or pos_age_s > fs.telemetry_timeout_s:\n"
)
_STREAM_RATE = "        if rate < fs.telemetry_min_rate_hz:\n"
_HEARTBEAT = "    if obs.heartbeat_age_s > fs.heartbeat_timeout_s:\n"
_FENCE = "        if not lo[i] <= p <= hi[i]:\n"
_FLOOR = '        if landing and axis == "z" and p < lo[i]:\n'
_HARD_FENCE = "            if margin is not None and beyond_m > margin:\n"
_MODE = (
    "        if flight.armed_mode is not None and mode is not None and mode != flight.armed_mode:\n"
)
_ARMED_ELSEWHERE = "    if obs.autopilot_armed:\n"
_OVERDUE = "        if flight.landing_overdue(now):\n"
_NAN_ATT = "    if not (is_finite(euler_ned) and is_finite(rates_frd)):\n"
_NAN_POS = "    if not (is_finite(pos_ned) and is_finite(vel_ned)):\n"
_OURS = "            if src != self.target_system:\n                # Another vehicle's"
SUP, FL, DMN = (
    "quadctl/daemon/supervisor.py",
    "quadctl/daemon/flight.py",
    "quadctl/daemon/daemon.py",
)
OUT, DEC, LINK = "quadctl/daemon/output.py", "quadctl/daemon/decide.py", "quadctl/mavlink/link.py"
CODEC, GATE = "quadctl/mavlink/codec.py", "tests/test_gate.py::"

MUTATIONS = (
    # ---- the failsafe rules (docs/pages/failsafes.md, in its order) ----
    Mutation("telemetry older than 100 ms (the timeout ten times too long)", SUP, _TELEMETRY_AGE,
             _TELEMETRY_AGE.replace("> fs.", "> 10 * fs."),
             FV + "test_a_1s_outage_hands_over_and_the_autopilot_lands_and_disarms"),
    Mutation("telemetry loss: the configured action ignored (always land)", SUP,
             "    return None if obs.fresh else (fs.on_telemetry_loss, obs.why_not_fresh)\n",
             '    return None if obs.fresh else ("land", obs.why_not_fresh)\n',
             FV + "test_a_half_second_outage_does_what_the_config_says"),
    Mutation("a stream below 50 Hz", SUP, _STREAM_RATE, _never(_STREAM_RATE),
             FV + "test_a_stream_below_50_hz_hands_over"),
    Mutation("blind under land: level thrust instead of 0.9 x weight", FL,
             '        fraction = BLIND_DESCENT_FRACTION if self.failsafe_action == FailsafeAction.LAND else 1.0\n',
             "        fraction = 1.0\n",
             FV + "test_blind_under_land_descends_at_nine_tenths_of_the_weight_then_cuts_at_the_limit"),
    Mutation("blind under land: no cut after 5 s", FL,
             '        if now - self.blind_since > BLIND_LIMIT_S or self.failsafe_action == FailsafeAction.CUT:\n',
             '        if self.failsafe_action == FailsafeAction.CUT:\n',
             FV + "test_blind_under_land_descends_at_nine_tenths_of_the_weight_then_cuts_at_the_limit"),
    Mutation("NaN/Inf attitude reaches the controller", CODEC, _NAN_ATT, _never(_NAN_ATT),
             "tests/test_mavlink_fuzz.py::test_nan_inf_and_extreme_values_in_every_field_are_dropped"),
    Mutation("NaN/Inf position reaches the controller", CODEC, _NAN_POS, _never(_NAN_POS),
             "tests/test_mavlink_fuzz.py::test_bad_position_fields_are_dropped"),
    Mutation("heartbeat lost", SUP, _HEARTBEAT, _never(_HEARTBEAT),
             FV + "test_heartbeat_loss_hands_over"),
    Mutation("tilt beyond 60 degrees lands instead of cutting", SUP,
             "        return fs.on_tilt, (\n", '        return "land", (\n',
             FV + "test_a_tilt_beyond_the_limit_cuts"),
    Mutation("outside the geofence", SUP, _FENCE, _never(_FENCE),
             FV + "test_a_position_jump_out_of_the_fence_lands"),
    Mutation("the geofence floor checked while landing", SUP, _FLOOR, _never(_FLOOR),
             FV + "test_a_height_that_drifts_below_the_floor_while_landing_is_no_failsafe"),
    Mutation("the hard fence (fence_cut_margin_m) never cuts", SUP, _HARD_FENCE,
             _never(_HARD_FENCE),
             FV + "test_a_vehicle_drifting_while_it_lands_keeps_landing_unless_a_hard_fence_is_set"),
    Mutation("the autopilot disarms in flight: no cut", SUP,
             '                flight.failsafe(now, "cut", autopilot_disarm_reason(obs))\n',
             "                pass\n",
             FV + "test_an_autopilot_disarm_in_flight_cuts_with_its_reason_when_it_gives_one"),
    Mutation("the autopilot leaves the mode", SUP, _MODE, _never(_MODE),
             FV + "test_the_autopilot_leaving_the_mode_in_flight_is_left_the_vehicle"),
    Mutation("armed by someone else counts as ready", SUP, _ARMED_ELSEWHERE,
             _never(_ARMED_ELSEWHERE),
             FV + "test_an_autopilot_armed_by_someone_else_is_not_ready_and_is_left_alone"),
    Mutation("the failover script stops reporting", SUP,
             '    return None if obs.failover_lost is None else ("land", obs.failover_lost)\n',
             "    return None\n",
             FV + "test_the_failover_script_stopping_in_flight_lands_while_quadctl_still_can"),
    Mutation("SIGTERM/SIGINT in the air: no landing", DMN,
             '            f.failsafe(now, action, f"stop requested ({signame})")\n',
             "            pass\n",
             FV + "test_a_stop_while_armed_on_the_ground_cuts_and_in_the_air_lands"),
    Mutation("SIGTERM/SIGINT armed on the ground: no cut", DMN,
             '            f.failsafe(now, "cut", f"stop requested ({signame})")\n',
             "            pass\n",
             FV + "test_a_stop_while_armed_on_the_ground_cuts_and_in_the_air_lands"),
    Mutation("the landing timeout", SUP, _OVERDUE, _never(_OVERDUE),
             FV + "test_a_landing_that_never_touches_down_cuts_after_the_timeout"),
    Mutation("the starved loop", SUP,
             "    return None if obs.loop_starved is None else"
             " (fs.on_loop_starved, obs.loop_starved)\n",
             "    return None\n",
             FV + "test_a_starved_loop_hands_over_instead_of_flipping"),
    Mutation("any failsafe armed on the ground: no cut", FL,
             '            action = FailsafeAction.CUT  # on the ground the only safe reaction is to stop\n',
             "            pass\n",
             FV + "test_any_failsafe_while_armed_on_the_ground_cuts"),
    Mutation("a cut does not disarm the autopilot", FL,
             "            self.request_disarm(force=True)\n", "            pass\n",
             FV + "test_a_half_second_outage_does_what_the_config_says"),
    Mutation("a refused disarm is not forced", DMN,
             "                await self.link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_DISARM)\n",
             "                pass\n",
             FV + "test_a_refused_disarm_is_insisted_on_with_the_forced_one"),
    Mutation("a tick that raises: no minimum as the last word on the ground", DMN,
             "            for _ in range(3):\n"
             "                self.output.send(f.pwm_min, f.state, autopilot_armed=armed)\n",
             "            pass\n",
             "tests/test_daemon_failsafes.py::"
             "test_a_tick_that_raises_armed_on_the_ground_leaves_the_motors_at_their_minimum",
             realtime=True),
    Mutation("a tick that raises: no handover (the minimum sent in the air)", DMN,
             "            if failure is not None:\n                self._control_loop_failed(failure)\n",
             "            pass\n",
             "tests/test_daemon_failsafes.py::"
             "test_a_tick_that_raises_in_the_air_hands_over_and_the_daemon_exits_1",
             realtime=True),
    # ---- the output gate ----
    Mutation("gate: thrust before the arm is confirmed", OUT,
             "        or not flight.armed_confirmed\n", "",
             GATE + "test_every_way_out_of_control_sends_the_motor_minimum"),
    Mutation("gate: a kill does not stop the motors", OUT,
             "        flight.kill_requested\n        or not autopilot_armed\n",
             "        not autopilot_armed\n",
             GATE + "test_every_way_out_of_control_sends_the_motor_minimum"),
    Mutation("gate: no idle cap while armed on the ground", OUT,
             "        hi = config.daemon.flight.idle_pwm_us\n", "        pass\n",
             GATE + "test_armed_on_the_ground_is_capped_at_idle"),
    Mutation("gate: no clamp to the vehicle's pulse-width range", OUT,
             "    return tuple(min(max(p, lo), hi) for p in pwm_us)\n", "    return pwm_us\n",
             GATE + "test_in_flight_the_command_is_clamped_to_the_vehicles_range"),
    # ---- the tick's order and what it observes ----
    Mutation("tick order: the gate skipped (commands sent as computed)", DEC,
             "    return Decision(pwm_cmd, gate(config, flight, pwm_cmd, obs.autopilot_armed)"
             ", out, ref)\n",
             "    return Decision(pwm_cmd, pwm_cmd, out, ref)\n",
             GATE + "test_the_gate_has_the_last_word_in_a_tick"),
    Mutation("tick order: failsafes judged after the command is made (one tick late)", DEC,
             "    supervisor.step(obs, flight)\n"
             '    lap("supervise")\n'
             "    pwm_cmd, out, ref = flight.command(obs.now_s, obs.state, obs.fresh, dt_s, times)\n",
             '    lap("supervise")\n'
             "    pwm_cmd, out, ref = flight.command(obs.now_s, obs.state, obs.fresh, dt_s, times)\n"
             "    supervisor.step(obs, flight)\n",
             FV + "test_a_half_second_outage_does_what_the_config_says"),
    Mutation("observation: the autopilot's heartbeat never ages", DMN,
             "            heartbeat_age_s=link.heartbeat_age_s(),\n",
             "            heartbeat_age_s=0.0,\n",
             FV + "test_heartbeat_loss_hands_over"),
    Mutation("observation: the autopilot's armed flag not read (always armed)", LINK,
             "        return hb is not None and bool(hb.value.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)\n",
             "        return hb is not None\n",
             FV + "test_an_autopilot_disarm_in_flight_cuts_with_its_reason_when_it_gives_one"),
    Mutation("link: another vehicle's telemetry taken for ours", LINK, _OURS,
             _OURS.replace("if src != self.target_system:", "if self.target_system is None:"),
             "tests/test_mavlink_fuzz.py::test_telemetry_from_another_vehicle_is_not_ours_and_counted"),
    Mutation("link: telemetry before the autopilot's first heartbeat taken", LINK, _OURS,
             _OURS.replace("if src != self.target_system:",
                           "if self.target_system is not None and src != self.target_system:"),
             "tests/test_mavlink_fuzz.py::"
             "test_telemetry_before_the_autopilots_first_heartbeat_is_no_ones_and_dropped"),
)  # fmt: skip


def copy_tree(dst: Path) -> Path:
    """The files a test run needs, copied to ``dst`` (a fresh directory)."""
    for name in COPIED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=IGNORED)
        else:
            shutil.copy2(src, dst / name)
    return dst


def _apply(tree: Path, m: Mutation) -> None:
    """``m`` in the copy ``tree`` (main checked its line is there exactly once)."""
    path = tree / m.path
    path.write_text(path.read_text().replace(m.old, m.new))


def outcomes(tree: Path, tests: list[str]) -> tuple[dict[str, str], str]:
    """Run ``tests`` in ``tree``: each test node's outcome ("passed", "assertion" for a
    failure on an assertion, "failed: ..." for another exception, "error: ..." for one
    outside the test's call, "skipped") and pytest's output's tail."""
    junit = tree / "junit.xml"
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          f"--junitxml={junit}", "-o", "junit_family=xunit1", *tests],
                         cwd=tree, env=env, capture_output=True, text=True)  # fmt: skip
    got: dict[str, str] = {}
    if junit.exists():
        for case in ET.parse(junit).getroot().iter("testcase"):
            node = f"{case.get('file') or ''}::{case.get('name')}"
            failure, error = case.find("failure"), case.find("error")
            if failure is not None:
                msg = failure.get("message") or ""
                got[node] = (
                    "assertion"
                    if msg.startswith(("assert", "AssertionError"))
                    else (f"failed: {msg[:120]}")
                )
            elif error is not None:
                got[node] = f"error: {(error.get('message') or '')[:120]}"
            elif case.find("skipped") is not None:
                got[node] = "skipped"
            else:
                got[node] = "passed"
    return got, (res.stdout + res.stderr)[-1500:]


def _of(got: dict[str, str], test: str) -> dict[str, str]:
    """The outcomes of ``test``'s nodes (all its parameters)."""
    return {n: o for n, o in got.items() if n == test or n.startswith(test + "[")}


def run(m: Mutation, workdir: Path) -> tuple[str, float, str]:
    """``m`` applied in a copy of the tree, its test run: (verdict, seconds, detail)."""
    t0 = time.monotonic()
    tree = copy_tree(Path(tempfile.mkdtemp(dir=workdir)))
    _apply(tree, m)
    got, tail = outcomes(tree, [m.test])
    mine = _of(got, m.test)
    seconds = time.monotonic() - t0
    shutil.rmtree(tree, ignore_errors=True)
    if not mine:
        return "not run", seconds, tail
    caught = [n for n, o in mine.items() if o == "assertion"]
    if caught:
        return "caught", seconds, caught[0]
    others = [o for o in mine.values() if o != "passed"]
    return ("broken" if others else "survived"), seconds, (others[0] if others else "")


def _wait_for(path: Path, timeout_s: float) -> None:
    """Until ``path`` exists, or ``timeout_s`` has passed (a run that never reaches the
    tier's end still gets its mutations checked)."""
    deadline = time.monotonic() + timeout_s
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(1.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="run the mutations whose rule contains this")
    parser.add_argument("--list", action="store_true", help="list the mutations and exit")
    parser.add_argument("--jobs", type=int, default=2, help="mutations tried at once")
    parser.add_argument("--table", action="store_true",
                        help="print the result as the Markdown table of reliability.md")  # fmt: skip
    parser.add_argument("--after", help="run the real-time mutations once this file exists "
                        "(scripts/test: the real-firmware tier's end)")  # fmt: skip
    parser.add_argument("--after-timeout", type=float, default=900.0,
                        help="seconds to wait for --after at most (default 900)")  # fmt: skip
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if args.only is None or args.only in m.rule]
    if args.list:
        for m in chosen:
            print(f"{m.rule}  ({m.path}; {m.test})")
        return 0
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="quadctl-mutations-") as tmp:
        work = Path(tmp)
        base = copy_tree(work / "unmutated")
        for m in chosen:  # every line to mutate is there, before any test runs
            if (base / m.path).read_text().count(m.old) != 1:
                print(f"{m.rule}: the line to mutate is not in {m.path} exactly once",
                      file=sys.stderr)  # fmt: skip
                return 2
        done: dict[Mutation, tuple[str, float, str]] = {}
        for phase in (False, True):  # the real-time ones last, after --after appears
            batch = [m for m in chosen if m.realtime == phase]
            if not batch:
                continue
            if phase and args.after:
                _wait_for(Path(args.after), args.after_timeout)
            tests = list(dict.fromkeys(m.test for m in batch))
            got, tail = outcomes(base, tests)
            each = {t: _of(got, t) for t in tests}
            bad = {
                t: o or {"": "not run"} for t, o in each.items() if set(o.values()) != {"passed"}
            }
            if bad:
                print(f"mutation check: the rules' tests do not pass unmutated: {bad}\n{tail}",
                      file=sys.stderr)  # fmt: skip
                return 2
            print(f"mutation check: {len(tests)} tests pass unmutated "
                  f"({time.monotonic() - t0:.0f} s); {len(batch)} mutations", flush=True)  # fmt: skip
            with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
                done.update(zip(batch, pool.map(lambda m: run(m, work), batch), strict=True))
        results = [done[m] for m in chosen]
    missed = [(m, r) for m, r in zip(chosen, results, strict=True) if r[0] != "caught"]
    if args.table:
        print("| rule broken | caught by | s |\n| --- | --- | --- |")
    for m, (verdict, seconds, detail) in zip(chosen, results, strict=True):
        by = detail.split("::")[-1] if verdict == "caught" else f"**{verdict}** {detail}"
        if args.table:
            print(f"| {m.rule} | `{by}` | {seconds:.0f} |")
        else:
            print(f"{verdict:>8}  {m.rule}  ({by}, {seconds:.0f} s)")
    print(f"mutation check: {len(chosen) - len(missed)} of {len(chosen)} caught by their own "
          f"rule's test, in {time.monotonic() - t0:.0f} s")  # fmt: skip
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
