"""The writer process (``python -m quadctl.recorder write OUT.mcap``): frames from its
stdin into the MCAP file, finished with its index when the daemon goes, even by SIGKILL."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import sys
import time
from typing import IO

from quadctl.recorder.channels import LogChannels, McapSink
from quadctl.recorder.layout import HEADER, KIND_ATTACHMENT, KIND_METADATA

CHUNK_SIZE = 128 * 1024  # ~0.4 s of ticks at 250 Hz: what a killed writer can lose


def read_exact(stream: IO[bytes], n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = stream.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def writer_main(path: str) -> int:
    from mcap.writer import CompressionType, Writer

    status = sys.stdout
    stdin = sys.stdin.buffer
    # Under systemd the daemon runs SCHED_FIFO and we inherit it; a FIFO writer busy
    # compressing would keep the control loop off the CPU. Drop back to normal scheduling.
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        out = open(path, "wb")  # noqa: SIM115 - closed below, after finish()
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile="", library="quadctl")  # no profile: JSON channels too
        channels = LogChannels(McapSink(writer))
    except OSError as exc:
        print(f"ERROR log cannot be written: {exc}", file=status, flush=True)
        while stdin.read(65536):
            pass
        return 1

    failed = False
    last_flush = time.monotonic()
    while True:
        header = read_exact(stdin, HEADER.size)
        if header is None:
            break
        kind, length, log_time = HEADER.unpack(header)
        payload = read_exact(stdin, length)
        if payload is None:
            break
        if failed:
            continue  # keep draining so the daemon never blocks
        try:
            if channels.frame(kind, payload, log_time):
                pass  # a tick, an event, the link's health: on their channels
            elif kind == KIND_METADATA:
                rec = json.loads(payload)
                writer.add_metadata(rec["name"], {str(k): str(v) for k, v in rec["data"].items()})
            elif kind == KIND_ATTACHMENT:
                rec = json.loads(payload)
                writer.add_attachment(
                    create_time=log_time, log_time=log_time, name=rec["name"],
                    media_type=rec["media_type"], data=rec["text"].encode(),
                )  # fmt: skip
            now = time.monotonic()
            if now - last_flush > 0.25:
                out.flush()  # closed chunks reach the OS: a daemon crash cannot lose them
                last_flush = now
        except OSError as exc:
            failed = True
            print(
                f"ERROR log write failed ({errno.errorcode.get(exc.errno or 0, exc.errno)}): {exc}",
                file=status,
                flush=True,
            )
    if not failed:
        try:
            writer.finish()  # type: ignore[no-untyped-call]
            out.close()
        except OSError as exc:
            print(f"ERROR log finish failed: {exc}", file=status, flush=True)
            return 1
    return 0
