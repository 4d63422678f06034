#!/usr/bin/env bash
# Install quadctl as a systemd service on the companion computer (Debian/Ubuntu, armhf/aarch64).
#   sudo scripts/install-companion.sh            # from a checkout of this repository
# Creates the quadctl system user, a virtual environment in /opt/quadctl/venv, the config in
# /etc/quadctl/quadctl.yaml (kept if it exists), and the unit; enables it without starting.
set -euo pipefail
[ "$(id -u)" -eq 0 ] || { echo "run as root (sudo)" >&2; exit 1; }
src="$(cd "$(dirname "$0")/.." && pwd)"
prefix=/opt/quadctl

apt-get install -y python3-venv python3-dev gcc >/dev/null
# PyPI has aarch64 wheels of every dependency, but none for armhf (32-bit, e.g. the Odroid
# XU4's image) of numpy, PyYAML, lz4 and zstandard: pip would compile them for an hour.
# There the distribution's builds serve, seen by the venv through its system site-packages.
venv_opts=()
if [ "$(dpkg --print-architecture)" = armhf ]; then
    apt-get install -y python3-numpy python3-yaml python3-lz4 python3-zstandard python3-lxml >/dev/null
    venv_opts=(--system-site-packages)
fi
getent group quadctl >/dev/null || groupadd --system quadctl
id quadctl >/dev/null 2>&1 || useradd --system --gid quadctl --groups dialout \
    --home-dir /nonexistent --shell /usr/sbin/nologin quadctl

install -d -m 0755 "$prefix"
python3 -m venv "${venv_opts[@]}" "$prefix/venv"
"$prefix/venv/bin/pip" install --quiet --upgrade pip
"$prefix/venv/bin/pip" install --quiet "$src"
# The flight core compiled with mypyc in the installed copy: Controller.step ~2.5x faster,
# the same bits (tests/test_compiled_core.py). Without a compiler it stays interpreted.
# -I: the installed copy, never a quadctl/ in the current directory. QUADCTL_COMPILE_CORE=0
# skips it (the booted-container test, scripts/container_test.py).
site=$("$prefix/venv/bin/python" -I -c 'import pathlib, quadctl; print(pathlib.Path(quadctl.__file__).parents[1])')
if [ "${QUADCTL_COMPILE_CORE:-1}" = 0 ]; then
    echo "QUADCTL_COMPILE_CORE=0: quadctl/core stays interpreted"
elif "$prefix/venv/bin/pip" install --quiet "mypy>=1.10" \
        && "$src/scripts/compile-core" "$prefix/venv/bin/python" "$site"; then
    :
else
    echo "warning: could not compile quadctl/core with mypyc; it runs interpreted" >&2
fi
install -m 0644 "$src/README.md" "$prefix/README.md"
# `quadctl` on every operator's PATH: `quadctl kill` from a bare shell. With no flags the
# commands read /etc/quadctl/quadctl.yaml (below) for the daemon's socket.
ln -sfn "$prefix/venv/bin/quadctl" /usr/local/bin/quadctl
install -d -m 0755 "$prefix/trajectories"
install -m 0644 "$src"/config/trajectories/*.yaml "$prefix/trajectories/"
# The autopilot's half of the set-up: `param load` it from a ground station (README).
install -d -m 0755 "$prefix/ardupilot"
install -m 0644 "$src"/config/ardupilot/*.parm "$src"/config/ardupilot/scripts/quadctl_failover.lua "$prefix/ardupilot/"
install -d -m 0755 "$prefix/px4"
install -m 0644 "$src"/config/px4/*.params "$prefix/px4/"

install -d -m 0750 -g quadctl /etc/quadctl
if [ ! -e /etc/quadctl/quadctl.yaml ]; then
    # A real vehicle flies s500-realistic.yaml (its gains scheduled on the EKF's noise: the
    # paper's s500.yaml chatters and tips over with real motors and noise, tuning.md), as
    # one whole file: its base merged in, so it stands alone in /etc.
    whole=$(mktemp)
    "$prefix/venv/bin/python" -I -c 'import sys; from quadctl.config import load_config
sys.stdout.write(load_config(sys.argv[1]).document)' "$src/config/s500-realistic.yaml" >"$whole"
    install -m 0640 -g quadctl "$whole" /etc/quadctl/quadctl.yaml
    rm -f "$whole"
    echo "installed /etc/quadctl/quadctl.yaml: edit daemon.link.url (e.g. serial:/dev/ttySAC0:921600)"
fi
# The installed file is the paper's S500 until the user puts in their vehicle's numbers and
# deletes vehicle.placeholder: until then `quadctl run` (the service) refuses to start.
"$prefix/venv/bin/quadctl" check-config --allow-placeholder /etc/quadctl/quadctl.yaml
if "$prefix/venv/bin/quadctl" check-config /etc/quadctl/quadctl.yaml >/dev/null 2>&1; then :; else
    echo "edit /etc/quadctl/quadctl.yaml: your vehicle's mass, inertia, motor curve and frame, then delete vehicle.placeholder (the service refuses to start until then)"
fi

install -m 0644 "$src/systemd/quadctl.service" /etc/systemd/system/quadctl.service
systemd-analyze verify /etc/systemd/system/quadctl.service
systemctl daemon-reload
systemctl enable quadctl.service
echo "enabled quadctl.service; start it with: systemctl start quadctl"
echo "operators need the quadctl group for the control socket: usermod -aG quadctl USER"
echo "set up the autopilot: ArduPilot with $prefix/ardupilot/quadctl-passthrough.parm (or quadctl-guided.parm for ardupilot-guided) and $prefix/ardupilot/quadctl_failover.lua on its SD card in APM/scripts/, then reboot it; PX4 with $prefix/px4/quadctl-offboard.params and quadctl-telem2.params (the companion port), then reboot it; then: quadctl preflight"
