"""Reading a flight log back, whole or cut short (a streaming read of everything before
the cut), and the platform a re-run's last bits depend on."""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadctl.recorder.channels import LogChannels, McapSink, strict_json
from quadctl.recorder.layout import (
    STATE_NAMES,
    STATE_NAMES_BEFORE_AUTOPILOT,
    TICK_LAYOUT,
    TICK_TOPIC,
    TICK_TOPICS,
    TickDecoder,
    encode_tick,
    join_tick,
)


def _none_to_nan(msg: dict[str, Any]) -> dict[str, Any]:
    """A tick topic's message as the daemon had it: null back to NaN."""
    for key, value in msg.items():
        if value is None:
            msg[key] = math.nan
        elif isinstance(value, list) and None in value:
            msg[key] = [math.nan if v is None else v for v in value]
    return msg


def _decode(topic: str, data: bytes) -> dict[str, Any]:
    msg: dict[str, Any] = json.loads(data)
    return _none_to_nan(msg) if topic in TICK_TOPICS else msg


def platform_id() -> str:
    """What decides a re-run's last bits: CPU kind and model, the C library's maths (which
    build of sin, cos, exp it runs), Python, numpy."""
    import platform

    import numpy as np

    model, flags = "", ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if not model and line.startswith(("model name", "Model", "CPU part")):
                model = line.split(":", 1)[1].strip()
            elif not flags and line.startswith(("flags", "Features")):
                flags = line.split(":", 1)[1]
    return (
        f"{platform.machine()}; {model or 'cpu unknown'}; {_libm(platform.machine(), flags)}; "
        f"{platform.python_implementation()} {platform.python_version()}; numpy {np.__version__}"
    )


def _libm(machine: str, cpu_flags: str) -> str:
    """The C library and, on x86-64, whether its maths runs the FMA builds. glibc picks
    them at load time on a CPU with FMA, and their last bits differ from the plain ones:
    the same flight re-run with GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA (a CPU without FMA,
    on this one) kept 331 of 7935 ticks identical, max |ΔPWM| 1.7e-11 µs. numpy's kernels
    (NPY_DISABLE_CPU_FEATURES) and OpenBLAS's (OPENBLAS_CORETYPE) changed no bit: the tick
    runs on Python floats, and numpy only inverts the mixer matrix once."""
    import platform

    lib, version = platform.libc_ver()
    name = f"{lib or 'libc'} {version}".strip()
    if machine not in ("x86_64", "AMD64"):
        return name  # aarch64 and armhf glibc have one build of their maths
    hwcaps = [t.split("=", 1)[1] for t in os.environ.get("GLIBC_TUNABLES", "").split(":")
              if t.startswith("glibc.cpu.hwcaps=")]  # fmt: skip
    masked = any("-FMA" in h.split(",") for h in hwcaps)
    return f"{name} {'fma' if 'fma' in cpu_flags.split() and not masked else 'no-fma'}"


@dataclass
class FlightLog:
    """Everything read back from one MCAP file."""

    path: Path
    complete: bool  # it had its summary and footer (False: read by streaming after a cut)
    messages: dict[str, list[tuple[int, dict[str, Any]]]]  # topic → [(log_time_ns, message)]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [m for _, m in self.messages.get(name, [])]

    @property
    def state_names(self) -> tuple[str, ...]:
        """What each /timing ``state`` index means in this log (STATE_NAMES)."""
        meta = self.metadata.get("quadctl", {})
        if meta.get("states"):
            return tuple(meta["states"].split(","))
        version = meta.get("version", "0.0").split(".")[:2]
        major_minor = tuple(int(x) for x in version if x.isdigit())
        return STATE_NAMES if major_minor >= (0, 8) else STATE_NAMES_BEFORE_AUTOPILOT

    def state_index(self, name: str) -> int:
        return self.state_names.index(name)


class _Collect:
    """Messages as read, per topic; /tick decoded by its own schema into its topics."""

    def __init__(self) -> None:
        self.msgs: dict[str, list[tuple[int, dict[str, Any]]]] = {}
        self._decoders: dict[bytes, TickDecoder] = {}

    def add(self, topic: str, encoding: str, schema: bytes, log_time: int, data: bytes) -> None:
        if topic == TICK_TOPIC and encoding == "cdr":
            decoder = self._decoders.get(schema)
            if decoder is None:
                decoder = self._decoders[schema] = TickDecoder(schema.decode())
            for t, msg in decoder(data).items():
                self.msgs.setdefault(t, []).append((log_time, msg))
        else:
            self.msgs.setdefault(topic, []).append((log_time, _decode(topic, data)))


def read_log(path: str | Path) -> FlightLog:
    """Read a log (this version's or an earlier one's); a file cut short (no footer) is
    read by streaming up to the cut."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = Path(path)
    try:
        with p.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            got = _Collect()
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                got.add(
                    channel.topic, channel.message_encoding, schema.data if schema else b"",
                    message.log_time, message.data,
                )  # fmt: skip
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            att = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        return FlightLog(p, True, got.msgs, meta, att)
    except (McapError, struct.error, EOFError, ValueError, AssertionError):
        return _stream_read(p)


def _stream_read(p: Path) -> FlightLog:
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, bytes] = {}
    channels: dict[int, Channel] = {}
    got = _Collect()
    meta: dict[str, dict[str, str]] = {}
    att: dict[str, bytes] = {}
    with p.open("rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.data
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    ch = channels[record.channel_id]
                    with contextlib.suppress(ValueError, struct.error):
                        got.add(
                            ch.topic, ch.message_encoding, schemas.get(ch.schema_id, b""),
                            record.log_time, record.data,
                        )  # fmt: skip
                elif isinstance(record, Metadata):
                    meta[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    att[record.name] = bytes(record.data)
        except (
            Exception
        ):  # the cut: a truncated record ends the stream (struct.error, McapError, …)
            pass
    return FlightLog(p, False, got.msgs, meta, att)


def rewrite_complete(log: FlightLog, out_path: str | Path) -> Path:
    """Write a log (e.g. one cut short, or one of an earlier version) again as a complete,
    indexed MCAP file in this version's format."""
    from mcap.writer import CompressionType, Writer

    out = Path(out_path)
    topics = [t for t, _ in TICK_LAYOUT]
    with out.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="quadctl-replay")
        channels = LogChannels(McapSink(w))
        lists = [log.messages.get(t, []) for t in topics]
        for i in range(min(len(x) for x in lists)):
            tick = join_tick({t: x[i][1] for t, x in zip(topics, lists, strict=True)})
            channels.tick(encode_tick(tick), lists[0][i][0])
        for t, record in log.messages.get("/events", []):
            channels.event(record, t)
        for t, record in log.messages.get("/link", []):
            channels.link(strict_json(record), t)
        for name, data in log.metadata.items():
            w.add_metadata(name, data)
        for name, blob in log.attachments.items():
            w.add_attachment(
                create_time=0, log_time=0, name=name, media_type="text/plain", data=blob
            )
        w.finish()  # type: ignore[no-untyped-call]
    return out
