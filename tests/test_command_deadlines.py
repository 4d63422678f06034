"""A command the client gave up on must not happen later (issue 20 item 8), through the
real processes: sim, fault proxy dropping every PARAM_VALUE (an autopilot that answers no
parameter reads), daemon with ``audit: warn``, and the real CLI."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.mavlink.param_protocol import READ_TIMEOUT_S
from tests.faultproxy import Faults
from tests.rig import rig, write_config

NO_PARAMS = Faults(drop_from_sim=frozenset({mavlink2.MAVLINK_MSG_ID_PARAM_VALUE}))


def _cli(sock: Path, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "quadctl.cli", *args, "--socket", str(sock)],
                          capture_output=True, text=True, timeout=timeout_s)  # fmt: skip


def test_an_arm_after_a_preflight_reuses_its_read_and_a_client_that_gives_up_cancels_it(
    tmp_path: Path,
) -> None:
    config = write_config(tmp_path, audit="warn")
    with rig(tmp_path, config=config, faults=NO_PARAMS) as r:
        r.wait_state({"ready"}, 20)
        t0 = time.monotonic()
        pre = _cli(r.socket, "preflight", "--config", str(config))
        preflight_s = time.monotonic() - t0
        assert pre.returncode == 8, pre.stdout + pre.stderr  # no answer
        # The read just made (its NoAnswer) is reused: the arm does not pay the retries
        # again (measured: preflight ~20 s, the arm after it well under 1 s).
        t0 = time.monotonic()
        arm = _cli(r.socket, "arm")
        arm_s = time.monotonic() - t0
        assert arm.returncode == 0, arm.stdout + arm.stderr  # audit: warn arms anyway
        assert arm_s < preflight_s / 2, (arm_s, preflight_s)
        assert _cli(r.socket, "disarm").returncode == 0
        r.wait_state({"ready"}, 20)

        # Past the reuse window the next arm reads afresh (the retries again); a client that
        # gives up after 0.5 s hangs up, and the daemon cancels the arm.
        time.sleep(10.5)  # READ_REUSE_S = 10: let the read age out (the behaviour under test)
        gave_up = subprocess.run(
            [sys.executable, "-c",
             "import sys; from quadctl.control_socket import request_sync\n"
             "try:\n request_sync(sys.argv[1], {'cmd': 'arm'}, timeout_s=0.5)\n"
             "except TimeoutError:\n sys.exit(3)\n",
             str(r.socket)], capture_output=True, text=True, timeout=30,
        )  # fmt: skip
        assert gave_up.returncode == 3, gave_up.stdout + gave_up.stderr
        # The daemon's journal (its stderr) says why, once it has cancelled the arm.
        abandoned = '"cmd": "arm", "ok": false, "error": "abandoned by its client"'
        journal = tmp_path / "daemon.log"
        deadline = time.monotonic() + 10.0
        while abandoned not in journal.read_text():
            assert time.monotonic() < deadline, journal.read_text()[-2000:]
            time.sleep(0.05)
        t_abandoned = time.monotonic()
        # The arm's read went with it, so nothing can arm later: no parameter request leaves
        # the daemon after the abandon, over five of the read's retry periods (a read still
        # running asks again every READ_TIMEOUT_S; left running, it would take the
        # preflight's ~20 s before arming).
        time.sleep(5 * READ_TIMEOUT_S)
        parser = mavlink2.MAVLink(None)
        asked = [t for t, data in r.proxy.from_daemon for m in parser.parse_buffer(data) or []
                 if m.get_type() == "PARAM_REQUEST_READ"]  # fmt: skip
        assert asked and max(asked) < t_abandoned + READ_TIMEOUT_S, (max(asked), t_abandoned)
        assert r.call("status")["state"] == "ready"
