"""The flight log's lifecycle: one MCAP per flight, opened at the arm, closed at the disarm.

The writing happens in another process (``quadctl.recorder``); nothing here waits for
I/O in a tick. Closing hands the writer's last chunk and summary to a thread.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from collections.abc import Callable, Coroutine, Iterable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import quadctl
from quadctl.daemon.decide import Decision
from quadctl.daemon.flight import State
from quadctl.daemon.supervisor import Observation
from quadctl.recorder.layout import (
    KIND_LINK,
    STATE_NAMES,
    ErrorsRecord,
    MotorsRecord,
    ObserverRecord,
    ReferenceRecord,
    StateRecord,
    TickRecord,
    TimingRecord,
    WrenchRecord,
)
from quadctl.recorder.reader import platform_id
from quadctl.recorder.writer import LogWriter
from quadctl.settings import Config

# The log's encoding of the flight state (recorder.STATE_NAMES): a State it does not name
# stops the daemon here, at import, not a flight's log at its first tick in that state.
STATE_INDEX = {s: STATE_NAMES.index(s.value) for s in State}


def tick_record(timing: TimingRecord, obs: Observation, decision: Decision, t0: float
                ) -> TickRecord:  # fmt: skip
    """One tick's record, whole, for the flight's log and the live view alike: ``timing``
    as the loop measured it, the telemetry as the tick observed and judged it, the
    decision as it was sent; measurement times from ``t0`` (the daemon's start)."""
    out = decision.out
    return TickRecord(
        timing,
        StateRecord.of(obs.state, obs.pos_measured_s - t0, obs.att_measured_s - t0),
        ReferenceRecord.of(decision.ref, out),
        ErrorsRecord.of(out),
        ObserverRecord.of(out),
        WrenchRecord.of(out),
        MotorsRecord.of(out, decision.pwm_cmd_us, decision.pwm_us),
    )


class FlightRecording:
    def __init__(
        self,
        log_dir: Path,
        config: Config,
        profile_name: str,
        dry_run: bool,
        spawn: Callable[[Coroutine[Any, Any, None]], None],
        emit: Callable[..., Any],
    ) -> None:
        self.log_dir = log_dir
        self.config = config
        self.profile_name = profile_name
        self.dry_run = dry_run
        self._spawn = spawn
        self._emit = emit
        self.writer: LogWriter | None = None
        self.path: Path | None = None

    @property
    def open(self) -> bool:
        return self.writer is not None

    def start(self, history: Iterable[dict[str, Any]]) -> str | None:
        """Start this flight's MCAP, with the events so far; returns why it cannot."""
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            path = self._new_path()  # creating it is the check that we may write there
        except OSError as exc:
            return f"log directory {self.log_dir} is not writable: {exc.strerror or exc}"
        self.writer = writer = LogWriter(path)
        self.path = path
        c = self.config
        writer.metadata(
            "quadctl",
            {
                "version": quadctl.__version__,
                "config_source": c.source,
                "rate_hz": str(c.loop.rate_hz),
                "profile": self.profile_name,
                "dry_run": str(self.dry_run),
                # what `replay --rerun` needs to know to expect the same bits (replay.py)
                "platform": platform_id(),
                "states": ",".join(STATE_NAMES),  # /timing state's meaning
            },
        )
        writer.metadata("vehicle", {k: json.dumps(v) for k, v in asdict(c.vehicle).items()})
        # The gains flown: an attitude-target profile's own (attitude_target_gains).
        gains = c.gains_for(self.profile_name)
        writer.metadata("gains", {k: json.dumps(v) for k, v in asdict(gains).items()})
        if c.document:  # the whole config, a base merged in
            writer.attachment("config.yaml", "application/yaml", c.document)
        for record in history:  # what happened before the flight: connection, readiness
            writer.event(record)
        return None

    def _new_path(self) -> Path:
        """A file name of our own, created here: two arms in one second (a refused one and
        its retry) must not share a file, nor may a writer still finishing the last one."""
        base = f"flight-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
        for n in range(1, 1000):
            path = self.log_dir / (f"{base}.mcap" if n == 1 else f"{base}-{n}.mcap")
            try:
                path.touch(exist_ok=False)
            except FileExistsError:
                continue
            return path
        raise OSError(f"{self.log_dir}: no free file name for {base}")

    def event(self, record: dict[str, Any]) -> None:
        if self.writer is not None:
            self.writer.event(record)

    def link_health(self, health: dict[str, Any]) -> list[str]:
        """Log the link's counters; returns what the writer has to say (its status lines)."""
        if self.writer is None:
            return []
        self.writer.json(KIND_LINK, health)
        return list(self.writer.read_status())

    def close(self, t_s: float) -> None:
        if self.writer is None:
            return
        writer, self.writer = self.writer, None
        writer.event({"kind": "log", "t_s": round(t_s, 4), "message": "log closed",
                      "frames": writer.stats.frames, "dropped": writer.stats.dropped})  # fmt: skip

        async def finish() -> None:
            # The writer compresses the last chunk and writes the file's summary: ~0.1 s, more
            # for a writer just started (CI: a refused arm stalled the loop 113 ms). A thread
            # waits for it, not the control loop.
            await asyncio.to_thread(writer.close)
            self._emit(
                "log",
                message=f"closed {writer.path}",
                frames=writer.stats.frames,
                dropped=writer.stats.dropped,
            )

        self._spawn(finish())

    def tick(self, cdr: bytes, log_time_ns: int) -> None:
        """One tick's record (``tick_record``)."""
        if self.writer is not None:
            self.writer.tick(cdr, log_time_ns)
