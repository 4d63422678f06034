#!/usr/bin/env python3
"""The installed companion, booted: quadctl installed and flown in a Debian container whose
PID 1 is systemd, as on the companion computer.

    sudo scripts/container_test.py [--root DIR] [--keep]

1. Debian 12 (the release companion images ship) by ``debootstrap`` into ``--root`` (reused
   when it is already there), booted with ``systemd-nspawn -b``.
2. ``scripts/install-companion.sh`` from a copy of this checkout, as on the board. The mypyc
   compile is skipped (``QUADCTL_COMPILE_CORE=0``; tests/test_compiled_core.py covers it).
3. The owner's edits: the vehicle file's placeholder mark removed, ``daemon.link.url`` to
   ``serial:/dev/serial0:921600``. ``/dev/serial0`` is a pseudo-terminal here, one end of a
   null-modem pair whose other end is the built-in simulated ArduPilot. Its driver (``pts``)
   is not among the unit's UARTs, so it gets its ``DeviceAllow`` drop-in, as install.md says
   for a board's other UART.
4. ``systemctl start quadctl``, then the installed ``quadctl`` commands with no flags, from a
   bare login shell: status, preflight, arm, takeoff, upload, start. Mid-circle, ``quadctl
   kill`` from a second shell, as an operator in the ``quadctl`` group. Then the daemon is
   frozen (SIGSTOP) and systemd's watchdog must restart it ready, and the flight log the
   service wrote is read back.

Prints what each step found as JSON. Exit 0 when every check held; 1 when one failed; 3 when
this machine cannot boot a container (not root, no network for debootstrap, no nspawn boot),
saying why.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
NAME = f"quadctl-companion-{os.getpid()}"  # nspawn keeps per-name state in /run
SUITE = "bookworm"
MIRROR = "http://deb.debian.org/debian"
# What install-companion.sh apt-installs (present, it installs nothing), plus what boots.
PACKAGES = "systemd,systemd-sysv,dbus,python3,python3-venv,python3-dev,gcc,ca-certificates"
SRC = "/root/quadctl-src"  # the copy of this checkout, inside
SERIAL = "/dev/serial0"  # the daemon's end of the null modem (a Pi's name for its UART)
BOOT_TIMEOUT_S = 120.0
READY_TIMEOUT_S = 60.0
CIRCLE_S = 4.0  # of the circle flown before the kill
TELEMETRY_TIMEOUT_S = 0.3  # as the rig's (tests/conftest.py), for a busy machine


class CannotBoot(Exception):
    """This machine cannot run the test (exit 3): the reason says why."""


class Container:
    """A booted systemd-nspawn container; commands run in it through ``nsenter``."""

    def __init__(self, root: Path, log: Path) -> None:
        self.root = root
        self.log = log.open("wb")
        self.proc = subprocess.Popen(
            ["systemd-nspawn", "-q", "-b", "-D", str(root), f"--machine={NAME}",
             # no machined or host bus here: the container stays in the caller's unit
             "--register=no", "--keep-unit"],
            stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip
        self.leader = self._wait_booted()

    def _wait_booted(self) -> int:
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise CannotBoot(f"systemd-nspawn exited {self.proc.returncode}: {self._log()}")
            for child in _children(self.proc.pid):
                if Path(f"/proc/{child}/comm").read_text().strip() == "systemd":
                    self.leader = child
                    state = self.run("systemctl is-system-running", timeout_s=10).stdout.strip()
                    if state in ("running", "degraded"):
                        return child
            time.sleep(0.5)
        raise CannotBoot(f"the container's systemd did not finish booting: {self._log()}")

    def _log(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text(errors="replace")[-1500:]

    def argv(self, cmd: str, user: str | None = None) -> list[str]:
        """``cmd`` in a bare login shell in the container (root's, or ``user``'s)."""
        shell = ["bash", "-lc", cmd]
        if user is not None:
            shell = ["runuser", "-u", user, "--", *shell]
        env = ["env", "-i", "HOME=/root", "TERM=dumb", "LANG=C.UTF-8",
               "PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
               *(f"{k}={v}" for k, v in os.environ.items() if k.startswith("PIP_"))]  # fmt: skip
        return ["nsenter", "-t", str(self.leader), "-a", "--", *env, *shell]

    def run(self, cmd: str, user: str | None = None, timeout_s: float = 120.0
            ) -> subprocess.CompletedProcess[str]:  # fmt: skip
        return subprocess.run(self.argv(cmd, user), capture_output=True, text=True,
                              timeout=timeout_s)  # fmt: skip

    def spawn(self, cmd: str, log: Path) -> subprocess.Popen[bytes]:
        out = log.open("wb")
        return subprocess.Popen(self.argv(cmd), stdin=subprocess.DEVNULL, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip

    def stop(self) -> None:
        if self.proc.poll() is None:
            subprocess.run(self.argv("systemctl poweroff"), capture_output=True, timeout=30)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in text.split()]


def ensure_tools() -> None:
    """debootstrap and systemd-nspawn, from Debian's packages when missing."""
    if os.geteuid() != 0:
        raise CannotBoot("needs root (debootstrap, systemd-nspawn)")
    if shutil.which("debootstrap") and shutil.which("systemd-nspawn"):
        return
    if not shutil.which("apt-get"):
        raise CannotBoot("no debootstrap or systemd-nspawn, and no apt-get to install them")
    done = subprocess.run(
        "apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "
        "debootstrap systemd-container", shell=True, capture_output=True, text=True,
    )  # fmt: skip
    if done.returncode != 0:
        raise CannotBoot(f"apt-get could not install debootstrap: {done.stderr[-500:]}")


def make_root(root: Path) -> float:
    """A Debian root in ``root`` (kept if it has one): the seconds debootstrap took."""
    if (root / "etc" / "debian_version").exists():
        return 0.0
    t0 = time.monotonic()
    root.parent.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["debootstrap", "--variant=minbase", f"--include={PACKAGES}", SUITE, str(root), MIRROR],
        capture_output=True, text=True,
    )  # fmt: skip
    if done.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        raise CannotBoot(f"debootstrap failed (network?): {done.stdout[-800:]}{done.stderr[-400:]}")
    # The host's CA bundle: where PyPI is reached through this machine's proxy, its CA is
    # in the host's bundle only (PIP_CERT points at it).
    # The same for pip's own configuration (an index, a certificate), where the host has one.
    for name in ("etc/ssl/certs/ca-certificates.crt", "etc/pip.conf", "etc/xdg/pip"):
        host = Path("/") / name
        if host.is_dir():
            shutil.copytree(host, root / name, dirs_exist_ok=True)
        elif host.is_file():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(host, root / name)
    return time.monotonic() - t0


def copy_checkout(root: Path) -> None:
    """This checkout's files (tracked and new, not ignored) into the container at SRC."""
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO, capture_output=True, check=True,
    ).stdout.split(b"\0")  # fmt: skip
    dest = root / SRC.lstrip("/")
    shutil.rmtree(dest, ignore_errors=True)
    for name in filter(None, files):
        src = REPO / name.decode()
        if src.is_file():
            target = dest / name.decode()
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


# The null-modem cable: two pseudo-terminals whose masters pass bytes to each other.
# The daemon's end is linked as SERIAL; the sim's end's path is printed.
NULL_MODEM = r"""
import grp, os, pty, select, sys, tty
a_master, a_slave = pty.openpty()
b_master, b_slave = pty.openpty()
for fd in (a_slave, b_slave):
    tty.setraw(fd)
# The daemon's end as udev makes a board's UART: root:dialout, 0660 (a pty is root:tty 0620)
os.chown(os.ttyname(a_slave), 0, grp.getgrnam("dialout").gr_gid)
os.chmod(os.ttyname(a_slave), 0o660)
if os.path.lexists(sys.argv[1]):
    os.unlink(sys.argv[1])
os.symlink(os.ttyname(a_slave), sys.argv[1])
print(os.ttyname(b_slave), flush=True)
peer = {a_master: b_master, b_master: a_master}
while True:
    for fd in select.select(list(peer), [], [])[0]:
        try:
            data = os.read(fd, 4096)
        except OSError:  # no one has that end open yet
            continue
        os.write(peer[fd], data)
"""


def fly(c: Container, out: Path) -> dict[str, Any]:
    """Steps 3 and 4 in the booted container; what each found."""
    r: dict[str, Any] = {"steps": []}

    def step(name: str, cmd: str, user: str | None = None, timeout_s: float = 120.0) -> Any:
        t0 = time.monotonic()
        try:
            done = c.run(cmd, user, timeout_s)
        except subprocess.TimeoutExpired as exc:
            late = f"\n(timed out after {timeout_s:g} s)"
            done = subprocess.CompletedProcess(cmd, -1, _text(exc.stdout), _text(exc.stderr) + late)
        r["steps"].append({"name": name, "cmd": cmd, "user": user, "rc": done.returncode,
                           "s": round(time.monotonic() - t0, 1),
                           "out": (done.stdout + done.stderr)[-3000:]})  # fmt: skip
        return done

    env = "QUADCTL_COMPILE_CORE=0"
    install = step("install", f"{env} bash {SRC}/scripts/install-companion.sh", timeout_s=900)
    if install.returncode != 0:
        return r
    step("on PATH", "command -v quadctl")
    step("placeholder refused", "systemctl start quadctl; systemctl is-active quadctl")
    # The owner's edits: their vehicle's numbers (here: the shipped ones, declared real) and
    # the UART; the pts driver allowed like any board's other UART driver.
    step("owner's config", (
        "/opt/quadctl/venv/bin/python - <<'EOF'\n"
        "import yaml\n"
        "p = '/etc/quadctl/quadctl.yaml'\n"
        "doc = yaml.safe_load(open(p))\n"
        "doc['vehicle'].pop('placeholder', None)\n"
        f"doc['daemon']['link']['url'] = 'serial:{SERIAL}:921600'\n"
        # the rig's timeout (tests/conftest.py RIG_TELEMETRY_TIMEOUT_S): the sim, the null
        # modem and the daemon share a busy 2-core machine here, not an autopilot's UART
        f"doc['daemon']['failsafe']['telemetry_timeout_s'] = {TELEMETRY_TIMEOUT_S}\n"
        "open(p, 'w').write(yaml.safe_dump(doc, sort_keys=False))\n"
        "EOF\n"
        "rm -rf /etc/systemd/system/quadctl.service.d && systemctl daemon-reload && "
        "quadctl check-config /etc/quadctl/quadctl.yaml"))  # fmt: skip
    (c.root / "root/null_modem.py").write_text(NULL_MODEM)
    cable = c.spawn(f"exec python3 /root/null_modem.py {SERIAL}", out / "cable.log")
    deadline = time.monotonic() + 10
    while not (out / "cable.log").read_text().strip() and time.monotonic() < deadline:
        time.sleep(0.1)
    sim_end = (out / "cable.log").read_text().strip()
    r["sim_end"] = sim_end
    sim = c.spawn(
        f"exec /opt/quadctl/venv/bin/quadctl sim --config /etc/quadctl/quadctl.yaml "
        f"--listen serial:{sim_end}:921600 "
        "--params /opt/quadctl/ardupilot/quadctl-passthrough.parm",
        out / "sim.log",
    )
    try:
        # The unit's device policy: a UART of a driver it does not list stays closed to it...
        step(
            "device policy",
            "since=$(date +%s); systemctl start quadctl; sleep 1; "
            "systemctl is-active quadctl; journalctl -u quadctl --no-pager --since=@$since "
            "| grep 'cannot open the MAVLink link'",
        )
        # ...until a drop-in adds the driver (here pts, the null modem's)
        step(
            "drop-in",
            "systemctl reset-failed quadctl; "
            "mkdir -p /etc/systemd/system/quadctl.service.d && printf '[Service]\\n"
            "DeviceAllow=char-pts rw\\n' > /etc/systemd/system/quadctl.service.d/pty.conf && "
            "systemctl daemon-reload",
        )
        step("start", "systemctl start quadctl && systemctl is-active quadctl")
        step("ready", _wait_state("ready", READY_TIMEOUT_S), timeout_s=READY_TIMEOUT_S + 10)
        step("preflight", "quadctl preflight")
        step("operator", "id pilot || useradd -m -G quadctl pilot")
        step("arm", "quadctl arm", user="pilot")
        step("takeoff", "quadctl takeoff --alt 1 && " + _wait_state("hold", 30), timeout_s=40)
        step("upload", "quadctl upload /opt/quadctl/trajectories/paper_circle.yaml")
        step("circle", f"quadctl start && sleep {CIRCLE_S:g} && quadctl status --json")
        # kill from a second shell: its own nsenter, an operator's login shell
        step("kill", "quadctl kill", user="pilot")
        step("after kill", _wait_state("disarmed|ready", 15) + " && quadctl status --json")
        # A frozen daemon (a stalled kernel, a swap storm): its loop stops pinging systemd's
        # watchdog, and systemd kills it and starts a new one (WatchdogSec, Restart).
        step("watchdog", (
            "pid=$(systemctl show -p MainPID --value quadctl); kill -STOP $pid; "
            # WatchdogSec 2 s, then RestartSec 2 s: a restart ~4 s later, waited for up to 15
            "for i in $(seq 150); do [ $(systemctl show -p NRestarts --value quadctl) != 0 ] "
            "&& break; sleep 0.1; done; "
            "systemctl show -p NRestarts --value quadctl; "
            "journalctl -u quadctl --no-pager | grep -i 'watchdog timeout'; "
            + _wait_state("ready", 30)
            + " && test $(systemctl show -p MainPID --value quadctl) != $pid"
        ), timeout_s=60)  # fmt: skip
        step("log", (
            "systemctl stop quadctl; /opt/quadctl/venv/bin/python - <<'EOF'\n"
            "import glob, json\n"
            "from quadctl.recorder import read_log\n"
            "from quadctl.config import load_config\n"
            "path = sorted(glob.glob('/var/log/quadctl/*.mcap'))[-1]\n"
            "log = read_log(path)\n"
            "motors = log.topic('/motors')\n"
            "events = log.topic('/events')\n"
            "print(json.dumps({'path': path, 'complete': log.complete, 'ticks': len(motors),\n"
            "  'last_pwm_us': motors[-1]['pwm_sent_us'],\n"
            "  'pwm_min_us': load_config('/etc/quadctl/quadctl.yaml').vehicle.pwm_min_us,\n"
            "  'states': [e['to'] for e in events if e.get('kind') == 'transition'],\n"
            "  'kill': [e for e in events if e.get('kind') == 'failsafe']}))\n"
            "EOF"))  # fmt: skip
    finally:
        step("journal", "journalctl -u quadctl --no-pager | tail -40")
        for proc in (sim, cable):
            proc.kill()
            proc.wait()
    r["sim_log"] = (out / "sim.log").read_text(errors="replace")[-2000:]
    return r


def _text(b: bytes | str | None) -> str:
    return b.decode(errors="replace") if isinstance(b, bytes) else (b or "")


def _wait_state(state: str, timeout_s: float) -> str:
    """A shell loop until ``quadctl status --json`` says ``state`` (an ERE: a|b)."""
    return (
        f"(end=$((SECONDS + {int(timeout_s)})); while [ $SECONDS -lt $end ]; do "
        f'quadctl status --json 2>/dev/null | grep -Eq \'"state": "({state})"\' && exit 0; '
        "sleep 0.2; done; quadctl status; exit 1)"
    )


def checks(r: dict[str, Any]) -> dict[str, bool]:
    """Each thing the test asserts, by name."""
    steps = {s["name"]: s for s in r["steps"]}

    def ok(name: str) -> bool:
        return name in steps and steps[name]["rc"] == 0

    log: dict[str, Any] = {}
    if ok("log"):
        log = json.loads(steps["log"]["out"].strip().splitlines()[-1])
    r["flight_log"] = log
    # Informational, not a check: whether the unit's DevicePolicy=closed kept it from a UART
    # of a driver it does not list (on a cgroup v1 host nspawn leaves the container no
    # device controller to apply it with, and the daemon opens the pty without its drop-in).
    if "device policy" in steps:
        r["device_policy_enforced"] = not steps["device policy"]["out"].startswith("active")
    return {
        "installed": ok("install"),
        "quadctl on PATH": ok("on PATH")
        and steps["on PATH"]["out"].strip() == "/usr/local/bin/quadctl",
        "a placeholder vehicle does not start": "placeholder refused" in steps
        and steps["placeholder refused"]["out"].strip() != "active",
        "started": ok("start"),
        "ready with no flags": ok("ready"),
        "preflight passes": ok("preflight"),
        "an operator arms": ok("arm"),
        "took off": ok("takeoff"),
        "circle uploaded and flying": ok("circle")
        and '"state": "tracking"' in steps["circle"]["out"],
        "kill from a second shell": ok("kill") and ok("after kill"),
        "a frozen daemon is restarted by the watchdog": ok("watchdog")
        and steps["watchdog"]["out"].split()[0] != "0",
        "the log ends at the motor minimum": bool(log) and log["complete"]
        and set(log["last_pwm_us"]) == {log["pwm_min_us"]},
    }  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path("/var/tmp/quadctl-container/root"))
    parser.add_argument("--out", type=Path, default=None, help="logs (default: beside --root)")
    parser.add_argument("--keep", action="store_true", help="keep the root for the next run")
    args = parser.parse_args()
    out = args.out or args.root.parent
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"root": str(args.root)}
    container = None
    try:
        ensure_tools()
        report["debootstrap_s"] = round(make_root(args.root), 1)
        copy_checkout(args.root)
        t0 = time.monotonic()
        container = Container(args.root, out / "boot.log")
        report["boot_s"] = round(time.monotonic() - t0, 1)
        report |= fly(container, out)
    except CannotBoot as exc:
        report["cannot_boot"] = str(exc)
        print(json.dumps(report, indent=1))
        return 3
    finally:
        if container is not None:
            container.stop()
        if not args.keep:
            shutil.rmtree(args.root, ignore_errors=True)
    report["checks"] = checks(report)
    print(json.dumps(report, indent=1))
    return 0 if all(report["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
