"""Dependency direction (architecture.md): each subpackage imports only what its ``__init__``
docstring says it may; core imports nothing of ours outside core, and no I/O."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "quadctl"
FORBIDDEN_IN_CORE = {"asyncio", "time", "socket", "pymavlink", "mcap", "yaml", "os", "threading"}


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_core_imports_only_core_numpy_and_stdlib_without_io() -> None:
    for path in (PKG / "core").rglob("*.py"):
        for name in _imports(path):
            top = name.split(".")[0]
            assert not (top == "quadctl" and not name.startswith("quadctl.core")), (
                f"{path}: imports {name}"
            )
            assert top not in FORBIDDEN_IN_CORE, f"{path}: imports {name}"


CLI = PKG / "cli"


def test_nothing_imports_the_cli() -> None:
    for path in PKG.rglob("*.py"):
        if CLI not in path.parents:
            assert "quadctl.cli" not in _imports(path), (
                path
            )  # (quadctl.tools.client is not the CLI)


def test_sim_does_not_import_mavlink_or_daemon_into_core_paths() -> None:
    for path in (PKG / "sim").rglob("*.py"):
        assert not any(n.startswith("quadctl.daemon") for n in _imports(path)), path


def test_the_daemons_flight_and_rules_are_pure() -> None:
    """flight.py, supervisor.py and decide.py (their order in a tick) step with the times
    they are given: no clock, no socket, no event loop, no MAVLink. That is what lets
    tests/virtual.py run them in virtual time."""
    for name in ("flight.py", "supervisor.py", "decide.py"):
        path = PKG / "daemon" / name
        for imported in _imports(path):
            top = imported.split(".")[0]
            assert top not in FORBIDDEN_IN_CORE, f"{path}: imports {imported}"
            assert not imported.startswith("quadctl.mavlink"), f"{path}: imports {imported}"


def test_only_the_cli_imports_the_daemon() -> None:
    for path in PKG.rglob("*.py"):
        if path.parent.name != "daemon" and CLI not in path.parents:
            assert not any(n.startswith("quadctl.daemon") for n in _imports(path)), path


# The roles of the tree (each subpackage's __init__ docstring says the same). The shared
# top-level modules are the config, the flight log's format, the control socket's protocol
# and the trajectory files: read by the daemon and the tools alike.
SHARED = {"config", "recorder", "live", "control_socket", "trajectory_file"}
# The settings (what a config file holds, frozen) are read by every part but core, which
# has its own vehicle and gain parameters and needs nothing of the daemon's.
MAY_IMPORT = {
    "core": {"core"},
    "settings": {"core"},
    "mavlink": {"core", "mavlink", "settings"},
    "autopilot": {"core", "mavlink", "autopilot", "settings"},
    "daemon": {"core", "mavlink", "autopilot", "daemon", "settings"} | SHARED,
    "sim": {"core", "mavlink", "autopilot", "sim", "settings"},
    "tools": {"core", "mavlink", "autopilot", "sim", "tools", "settings"} | SHARED,
    **{name: {"core", "mavlink", "settings"} | SHARED for name in SHARED},
    # the config checks a profile's name against the profiles' own table
    "config": {"core", "mavlink", "autopilot", "settings"} | SHARED,
}


def _role(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def test_every_part_of_the_tree_imports_only_what_its_role_may() -> None:
    roles_seen = set()
    for path in PKG.rglob("*.py"):
        role = _role(path)
        if role in ("__init__", "cli"):  # the package's version; the CLI wires everything
            continue
        assert role in MAY_IMPORT, f"{path}: a module outside the tree's roles"
        roles_seen.add(role)
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] != "quadctl" or len(parts) == 1:
                continue
            assert parts[1] in MAY_IMPORT[role], f"{path} ({role}) imports {name}"
    assert roles_seen == set(MAY_IMPORT)


def test_every_subpackage_says_what_it_owns_and_may_import() -> None:
    for init in PKG.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and "import" in doc.lower(), f"{init}: no docstring saying what it may import"


def test_commands_reach_the_daemon_through_their_narrow_interface() -> None:
    """``daemon/commands.py`` takes ``commands.Daemon`` (what a command may touch), not the
    ``FlightDaemon``: no import of ``daemon.py``, no import circle."""
    assert "quadctl.daemon.daemon" not in _imports(PKG / "daemon" / "commands.py")


def _profile_names_compared(path: Path, names: set[str]) -> list[str]:
    """Lines of ``path`` that compare something with an output profile's name (``==``,
    ``!=``, ``in`` a literal collection of them, a ``match`` case on one)."""

    def named(node: ast.AST) -> bool:
        if isinstance(node, ast.Constant):
            return node.value in names
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            return any(named(e) for e in node.elts)
        return False

    def compares(node: ast.AST) -> bool:
        if isinstance(node, ast.Compare):
            return any(named(x) for x in (node.left, *node.comparators))
        return isinstance(node, ast.MatchValue) and named(node.value)

    return [
        f"{path.relative_to(PKG.parent)}:{node.lineno}"  # type: ignore[attr-defined]
        for node in ast.walk(ast.parse(path.read_text()))
        if compares(node)
    ]


def test_only_the_profiles_own_module_decides_anything_by_a_profiles_name() -> None:
    """What each place needs of an output profile is a fact of the profile object
    (``autopilot.profiles.ProfileFacts``) or a method of it: a fourth autopilot path is one
    new entry in ``PROFILES`` and one class, not a hunt for string comparisons."""
    from quadctl.autopilot.profiles import PROFILES

    own = PKG / "autopilot" / "profiles.py"
    # "none" is a word other options use too (a scenario's link times, a socket group)
    names = set(PROFILES) - {"none"}
    found = [
        line
        for path in sorted(PKG.rglob("*.py"))
        if path != own
        for line in _profile_names_compared(path, names)
    ]
    assert found == [], f"profile names compared outside autopilot/profiles.py: {found}"


def test_the_profile_rule_sees_a_comparison_where_one_is() -> None:
    """The rule above would pass on a tree it cannot read: it must find the comparisons its
    own module makes (``for_config`` builds by name)."""
    from quadctl.autopilot.profiles import PROFILES

    assert len(_profile_names_compared(PKG / "autopilot" / "profiles.py", set(PROFILES))) >= 2


# A module this long has a reason, or it should be split (an engineer reading the tree
# finds either the reason or the parts).
MODULE_LINES_MAX = 450


def test_a_module_over_450_lines_says_why_in_its_docstring() -> None:
    long = {
        path: len(path.read_text().splitlines())
        for path in PKG.rglob("*.py")
        if len(path.read_text().splitlines()) > MODULE_LINES_MAX
    }
    silent = [
        f"{path.relative_to(PKG.parent)} ({n} lines)"
        for path, n in sorted(long.items())
        if "Size:" not in (ast.get_docstring(ast.parse(path.read_text())) or "")
    ]
    assert silent == [], f"over {MODULE_LINES_MAX} lines without a 'Size:' reason: {silent}"
