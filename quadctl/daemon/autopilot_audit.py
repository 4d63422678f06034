"""The connected autopilot's setup, checked against the profile (the rules of
``quadctl.autopilot.audit``).

Run when an autopilot connects and again before every arm; a mismatch refuses the arm
unless ``daemon.audit`` is ``warn``. ArduPilot's failover script counts as present when
its report (``autopilot.failover``) came on the daemon's link within the last seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

from quadctl.autopilot.audit import Finding, audit, first_problem
from quadctl.autopilot.failover import REPORT_FRESH_S, ScriptReport
from quadctl.autopilot.preflight import read_audit_params
from quadctl.autopilot.profiles import facts
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.param_protocol import NoAnswer, ParamReader
from quadctl.settings import Config

# What an audit read is reused for this long (`preflight`, then `arm`), unless a
# PARAM_VALUE nobody asked for came in between (a parameter changed): an autopilot that
# answers nothing costs its retries (~3 s, 12 s with the advice) once, not per command.
READ_REUSE_S = 10.0


class AutopilotAudit:
    def __init__(
        self,
        config: Config,
        link: MavlinkLink,
        script: ScriptReport,
        clock_s: Callable[[], float],
        emit: Callable[..., Any],
    ) -> None:
        self.config = config
        self.link = link
        self.script = script  # the failover script's reports on this link (the daemon's)
        self.reader = ParamReader(link)
        self._clock_s = clock_s  # the flight clock, for the result's time
        self._emit = emit
        self.result: dict[str, Any] | None = None
        self.absent: set[str] = set()  # names this autopilot has not (read_audit_params)
        self._lock = asyncio.Lock()
        # The last read: (monotonic time, the reader's unsolicited count then, values or
        # the NoAnswer it raised).
        self._last_read: tuple[float, int, dict[str, float | None] | NoAnswer] | None = None

    def forget(self) -> None:
        """The autopilot went away: a new one (or the same, rebooted) is read afresh."""
        self.result = None
        self._last_read = None

    def connected(self) -> None:
        self.absent.clear()

    async def run(self, fresh: bool = False) -> dict[str, Any]:
        """Read the autopilot's parameters and check them against the profile (``fresh``:
        read them now, never reuse a recent read: what `preflight` asks for).

        The result (also in ``status`` and, as an ``audit`` event, in the flight log):
        ``ok`` when nothing required is wrong, ``error`` when the parameters could not be
        read, and every finding.
        """
        async with self._lock:  # an arm waits for the audit already running
            t = round(self._clock_s(), 3)
            try:
                values = await self._read(fresh)
            except NoAnswer as exc:
                result: dict[str, Any] = {"ok": False, "t_s": t, "error": str(exc), "findings": []}
            else:
                script = await self._script_version()
                findings = audit(self.config, values, script, self.link.autopilot_mavlink_version())
                result = {"ok": first_problem(findings) is None, "t_s": t, "error": None,
                          "findings": [f.as_dict() for f in findings]}  # fmt: skip
        result["mode"] = self.config.daemon.audit
        self.result = result
        self._emit("audit", ok=result["ok"], error=result["error"], findings=result["findings"])
        return result

    async def _script_version(self) -> float | None:
        """ArduPilot's failover script as it reports itself: waits up to REPORT_FRESH_S for
        a report when there is none yet (it reports once a second; an audit right after the
        connection may come first). None for PX4, or when no script runs."""
        if not facts(self.config.daemon.link.profile).failover_script:
            return None
        deadline = self.link.clock() + REPORT_FRESH_S
        while (version := self.script.fresh_version(self.link.clock())) is None:
            if self.link.clock() >= deadline:
                break
            await asyncio.sleep(0.05)
        return version

    async def _read(self, fresh: bool) -> dict[str, float | None]:
        """The audited parameters: a read of the last READ_REUSE_S again, if nothing has
        changed since (raises its NoAnswer again) and ``fresh`` is false, else afresh.
        Not every autopilot announces a change on every link, so an explicit check reads."""
        last = self._last_read
        if (
            not fresh
            and last is not None
            and self.link.clock() - last[0] <= READ_REUSE_S
            and last[1] == self.reader.unsolicited
        ):
            if isinstance(last[2], NoAnswer):
                raise last[2]
            return last[2]
        try:
            values = await read_audit_params(self.reader, self.config, self.absent)
        except NoAnswer as exc:
            self._last_read = (self.link.clock(), self.reader.unsolicited, exc)
            raise
        self._last_read = (self.link.clock(), self.reader.unsolicited, values)
        return values

    async def run_quietly(self) -> None:
        with contextlib.suppress(Exception):  # logged as the audit event; arm audits again
            await self.run()

    def refusal(self, result: dict[str, Any]) -> str | None:
        """Why the audit stops an arm, or None (it passed, or the config says warn)."""
        if result["error"]:
            problem = f"cannot read the autopilot's parameters: {result['error']}"
        else:
            first = first_problem([Finding(**f) for f in result["findings"]])
            if first is None:
                return None
            problem = f"autopilot setup: {first.text()}"
        if self.config.daemon.audit == "warn":
            self._emit("audit", message=f"arming anyway (audit: warn): {problem}")
            return None
        return f"{problem} (`quadctl preflight` lists every mismatch; audit: warn arms anyway)"
