"""The operator side of the control socket: one request, a clear outcome, distinct exit codes."""

from __future__ import annotations

import errno
from pathlib import Path
from typing import Any

from quadctl.control_socket import request_sync

EXIT_OK = 0
EXIT_USAGE = 2  # bad arguments or an invalid config
EXIT_NOT_RUNNING = 3  # no daemon listening on the socket
EXIT_PERMISSION = 4  # the socket (or the daemon) refused us
EXIT_REFUSED = 5  # the daemon said no, with its reason
EXIT_INVALID_FILE = 6  # a trajectory or CSV file that cannot be used
EXIT_MISMATCH = 7  # preflight: the autopilot's setup does not hold for the profile
EXIT_NO_ANSWER = 8  # preflight: the autopilot did not answer (or the link cannot be opened)


class ClientError(Exception):
    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def call(
    socket_path: str | Path, payload: dict[str, Any], timeout_s: float = 10.0
) -> dict[str, Any]:
    """Send one request; raise ClientError for every way it can fail."""
    path = Path(socket_path)
    try:
        reply = request_sync(path, payload, timeout_s)
    except FileNotFoundError as exc:
        raise ClientError(EXIT_NOT_RUNNING, f"daemon not running: no socket at {path}") from exc
    except ConnectionRefusedError as exc:
        raise ClientError(
            EXIT_NOT_RUNNING, f"daemon not running: nothing listens on {path}"
        ) from exc
    except PermissionError as exc:
        raise ClientError(
            EXIT_PERMISSION, f"permission denied on {path}: join the daemon's socket group"
        ) from exc
    except TimeoutError as exc:
        raise ClientError(
            EXIT_NOT_RUNNING, f"daemon did not answer on {path} within {timeout_s:g} s"
        ) from exc
    except OSError as exc:
        code = EXIT_PERMISSION if exc.errno == errno.EACCES else EXIT_NOT_RUNNING
        raise ClientError(
            code, f"cannot reach the daemon on {path}: {exc.strerror or exc}"
        ) from exc
    except ConnectionError as exc:
        raise ClientError(EXIT_NOT_RUNNING, f"daemon hung up on {path}: {exc}") from exc
    if not reply.get("ok"):
        error = str(reply.get("error", "refused"))
        code = EXIT_PERMISSION if error.startswith("permission denied") else EXIT_REFUSED
        raise ClientError(code, f"refused by the daemon: {error}")
    return reply


def format_audit(result: dict[str, Any]) -> str:
    """An audit result as `quadctl preflight` prints it: each finding with its fix."""
    findings = result.get("findings") or []
    lines = []
    for f in findings:
        found = "absent" if f["found"] is None else f"{f['found']:g}"
        kind = "" if f["required"] else "  (advice)"
        lines.append(f"{f['param']}: found {found}, needed {f['needed']}{kind}")
        lines.append(f"    why: {f['why']}")
        lines.append(f"    fix: {f['fix']}")
    required = sum(1 for f in findings if f["required"])
    advice = len(findings) - required
    if required:
        lines.append(f"{required} mismatch{'es' if required > 1 else ''}"
                     + (f", {advice} advice" if advice else "") + ": not ready to fly")  # fmt: skip
    else:
        lines.append("all required settings hold" + (f" ({advice} advice)" if advice else ""))
    return "\n".join(lines)


def _audit_line(audit: dict[str, Any] | None) -> str:
    if audit is None:
        return "not run yet"
    if audit.get("error"):
        return f"could not read parameters: {audit['error']}"
    required = [f for f in audit.get("findings", []) if f["required"]]
    if not required:
        return f"ok ({len(audit.get('findings', []))} advice)"
    first = required[0]
    return (
        f"{len(required)} mismatches ({audit.get('mode')}); first: {first['param']} "
        + ("absent" if first["found"] is None else f"{first['found']:g}")
        + f", needed {first['needed']}"
    )


def _fmt(value: Any, spec: str, unit: str = "") -> str:
    return "-" if value is None else f"{value:{spec}}{unit}"


def format_status(st: dict[str, Any]) -> str:
    """The status reply as the lines `quadctl status` prints."""
    link = st.get("link") or {}
    loop = st.get("loop") or {}
    lines = [f"state      {st['state']} ({st.get('reason')})"]
    if st.get("not_ready"):
        lines[0] += f"; not ready: {st['not_ready']}"
    pos = st.get("position_m")
    lines.append(
        "position   "
        + (", ".join(f"{v:+.2f}" for v in pos) + " m (x east, y north, z up)" if pos else "-")
    )
    rtt = link.get("rtt_s")
    lines.append(
        f"link       {link.get('endpoint')}, "
        f"heartbeat {link.get('heartbeat_age_s', float('inf')):.2f} s ago, "
        f"rtt {_fmt(None if rtt is None else 1e3 * rtt, '.1f', ' ms')}"
    )
    for name, s in (link.get("streams") or {}).items():
        lines.append(
            f"  {name:<19} {s['rate_hz']:6.1f} Hz (want {s['wanted_hz']:g}), "
            f"last {1e3 * s['age_s']:.0f} ms ago"
        )
    dropped = {
        k: v for k, v in (link.get("counters") or {}).items() if v and k not in ("received", "sent")
    }
    lines.append(
        "  dropped  " + (", ".join(f"{k} {v}" for k, v in dropped.items()) if dropped else "none")
    )
    bat = st.get("battery")
    lines.append(
        "battery    "
        + (
            f"{bat['voltage_v']:.2f} V, {bat['current_a']:.1f} A, {bat['remaining_pct']:.0f} %"
            if bat
            else "-"
        )
    )
    traj = st.get("trajectory")
    lines.append(
        "trajectory "
        + (f"{traj['source']} ({traj['duration_s']:.1f} s)" if traj else "none uploaded")
    )
    fs = st.get("failsafe")
    lines.append(
        "failsafe   "
        + (f"{fs['reason']} -> {fs['action']} at t={fs['t_s']:.1f} s" if fs else "none")
    )
    lines.append(
        f"loop       {loop.get('rate_hz', 0):.0f} Hz, {loop.get('ticks')} ticks, "
        f"{loop.get('overruns')} overruns, lateness {loop.get('last_lateness_ms', 0):.2f} ms "
        f"(max {loop.get('max_lateness_ms', 0):.2f})"
    )
    pwm = ", ".join(f"{p:.0f}" for p in st.get("pwm_us", []))
    lines.append(f"pwm        {pwm} us" + ("  [dry run]" if st.get("dry_run") else ""))
    lines.append(f"audit      {_audit_line(st.get('audit'))}")
    if st.get("log"):
        lines.append(f"log        {st['log']}")
    if live := st.get("live"):  # daemon.live on: where Foxglove connects, or why not
        lines.append(f"live       {live['said'] or 'starting'}")
    return "\n".join(lines)
