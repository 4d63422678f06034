# Shared by scripts/demo and scripts/test: create or reuse .venv and install quadctl into it.
# Sourced, not run. Re-installs only when pyproject.toml changed since the last install.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${QUADCTL_VENV:-$repo_root/.venv}"
python_bin="${PYTHON:-python3}"
if ! "$python_bin" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
    echo "quadctl needs Python >= 3.11; $python_bin is $("$python_bin" --version 2>&1)" >&2
    exit 1
fi
if [ ! -x "$venv/bin/python" ]; then
    "$python_bin" -m venv "$venv"
fi
stamp="$venv/.quadctl-installed"
if [ ! -f "$stamp" ] || [ "$repo_root/pyproject.toml" -nt "$stamp" ]; then
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    "$venv/bin/python" -m pip install --quiet -e "$repo_root[dev]"
    # Byte-compile our own sources now (pip did the dependencies'), so that the first
    # flight's processes do not compile them while they start.
    "$venv/bin/python" -m compileall -q "$repo_root/quadctl" >/dev/null
    touch "$stamp"
fi
export PATH="$venv/bin:$PATH"
cd "$repo_root"
