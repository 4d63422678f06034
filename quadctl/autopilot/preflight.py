"""``quadctl preflight`` without a daemon: read the autopilot's parameters over the
configured link and audit them (``quadctl.autopilot.audit``), as the daemon does before arming."""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any

from quadctl.autopilot.ardupilot_facts import GCS_SYSID_NAMES
from quadctl.autopilot.audit import (
    ADVICE_PARAMS,
    audit,
    first_problem,
    px4_range_params,
    required_params,
)
from quadctl.autopilot.failover import REPORT_FRESH_S, ScriptReport
from quadctl.autopilot.profiles import facts
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.param_protocol import NoAnswer, ParamReader
from quadctl.mavlink.signing import load_key
from quadctl.settings import Config

HEARTBEAT_WAIT_S = 5.0
ADVICE_RETRIES = 5  # advice only: a name lost five times over is taken as absent, harmlessly


async def read_audit_params(
    reader: ParamReader, config: Config, absent: set[str]
) -> dict[str, float | None]:
    """What ``audit`` reads, by name (None: absent). ``absent`` holds names this autopilot
    does not have (the other name of the GCS system id, a safety switch's parameter): they
    are not asked again, since a name not answered costs every retry. Raises NoAnswer."""
    names = [n for n in required_params(config) if n not in absent]
    values = await reader.read(names) if names else {}
    autopilot = facts(config.daemon.link.profile).autopilot
    if autopilot == "px4":
        ranges = [n for n in px4_range_params(values) if n not in absent]
        if ranges:  # a PWM driver's; absent on simulated and DShot outputs
            got = await reader.read(ranges, retries=ADVICE_RETRIES, require_answer=False)
            absent.update(n for n, v in got.items() if v is None)
            values.update(got)
        values.update({n: None for n in absent if n not in values})
        return values
    if autopilot != "ardupilot":
        return values
    for name in GCS_SYSID_NAMES:  # ArduPilot (the script's sender): the first name it has
        if name not in absent:
            values.update(await reader.read([name], require_answer=False))
        if values.get(name) is not None:
            absent.update(n for n in GCS_SYSID_NAMES if n != name)
            break
    advice = [n for n in ADVICE_PARAMS if n not in absent]
    if advice:
        got = await reader.read(advice, retries=ADVICE_RETRIES, require_answer=False)
        absent.update(n for n, v in got.items() if v is None)
        values.update(got)
    values.update({n: None for n in absent if n not in values})
    return values


async def wait_script_report(link: MavlinkLink, report: ScriptReport) -> float | None:
    """The failover script's version as it reports itself (once a second), waiting up to
    REPORT_FRESH_S for a report; None when none came (no script runs)."""
    loop = asyncio.get_running_loop()
    got: asyncio.Future[None] = loop.create_future()

    def on_message(msg: Any) -> None:
        if msg.get_type() == "NAMED_VALUE_FLOAT":
            report.seen(msg, time.monotonic())
            if report.version is not None and not got.done():
                got.set_result(None)

    link.subscribe(on_message)
    try:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(got, REPORT_FRESH_S)
        return report.fresh_version(time.monotonic())
    finally:
        link.unsubscribe(on_message)


async def audit_over_link(config: Config, url: str | None = None) -> dict[str, Any]:
    """The audit result, in the daemon's shape. Raises NoAnswer when the autopilot stays
    silent and OSError when the link cannot be opened."""
    ours = config.daemon.link
    link = MavlinkLink(
        url or ours.url,
        system_id=ours.system_id,
        component_id=ours.component_id,
        signing_key=load_key(ours.signing_key_file) if ours.signing_key_file else None,
    )
    reader = ParamReader(link)
    await link.start()
    try:
        deadline = time.monotonic() + HEARTBEAT_WAIT_S
        while link.autopilot_heartbeat is None:
            if time.monotonic() > deadline:
                raise NoAnswer(
                    f"no autopilot heartbeat on {link.endpoint} in {HEARTBEAT_WAIT_S:g} s"
                    + link.silence_hint()
                )
            await asyncio.sleep(0.05)
        failover = facts(config.daemon.link.profile).failover_script
        script = await wait_script_report(link, ScriptReport()) if failover else None
        values = await read_audit_params(reader, config, set())
        link_version = link.autopilot_mavlink_version()
    finally:
        await link.close()
    findings = audit(config, values, script, link_version)
    return {
        "ok": first_problem(findings) is None,
        "error": None,
        "findings": [f.as_dict() for f in findings],
        "endpoint": str(link.endpoint),
    }
