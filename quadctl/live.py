"""The live view: the flight log's channels served to Foxglove while the daemon runs.

A process of its own (``python -m quadctl.live serve HOST PORT``) runs a Foxglove WebSocket
server (``foxglove-sdk``, the optional extra ``quadctl[live]``) and takes frames on its stdin
as the log's writer does (``recorder.FramePipe``): the same channels, schemas and messages
(``recorder.LogChannels``), so the shipped Foxglove layout shows a live vehicle as it shows
a log. The daemon hands it every ``every``-th tick (``daemon.live.tick_rate_hz``, 50 Hz by
default: the 3D pose, the reference and the plots at that rate), every event (the Log
panel) and the link's health once a second, from arm to disarm and between flights alike.

Why a process: the server's work (serialising for each client, a client that stalls or
floods) must cost the control tick nothing, and in a thread it would hold the GIL. The
daemon's side is the one non-blocking pipe write per ~8 ticks that the log already pays;
a full pipe drops frames, never blocks. A server that cannot start (foxglove-sdk missing,
the port taken) is a warning in the daemon's events, never a reason not to fly.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
from collections.abc import Callable
from typing import Any

from quadctl.recorder.channels import LogChannels
from quadctl.recorder.layout import HEADER, KIND_LINK
from quadctl.recorder.process import read_exact
from quadctl.recorder.writer import FramePipe
from quadctl.settings import LiveParams

INSTALL_HINT = f"{sys.executable} -m pip install 'foxglove-sdk>=0.30' (the 'live' extra)"
SERVER_NAME = "quadctl"


def unavailable() -> str | None:
    """Why the live view cannot run here (None: it can)."""
    if importlib.util.find_spec("foxglove") is None:
        return f"daemon.live is on but foxglove-sdk is not installed: {INSTALL_HINT}"
    return None


class LiveFeed:
    """The daemon's side: the server process, started with the daemon, and what it is
    handed. ``say(message)`` reports what the server says (its address, its failure) as
    the daemon's events; every method returns at once."""

    def __init__(self, params: LiveParams, loop_rate_hz: float, say: Callable[[str], None]):
        self.params = params
        self.every = max(1, round(loop_rate_hz / params.tick_rate_hz))
        self.pipe: FramePipe | None = None
        self.said = ""  # the last thing it said (status's "live")

        def say_and_keep(message: str) -> None:
            self.said = message
            say(message)

        self.say = say_and_keep
        missing = unavailable()
        if missing is not None:
            self.say(f"live view off: {missing}")
            return
        try:
            self.pipe = FramePipe(["quadctl.live", "serve", params.host, str(params.port)])
        except OSError as exc:  # no process to be had (memory, a process limit)
            self.say(f"live view off: its server did not start: {exc}")

    def due(self, tick: int) -> bool:
        return self.pipe is not None and tick % self.every == 0

    def tick(self, cdr: bytes, log_time_ns: int) -> None:
        if self.pipe is not None:
            self.pipe.tick(cdr, log_time_ns)

    def event(self, record: dict[str, Any]) -> None:
        if self.pipe is not None:
            self.pipe.event(record)

    def link(self, health: dict[str, Any]) -> None:
        """Once a second: the link's health, and what the server said meanwhile."""
        if self.pipe is None:
            return
        self.pipe.flush_pending()  # the ticks of the last batch, at a second's end at least
        self.pipe.json(KIND_LINK, health)
        for line in self.pipe.read_status():
            self.say(f"live view: {line}")
        if not self.pipe.running:
            self.say("live view off: its server exited (the flight is not affected)")
            self.pipe = None

    def status(self) -> dict[str, Any]:
        p = self.params
        # frames_dropped: a server too slow for its pipe (the daemon never waits for it)
        dropped = self.pipe.stats.dropped if self.pipe is not None else 0
        return {"host": p.host, "port": p.port, "tick_rate_hz": p.tick_rate_hz,
                "running": self.pipe is not None, "said": self.said,
                "frames_dropped": dropped}  # fmt: skip

    def close(self) -> None:
        if self.pipe is not None:
            self.pipe.close(timeout_s=5.0)
            self.pipe = None


# ---- the server process --------------------------------------------------------------


class FoxgloveSink:
    """foxglove-sdk's channels as a recorder.Sink: what is logged on them goes to each
    subscribed client (a client that falls behind loses its oldest messages, no one else's)."""

    def __init__(self) -> None:
        import foxglove

        self._fx = foxglove

    def channel(self, topic: str, encoding: str, schema: tuple[str, str, bytes]) -> Any:
        name, schema_encoding, data = schema
        return self._fx.Channel(
            topic, message_encoding=encoding,
            schema=self._fx.Schema(name=name, encoding=schema_encoding, data=data),
        )  # fmt: skip

    def add(self, channel: Any, data: bytes, log_time_ns: int) -> None:
        channel.log(data, log_time=log_time_ns)


def serve_main(host: str, port: int) -> int:
    status = sys.stdout
    stdin = sys.stdin.buffer
    with contextlib.suppress(AttributeError, OSError):  # as the log's writer: off SCHED_FIFO
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(5)  # below the daemon and its log writer, whatever the scheduler
    try:
        import foxglove

        server = foxglove.start_server(name=SERVER_NAME, host=host, port=port)
    except Exception as exc:  # foxglove raises RuntimeError("FoxgloveError: …")
        print(f"ERROR cannot serve on {host}:{port}: {exc}", file=status, flush=True)
        while stdin.read(65536):  # drain until the daemon closes the pipe: it never blocks
            pass
        return 1
    channels = LogChannels(FoxgloveSink())
    print(f"serving Foxglove on ws://{host}:{server.port}", file=status, flush=True)
    try:
        while (header := read_exact(stdin, HEADER.size)) is not None:
            kind, length, log_time = HEADER.unpack(header)
            payload = read_exact(stdin, length)
            if payload is None:
                break
            channels.frame(kind, payload, log_time)  # metadata, attachments: the file's only
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "serve":
        sys.exit(serve_main(sys.argv[2], int(sys.argv[3])))
    print("usage: python -m quadctl.live serve HOST PORT", file=sys.stderr)
    sys.exit(2)
