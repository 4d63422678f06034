"""The MCAP flight log: a writer process fed by a pipe, and a reader that survives crashes.

Why a separate process: JSON encoding (~50–75 µs a tick) and closing a zstd chunk
(11–22 ms) must never delay a control tick, and in a thread they would still hold the
GIL. The daemon packs each tick into a fixed struct of doubles (~1 µs) and writes the
frame to a non-blocking pipe; the writer process turns it into JSON messages on one
channel per topic. A full pipe drops whole frames (counted), never blocks. When the
daemon dies, even by SIGKILL, the writer sees end-of-file and finishes the file with
its index; if the writer itself is killed, chunks of ~0.4 s bound the loss, and
``read_log`` falls back to a streaming read of everything before the cut.

Frame: ``<B kind><I length><Q log_time_ns>`` then the payload. Kinds: tick (doubles
in ``TICK_LAYOUT`` order), event/link/status (JSON), metadata (JSON {name, data}),
attachment (JSON {name, media_type, text}).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

HEADER = struct.Struct("<BIQ")
KIND_TICK, KIND_EVENT, KIND_LINK, KIND_METADATA, KIND_ATTACHMENT = 1, 2, 3, 4, 5
CHUNK_SIZE = 128 * 1024  # ~0.4 s of ticks at 250 Hz: what a killed writer can lose
PENDING_LIMIT = 4 * 1024 * 1024  # bytes waiting for the pipe before frames are dropped
F_SETPIPE_SZ = 1031  # Linux fcntl: grow the pipe so the writer can fall ~8 s behind

# topic → [(field, width)]. One flat tuple of doubles per tick, in this order.
TICK_LAYOUT: list[tuple[str, list[tuple[str, int]]]] = [
    ("/timing", [("t_s", 1), ("tick", 1), ("lateness_s", 1), ("compute_s", 1), ("overruns", 1),
                 ("att_age_s", 1), ("pos_age_s", 1), ("state", 1),
                 ("dt_s", 1)]),  # the interval the controller integrated over
    ("/state", [("pos_m", 3), ("vel_m_s", 3), ("euler_rad", 3), ("euler_rate_rad_s", 3),
                # when the autopilot measured them, on the clock of /timing t_s
                ("pos_time_s", 1), ("att_time_s", 1)]),
    ("/reference", [("pos_m", 3), ("vel_m_s", 3), ("acc_m_s2", 3), ("yaw_rad", 1),
                    ("yaw_rate_rad_s", 1), ("yaw_acc_rad_s2", 1),
                    ("att_ref_rad", 3), ("att_rate_ref_rad_s", 3)]),
    ("/errors", [("pos_err_m", 3), ("vel_err_m_s", 3), ("att_err_rad", 3), ("sliding_rad_s", 3)]),
    ("/observer", [("dist_pos_m_s2", 3), ("dist_att_rad_s2", 3)]),
    ("/wrench", [("thrust_cmd_n", 1), ("torque_cmd_n_m", 3), ("thrust_n", 1), ("torque_n_m", 3)]),
    ("/motors", [("thrust_n", 4), ("pwm_cmd_us", 4), ("pwm_sent_us", 4), ("controlled", 1),
                 ("saturated", 1), ("motors_at_limit", 1), ("tilt_clamped", 1)]),
]  # fmt: skip
TICK_WIDTH = sum(w for _, fields in TICK_LAYOUT for _, w in fields)
TICK_STRUCT = struct.Struct(f"<{TICK_WIDTH}d")
JSON_TOPICS = {KIND_EVENT: "/events", KIND_LINK: "/link"}


# A value the tick did not have (a reference or an output on a tick no controller ran, a
# telemetry age before the first sample) is NaN in memory and null in the file: JSON has no
# NaN, and a viewer's JSON.parse rejects a message that holds one. ``read_log`` gives NaN
# back, so replay, summaries and CSV see what the daemon had.
NUMBER_OR_NULL: dict[str, Any] = {
    "type": ["number", "null"],
    "description": "null: not known on this tick",
}


def _schema(topic: str, fields: list[tuple[str, int]]) -> dict[str, Any]:
    props: dict[str, Any] = {}
    for name, width in fields:
        props[name] = (
            NUMBER_OR_NULL
            if width == 1
            else {
                "type": "array",
                "items": NUMBER_OR_NULL,
                "minItems": width,
                "maxItems": width,
            }
        )
    return {"title": f"quadctl{topic.replace('/', '.')}", "type": "object", "properties": props}


EVENT_SCHEMA: dict[str, Any] = {
    "title": "quadctl.events",
    "type": "object",
    "properties": {
        "kind": {"type": "string"},
        "from": {"type": "string"},
        "to": {"type": "string"},
        "reason": {"type": "string"},
        "t_s": {"type": "number"},
    },
}
LINK_SCHEMA: dict[str, Any] = {"title": "quadctl.link", "type": "object"}


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def strict_json(record: Any) -> bytes:
    """``record`` as strict JSON (RFC 8259): a NaN or an infinity becomes null."""
    try:
        return json.dumps(record, allow_nan=False).encode()
    except ValueError:  # the rare record with a non-finite number: only then walk it
        return json.dumps(_finite_or_none(record), allow_nan=False).encode()


def _none_to_nan(msg: dict[str, Any]) -> dict[str, Any]:
    """A tick topic's message as the daemon had it: null back to NaN."""
    for key, value in msg.items():
        if value is None:
            msg[key] = math.nan
        elif isinstance(value, list) and None in value:
            msg[key] = [math.nan if v is None else v for v in value]
    return msg


TICK_TOPICS = frozenset(topic for topic, _ in TICK_LAYOUT)


def _decode(topic: str, data: bytes) -> dict[str, Any]:
    msg: dict[str, Any] = json.loads(data)
    return _none_to_nan(msg) if topic in TICK_TOPICS else msg


def split_tick(values: tuple[float, ...] | list[float]) -> dict[str, dict[str, Any]]:
    """A flat tick → {topic: {field: number or list}}."""
    out: dict[str, dict[str, Any]] = {}
    i = 0
    for topic, fields in TICK_LAYOUT:
        msg: dict[str, Any] = {}
        for name, width in fields:
            msg[name] = values[i] if width == 1 else list(values[i : i + width])
            i += width
        out[topic] = msg
    return out


# ---- daemon side ------------------------------------------------------------------------


@dataclass
class RecorderStats:
    frames: int = 0
    dropped: int = 0
    errors: list[str] = field(default_factory=list)


class LogWriter:
    """The daemon's handle on the writer process. Every method returns at once."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.stats = RecorderStats()
        self._pending = bytearray()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "quadctl.recorder", "write", str(path)],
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

    def _frame(self, kind: int, payload: bytes, log_time_ns: int) -> None:
        if self.broken:
            self.stats.dropped += 1
            return
        frame = HEADER.pack(kind, len(payload), log_time_ns) + payload
        if len(self._pending) + len(frame) > PENDING_LIMIT:
            self.stats.dropped += 1
            return
        self._pending += frame
        self.stats.frames += 1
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

    def tick(self, values: list[float], log_time_ns: int) -> None:
        self._frame(KIND_TICK, TICK_STRUCT.pack(*values), log_time_ns)

    def json(self, kind: int, record: dict[str, Any], log_time_ns: int | None = None) -> None:
        self._frame(kind, strict_json(record), log_time_ns or time.time_ns())

    def event(self, record: dict[str, Any], log_time_ns: int | None = None) -> None:
        self.json(KIND_EVENT, record, log_time_ns)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.json(KIND_METADATA, {"name": name, "data": data})

    def attachment(self, name: str, media_type: str, text: str) -> None:
        self.json(KIND_ATTACHMENT, {"name": name, "media_type": media_type, "text": text})

    def close(self, timeout_s: float = 10.0) -> None:
        """Hand over what is pending, close the pipe and let the writer finish the file."""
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


# ---- writer process ---------------------------------------------------------------------


def _read_exact(stream: IO[bytes], n: int) -> bytes | None:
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
        writer.start(profile="", library="quadctl")
        channels: dict[str, int] = {}
        for topic, fields in TICK_LAYOUT:
            sid = writer.register_schema(
                name=_schema(topic, fields)["title"],
                encoding="jsonschema",
                data=json.dumps(_schema(topic, fields)).encode(),
            )
            channels[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        for kind, topic in JSON_TOPICS.items():
            schema = EVENT_SCHEMA if kind == KIND_EVENT else LINK_SCHEMA
            sid = writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            channels[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
    except OSError as exc:
        print(f"ERROR log cannot be written: {exc}", file=status, flush=True)
        while stdin.read(65536):
            pass
        return 1

    failed = False
    last_flush = time.monotonic()
    while True:
        header = _read_exact(stdin, HEADER.size)
        if header is None:
            break
        kind, length, log_time = HEADER.unpack(header)
        payload = _read_exact(stdin, length)
        if payload is None:
            break
        if failed:
            continue  # keep draining so the daemon never blocks
        try:
            if kind == KIND_TICK:
                for topic, msg in split_tick(TICK_STRUCT.unpack(payload)).items():
                    writer.add_message(
                        channels[topic],
                        log_time=log_time,
                        data=strict_json(msg),
                        publish_time=log_time,
                    )
            elif kind in JSON_TOPICS:
                writer.add_message(
                    channels[JSON_TOPICS[kind]],
                    log_time=log_time,
                    data=payload,
                    publish_time=log_time,
                )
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


# ---- reader -----------------------------------------------------------------------------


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


def read_log(path: str | Path) -> FlightLog:
    """Read a log; a file cut short (no footer) is read by streaming up to the cut."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = Path(path)
    try:
        with p.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            msgs: dict[str, list[tuple[int, dict[str, Any]]]] = {}
            for _, channel, message in reader.iter_messages(log_time_order=False):
                msgs.setdefault(channel.topic, []).append(
                    (message.log_time, _decode(channel.topic, message.data))
                )
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            att = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        return FlightLog(p, True, msgs, meta, att)
    except (McapError, struct.error, EOFError, ValueError, AssertionError):
        return _stream_read(p)


def _stream_read(p: Path) -> FlightLog:
    from mcap.records import Attachment, Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    msgs: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    meta: dict[str, dict[str, str]] = {}
    att: dict[str, bytes] = {}
    with p.open("rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    with contextlib.suppress(ValueError):
                        topic = channels[record.channel_id]
                        msgs.setdefault(topic, []).append(
                            (record.log_time, _decode(topic, record.data))
                        )
                elif isinstance(record, Metadata):
                    meta[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    att[record.name] = bytes(record.data)
        except (
            Exception
        ):  # the cut: a truncated record ends the stream (struct.error, McapError, …)
            pass
    return FlightLog(p, False, msgs, meta, att)


def rewrite_complete(log: FlightLog, out_path: str | Path) -> Path:
    """Write a log (e.g. one cut short) again as a complete, indexed MCAP file."""
    from mcap.writer import CompressionType, Writer

    out = Path(out_path)
    with out.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="quadctl-replay")
        ids: dict[str, int] = {}
        layouts = dict(TICK_LAYOUT)
        for topic in log.messages:
            schema = (
                _schema(topic, layouts[topic])
                if topic in layouts
                else (EVENT_SCHEMA if topic == "/events" else LINK_SCHEMA)
            )
            sid = w.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ids[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for topic, items in log.messages.items():
            for t, msg in items:
                w.add_message(ids[topic], log_time=t, data=strict_json(msg), publish_time=t)
        for name, data in log.metadata.items():
            w.add_metadata(name, data)
        for name, blob in log.attachments.items():
            w.add_attachment(
                create_time=0, log_time=0, name=name, media_type="text/plain", data=blob
            )
        w.finish()  # type: ignore[no-untyped-call]
    return out


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "write":
        sys.exit(writer_main(sys.argv[2]))
    print("usage: python -m quadctl.recorder write OUT.mcap", file=sys.stderr)
    sys.exit(2)
