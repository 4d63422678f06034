"""The daemon's side of a frame pipe: the handle on the log's writer process (and the
live view's), fed without blocking."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quadctl.recorder.channels import strict_json
from quadctl.recorder.layout import (
    HEADER,
    KIND_ATTACHMENT,
    KIND_EVENT,
    KIND_METADATA,
    KIND_TICK,
)

PENDING_LIMIT = 4 * 1024 * 1024  # bytes waiting for the pipe before frames are dropped
# Ticks are handed to the writer in batches of this many bytes (~8 ticks: 32 ms at 250 Hz,
# what a SIGKILLed daemon can lose at most); events and the rest go at once.
HANDOFF_BYTES = 4096
F_SETPIPE_SZ = 1031  # Linux fcntl: grow the pipe so the writer can fall ~8 s behind


@dataclass
class RecorderStats:
    frames: int = 0
    dropped: int = 0
    errors: list[str] = field(default_factory=list)


class FramePipe:
    """The daemon's handle on a process that takes frames on its stdin: the log's writer
    (``LogWriter``), the live view's server (quadctl.live). Every method returns at once;
    a full pipe drops whole frames (counted), never blocks."""

    def __init__(self, module_args: list[str]) -> None:
        self.stats = RecorderStats()
        self._pending = bytearray()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", *module_args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,
            close_fds=True,
        )
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._fd = self._proc.stdin.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._fd, F_SETPIPE_SZ, 1 << 20)
        os.set_blocking(self._fd, False)
        self._status_fd = self._proc.stdout.fileno()
        os.set_blocking(self._status_fd, False)
        self.broken = False

    @property
    def status_fd(self) -> int:
        return self._status_fd

    def read_status(self) -> list[str]:
        """Lines the writer reported (errors such as a full disk)."""
        try:
            data = os.read(self._status_fd, 65536)
        except BlockingIOError:
            return []
        except OSError:
            return []
        lines = [ln for ln in data.decode(errors="replace").splitlines() if ln]
        self.stats.errors.extend(lines)
        return lines

    def _frame(self, kind: int, payload: bytes, log_time_ns: int, now: bool = True) -> None:
        """Queue a frame; hand the queue to the pipe now, or (ticks) once it holds
        ``HANDOFF_BYTES``: a write and a wake-up of the writer per ~30 ms, not per tick."""
        if self.broken:
            self.stats.dropped += 1
            return
        if len(self._pending) + HEADER.size + len(payload) > PENDING_LIMIT:
            self.stats.dropped += 1
            return
        self._pending += HEADER.pack(kind, len(payload), log_time_ns)
        self._pending += payload
        self.stats.frames += 1
        if now or len(self._pending) >= HANDOFF_BYTES:
            self.flush_pending()

    def flush_pending(self) -> None:
        while self._pending:
            try:
                n = os.write(self._fd, self._pending)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno == errno.EPIPE:
                    self.broken = True
                    self.stats.errors.append("log writer exited (broken pipe)")
                    self._pending.clear()
                    return
                raise
            del self._pending[:n]

    def tick(self, cdr: bytes, log_time_ns: int) -> None:
        """One tick (``encode_tick``'s CDR message)."""
        self._frame(KIND_TICK, cdr, log_time_ns, now=False)

    def json(self, kind: int, record: dict[str, Any], log_time_ns: int | None = None) -> None:
        self._frame(kind, strict_json(record), log_time_ns or time.time_ns())

    def event(self, record: dict[str, Any], log_time_ns: int | None = None) -> None:
        self.json(KIND_EVENT, record, log_time_ns)

    def close(self, timeout_s: float = 10.0) -> None:
        """Hand over what is pending, close the pipe, let the process finish (a writer its file)."""
        os.set_blocking(self._fd, True)
        with contextlib.suppress(OSError):
            if self._pending and not self.broken:
                os.write(self._fd, self._pending)
        self._pending.clear()
        with contextlib.suppress(OSError):
            assert self._proc.stdin is not None
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self.read_status()
        with contextlib.suppress(OSError):
            assert self._proc.stdout is not None
            self._proc.stdout.close()

    @property
    def running(self) -> bool:
        return self._proc.poll() is None


class LogWriter(FramePipe):
    """The daemon's handle on the writer process of one flight's MCAP file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        super().__init__(["quadctl.recorder", "write", str(path)])

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.json(KIND_METADATA, {"name": name, "data": data})

    def attachment(self, name: str, media_type: str, text: str) -> None:
        self.json(KIND_ATTACHMENT, {"name": name, "media_type": media_type, "text": text})
