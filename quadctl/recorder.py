"""The MCAP flight log: a writer process fed by a pipe, and a reader that survives crashes.

What a log holds (every message decodes with the stock decoders of its encoding):

* ``/tick``: one message a control tick, ROS 2 CDR (schema ``quadctl/msg/Tick``, ros2msg),
  nested per part: ``timing``, ``state``, ``reference``, ``errors``, ``observer``,
  ``wrench``, ``motors`` (``TICK_LAYOUT``). ``read_log`` splits it back into those topics.
* ``/tf``: ``foxglove.FrameTransform`` (JSON) world → base_link and world → reference at
  50 Hz, for Foxglove's 3D panel; ``/log``: every event as ``foxglove.Log``, for its Log
  panel; ``/events`` and ``/link``: the daemon's own JSON records.

Why a separate process: closing a zstd chunk (11–22 ms) must never delay a control tick,
and in a thread it would still hold the GIL. The daemon packs each tick with one
``struct.pack`` into its CDR message and hands it over a non-blocking pipe in batches;
the writer adds it to the file as it is. A full pipe drops whole frames (counted), never
blocks. When the daemon dies, even by SIGKILL, the writer sees end-of-file and finishes
the file with its index; if the writer itself is killed, chunks of ~0.4 s bound the
loss, and ``read_log`` falls back to a streaming read of everything before the cut.
Logs of earlier versions (one JSON channel per part) read as before.

Frame: ``<B kind><I length><Q log_time_ns>`` then the payload. Kinds: tick (the CDR
message), event/link (JSON), metadata (JSON {name, data}), attachment (JSON {name,
media_type, text}).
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
from typing import IO, Annotated, Any, NamedTuple, Protocol, get_type_hints

from quadctl.core.frames import quat_from_euler
from quadctl.core.types import ControlOutput, Reference, VehicleState
from quadctl.core.vec import Vec3

HEADER = struct.Struct("<BIQ")
KIND_TICK, KIND_EVENT, KIND_LINK, KIND_METADATA, KIND_ATTACHMENT = 1, 2, 3, 4, 5
CHUNK_SIZE = 128 * 1024  # ~0.4 s of ticks at 250 Hz: what a killed writer can lose
PENDING_LIMIT = 4 * 1024 * 1024  # bytes waiting for the pipe before frames are dropped
# Ticks are handed to the writer in batches of this many bytes (~8 ticks: 32 ms at 250 Hz,
# what a SIGKILLed daemon can lose at most); events and the rest go at once.
HANDOFF_BYTES = 4096
F_SETPIPE_SZ = 1031  # Linux fcntl: grow the pipe so the writer can fall ~8 s behind

# /timing ``state``: the daemon's flight state as its index in this list (the order of
# daemon.flight.State, which the daemon checks at import). Each log names them in its
# "quadctl" metadata ("states", comma-separated); a log of 0.8.0 without that has these,
# one of an earlier version has no "autopilot" and its 9 is "disarmed" (FlightLog.state_names).
STATE_NAMES = (
    "disconnected", "connected", "ready", "armed", "takeoff", "tracking", "hold", "landing",
    "failsafe", "autopilot", "disarmed",
)  # fmt: skip
_STATE_NAMES_BEFORE_AUTOPILOT = tuple(n for n in STATE_NAMES if n != "autopilot")

# The tick's record, declared once: a group per topic, each field annotated with its wire
# type and width; ``TICK_LAYOUT`` (topic → [(field, width, type)]), the CDR schema and the
# packing all follow from these classes. The controller's inputs and its commands are
# float64, so that ``replay --rerun`` reproduces them bit for bit; diagnostics are float32
# (7 significant digits, half the bytes).
F8, F4, U8, U1, BOOL = "float64", "float32", "uint64", "uint8", "bool"
NAN3 = (math.nan,) * 3
NAN4 = (math.nan,) * 4


class TimingRecord(NamedTuple):
    t_s: Annotated[float, F8, 1]  # since the daemon started
    # since the daemon started: a uint32 wraps in 50 days at 1 kHz
    tick: Annotated[int, U8, 1]
    lateness_s: Annotated[float, F4, 1]
    # the previous tick's, whole (this one is still running)
    compute_s: Annotated[float, F4, 1]
    overruns: Annotated[int, U8, 1]
    att_age_s: Annotated[float, F4, 1]  # the telemetry's ages as the failsafe judged them
    pos_age_s: Annotated[float, F4, 1]
    state: Annotated[int, U1, 1]  # the flight state's index in STATE_NAMES
    dt_s: Annotated[float, F8, 1]  # the interval the controller integrated over


class StateRecord(NamedTuple):
    pos_m: Annotated[Vec3, F8, 3]
    vel_m_s: Annotated[Vec3, F8, 3]
    euler_rad: Annotated[Vec3, F8, 3]
    euler_rate_rad_s: Annotated[Vec3, F8, 3]
    # when the autopilot measured them, on the clock of /timing t_s
    pos_time_s: Annotated[float, F8, 1]
    att_time_s: Annotated[float, F8, 1]

    @staticmethod
    def of(state: VehicleState | None, pos_time_s: float, att_time_s: float) -> StateRecord:
        if state is None:
            return StateRecord(NAN3, NAN3, NAN3, NAN3, pos_time_s, att_time_s)
        return StateRecord(state.pos_m, state.vel_m_s, state.euler_rad, state.euler_rate_rad_s,
                           pos_time_s, att_time_s)  # fmt: skip


class ReferenceRecord(NamedTuple):
    pos_m: Annotated[Vec3, F8, 3]
    vel_m_s: Annotated[Vec3, F8, 3]
    acc_m_s2: Annotated[Vec3, F8, 3]
    yaw_rad: Annotated[float, F8, 1]
    yaw_rate_rad_s: Annotated[float, F8, 1]
    yaw_acc_rad_s2: Annotated[float, F8, 1]
    att_ref_rad: Annotated[Vec3, F4, 3]
    att_rate_ref_rad_s: Annotated[Vec3, F4, 3]

    @staticmethod
    def of(ref: Reference | None, out: ControlOutput | None) -> ReferenceRecord:
        nan = math.nan
        att, rate = (out.att_ref_rad, out.att_rate_ref_rad_s) if out else (NAN3, NAN3)
        if ref is None:
            return ReferenceRecord(NAN3, NAN3, NAN3, nan, nan, nan, att, rate)
        return ReferenceRecord(ref.pos_m, ref.vel_m_s, ref.acc_m_s2, ref.yaw_rad,
                               ref.yaw_rate_rad_s, ref.yaw_acc_rad_s2, att, rate)  # fmt: skip


class ErrorsRecord(NamedTuple):
    pos_err_m: Annotated[Vec3, F4, 3]
    vel_err_m_s: Annotated[Vec3, F4, 3]
    att_err_rad: Annotated[Vec3, F4, 3]
    sliding_rad_s: Annotated[Vec3, F4, 3]

    @staticmethod
    def of(out: ControlOutput | None) -> ErrorsRecord:
        if out is None:
            return ErrorsRecord(NAN3, NAN3, NAN3, NAN3)
        return ErrorsRecord(out.pos_err_m, out.vel_err_m_s, out.att_err_rad, out.sliding_rad_s)


class ObserverRecord(NamedTuple):
    dist_pos_m_s2: Annotated[Vec3, F4, 3]
    dist_att_rad_s2: Annotated[Vec3, F4, 3]

    @staticmethod
    def of(out: ControlOutput | None) -> ObserverRecord:
        if out is None:
            return ObserverRecord(NAN3, NAN3)
        return ObserverRecord(out.dist_pos_m_s2, out.dist_att_rad_s2)


class WrenchRecord(NamedTuple):
    thrust_cmd_n: Annotated[float, F4, 1]
    torque_cmd_n_m: Annotated[Vec3, F4, 3]
    thrust_n: Annotated[float, F4, 1]
    torque_n_m: Annotated[Vec3, F4, 3]

    @staticmethod
    def of(out: ControlOutput | None) -> WrenchRecord:
        if out is None:
            return WrenchRecord(math.nan, NAN3, math.nan, NAN3)
        return WrenchRecord(out.thrust_cmd_n, out.torque_cmd_n_m, out.thrust_n, out.torque_n_m)


class MotorsRecord(NamedTuple):
    thrust_n: Annotated[tuple[float, ...], F4, 4]
    pwm_cmd_us: Annotated[tuple[float, ...], F8, 4]  # what the flight commanded
    pwm_sent_us: Annotated[tuple[float, ...], F4, 4]  # what the gate let through
    controlled: Annotated[bool, BOOL, 1]
    saturated: Annotated[bool, BOOL, 1]
    motors_at_limit: Annotated[int, U1, 1]
    tilt_clamped: Annotated[bool, BOOL, 1]

    @staticmethod
    def of(out: ControlOutput | None, pwm_cmd_us: tuple[float, ...],
           pwm_sent_us: tuple[float, ...]) -> MotorsRecord:  # fmt: skip
        if out is None:
            return MotorsRecord(NAN4, pwm_cmd_us, pwm_sent_us, False, False, 0, False)
        sat = out.saturation
        return MotorsRecord(out.motor_thrust_n, pwm_cmd_us, pwm_sent_us, True, sat.any,
                            sat.motors_at_limit, out.tilt_clamped)  # fmt: skip


class TickRecord(NamedTuple):
    """One tick, whole: what the log and the live view each take (``pack``)."""

    timing: TimingRecord
    state: StateRecord
    reference: ReferenceRecord
    errors: ErrorsRecord
    observer: ObserverRecord
    wrench: WrenchRecord
    motors: MotorsRecord

    def pack(self) -> bytes:
        """The record as its /tick CDR message, in the declaration's order."""
        return encode_tick(_flatten(self))


# topic → its group: the record's fields, in order (/timing is TickRecord.timing)
TICK_GROUPS: tuple[tuple[str, type], ...] = tuple(
    ("/" + name, group) for name, group in get_type_hints(TickRecord).items()
)


def _group_layout(group: type) -> list[tuple[str, int, str]]:
    """A record group's fields as (name, width, wire type), from its annotations."""
    hints = get_type_hints(group, include_extras=True)
    return [(name, hints[name].__metadata__[1], hints[name].__metadata__[0])
            for name in group._fields]  # type: ignore[attr-defined]  # fmt: skip


TICK_LAYOUT: list[tuple[str, list[tuple[str, int, str]]]] = [
    (topic, _group_layout(group)) for topic, group in TICK_GROUPS
]


def _flattener(layout: list[tuple[str, list[tuple[str, int, str]]]]) -> Any:
    """``record → the flat tuple of its values`` for records of ``layout``, written out from
    the declaration once, as ``dataclasses`` writes its ``__init__``: each field by its
    place, vectors spliced in. It runs in the tick: a loop over the fields took three times
    as long (~9 µs a tick on the 2-core VM, this ~4 µs with the struct's pack)."""
    items = [
        f"*r[{g}][{k}]" if width > 1 else f"r[{g}][{k}]"
        for g, (_, fields) in enumerate(layout)
        for k, (_, width, _) in enumerate(fields)
    ]
    return eval(compile(f"lambda r: ({', '.join(items)},)", "<tick layout>", "eval"))


_flatten = _flattener(TICK_LAYOUT)
TICK_TOPICS = frozenset(topic for topic, _ in TICK_LAYOUT)

# ---- the tick as ROS 2 CDR: one message a tick on /tick --------------------------------
# A stock encoding every MCAP tool decodes (Foxglove, mcap-ros2-support, ros2 bag): little-
# endian CDR, a 4-byte encapsulation header, each primitive aligned to its size. Packing it
# is one ``struct.pack``; the writer stores it as it comes.
TICK_TOPIC = "/tick"
TICK_SCHEMA_NAME = "quadctl/msg/Tick"
CDR_HEADER = b"\x00\x01\x00\x00"  # CDR_LE, no options
_PRIMITIVES = {F8: "d", F4: "f", U8: "Q", U1: "B", BOOL: "?"}
_F4_MAX = 3.4028234663852886e38
ROS2_SEPARATOR = "=" * 80


def _type_name(topic: str) -> str:
    return topic.strip("/").capitalize()


def _layout_struct(layout: list[tuple[str, list[tuple[str, int, str]]]]) -> struct.Struct:
    """The CDR body of a tick: each field aligned to its primitive's size, from the body's start."""
    fmt, offset = "<", 0
    for _, fields in layout:
        for _, width, kind in fields:
            code = _PRIMITIVES[kind]
            size = struct.calcsize(code)
            pad = -offset % size
            fmt += "x" * pad + f"{width}{code}"
            offset += pad + width * size
    return struct.Struct(fmt)


def tick_schema_text(layout: list[tuple[str, list[tuple[str, int, str]]]] = TICK_LAYOUT) -> str:
    """The ros2msg definition of /tick, its nested types after MSG: separators."""
    lines = [
        "# quadctl: one control tick. Frames: world ENU (x east, y north, z up), body FLU;",
        "# ZYX Euler angles; times in s on the flight clock. NaN: not known on this tick.",
    ]
    # Nested types by their full name (package/Type), as ros2 bag writes them: every
    # ros2msg parser resolves those, not all resolve a bare name within the package.
    lines += [f"quadctl/{_type_name(t)} {t.strip('/')}" for t, _ in layout]
    for topic, fields in layout:
        lines += [ROS2_SEPARATOR, f"MSG: quadctl/{_type_name(topic)}"]
        lines += [f"{kind}{f'[{w}]' if w > 1 else ''} {name}" for name, w, kind in fields]
    return "\n".join(lines) + "\n"


TICK_STRUCT = _layout_struct(TICK_LAYOUT)
_KINDS = [kind for _, fields in TICK_LAYOUT for _, w, kind in fields for _ in range(w)]
_F4_INDEX = [i for i, kind in enumerate(_KINDS) if kind == F4]


def encode_tick(values: list[Any] | tuple[Any, ...]) -> bytes:
    """A flat tick (``TICK_LAYOUT`` order) as a CDR message."""
    try:
        return CDR_HEADER + TICK_STRUCT.pack(*values)
    except OverflowError:  # a float32 field beyond its range (a diverging estimate): ±inf
        v = list(values)
        for i in _F4_INDEX:
            if isinstance(v[i], float) and math.isfinite(v[i]) and abs(v[i]) > _F4_MAX:
                v[i] = math.copysign(math.inf, v[i])
        return CDR_HEADER + TICK_STRUCT.pack(*v)


def parse_tick_schema(text: str) -> list[tuple[str, list[tuple[str, int, str]]]]:
    """The layout back from a /tick schema (as ``tick_schema_text`` writes it), so a log
    decodes by its own schema, whatever the layout of the version reading it."""
    blocks = text.split(ROS2_SEPARATOR)
    top = [ln.split() for ln in blocks[0].splitlines() if ln.strip() and not ln.startswith("#")]
    nested: dict[str, list[tuple[str, int, str]]] = {}
    for block in blocks[1:]:
        body = [ln.strip() for ln in block.strip().splitlines()]
        name = body[0].removeprefix("MSG: ").rsplit("/", 1)[-1]
        fields = []
        for line in body[1:]:
            if not line or line.startswith("#"):
                continue
            kind, field_name = line.split()[:2]
            width = 1
            if kind.endswith("]"):
                kind, _, n = kind[:-1].partition("[")
                width = int(n)
            if kind not in _PRIMITIVES:
                raise ValueError(f"/tick schema: field {field_name!r} has type {kind!r}")
            fields.append((field_name, width, kind))
        nested[name] = fields
    return [(f"/{field}", nested[kind.rsplit("/", 1)[-1]]) for kind, field in top]


class TickDecoder:
    """CDR /tick messages → {topic: {field: value}}, by the layout of the file's schema."""

    def __init__(self, schema_text: str) -> None:
        self.layout = parse_tick_schema(schema_text)
        self.struct = _layout_struct(self.layout)

    def __call__(self, data: bytes) -> dict[str, dict[str, Any]]:
        if data[:2] != CDR_HEADER[:2]:
            raise ValueError(f"/tick: not little-endian CDR (header {bytes(data[:4]).hex()})")
        return split_tick(self.struct.unpack_from(data, 4), self.layout)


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


# ---- Foxglove's well-known schemas (JSON): the 3D panel's frames, the Log panel's lines ---
TF_TOPIC, FOXGLOVE_LOG_TOPIC = "/tf", "/log"
TF_EVERY_NS = 20_000_000  # frames at 50 Hz: the 3D view needs no more, and /tick has all
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
}  # fmt: skip
_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
FRAME_TRANSFORM_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _XYZ,
        "rotation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}},
    },
}
FOXGLOVE_LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
LOG_INFO, LOG_WARNING, LOG_ERROR = 2, 3, 4
WORLD_FRAME, BODY_FRAME, REFERENCE_FRAME = "world", "base_link", "reference"


def _stamp(log_time_ns: int) -> dict[str, int]:
    return {"sec": log_time_ns // 1_000_000_000, "nsec": log_time_ns % 1_000_000_000}


def frame_transforms(tick: dict[str, dict[str, Any]], log_time_ns: int) -> list[dict[str, Any]]:
    """world → base_link (the vehicle) and world → reference, where the tick knows them."""
    out = []
    st, ref = tick["/state"], tick["/reference"]
    for child, pos, euler in (
        (BODY_FRAME, st["pos_m"], st["euler_rad"]),
        (REFERENCE_FRAME, ref["pos_m"], [0.0, 0.0, ref["yaw_rad"]]),
    ):
        if not all(math.isfinite(v) for v in (*pos, *euler)):
            continue
        w, x, y, z = quat_from_euler((euler[0], euler[1], euler[2]))
        out.append({
            "timestamp": _stamp(log_time_ns), "parent_frame_id": WORLD_FRAME,
            "child_frame_id": child, "translation": {"x": pos[0], "y": pos[1], "z": pos[2]},
            "rotation": {"x": x, "y": y, "z": z, "w": w},
        })  # fmt: skip
    return out


def foxglove_log(event: dict[str, Any], log_time_ns: int) -> dict[str, Any]:
    """An event as a line of Foxglove's Log panel: its kind, then its fields."""
    kind = str(event.get("kind", "event"))
    rest = {k: v for k, v in event.items() if k not in ("kind", "t_s")}
    text = " ".join(f"{k}={v}" for k, v in rest.items())
    error = bool(rest.get("error")) or str(rest.get("message", "")).startswith("ERROR")
    # A failsafe, and motors that chatter (daemon.motors), are what a pilot must see.
    warning = kind == "failsafe" or (kind == "motors" and rest.get("chattering") is True)
    level = LOG_ERROR if error else LOG_WARNING if warning else LOG_INFO
    return {"timestamp": _stamp(log_time_ns), "level": level, "message": f"{kind}: {text}",
            "name": "quadctl", "file": "", "line": 0}  # fmt: skip


class Sink(Protocol):
    """Where a flight's channels go: an MCAP file (``McapSink``) or the live view's server
    (quadctl.live). Both get the same channels, schemas and messages (``LogChannels``)."""

    def channel(self, topic: str, encoding: str, schema: tuple[str, str, bytes]) -> Any:
        """A channel; ``schema`` = (name, schema encoding, schema data)."""

    def add(self, channel: Any, data: bytes, log_time_ns: int) -> None: ...


# topic → (message encoding, (schema name, schema encoding, schema data)): the log's
# channels, in the log and in the live view alike
CHANNELS: dict[str, tuple[str, tuple[str, str, bytes]]] = {
    TICK_TOPIC: ("cdr", (TICK_SCHEMA_NAME, "ros2msg", tick_schema_text().encode())),
    **{
        topic: ("json", (schema["title"], "jsonschema", json.dumps(schema).encode()))
        for topic, schema in (
            ("/events", EVENT_SCHEMA),
            ("/link", LINK_SCHEMA),
            (TF_TOPIC, FRAME_TRANSFORM_SCHEMA),
            (FOXGLOVE_LOG_TOPIC, FOXGLOVE_LOG_SCHEMA),
        )
    },
}


class McapSink:
    """An ``mcap`` Writer as a Sink (one schema record per schema)."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer

    def channel(self, topic: str, encoding: str, schema: tuple[str, str, bytes]) -> Any:
        name, schema_encoding, data = schema
        sid = self.writer.register_schema(name=name, encoding=schema_encoding, data=data)
        return self.writer.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)

    def add(self, channel: Any, data: bytes, log_time_ns: int) -> None:
        self.writer.add_message(channel, log_time=log_time_ns, data=data, publish_time=log_time_ns)


class LogChannels:
    """A flight's channels on a Sink, and what goes on each: a tick on /tick and, at 50 Hz,
    its frames on /tf; an event on /events and as a line of /log; the link's health."""

    def __init__(self, sink: Sink) -> None:
        self.sink = sink
        self.ids = {
            topic: sink.channel(topic, enc, schema) for topic, (enc, schema) in CHANNELS.items()
        }
        self._next_tf_ns = 0

    def _add(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self.sink.add(self.ids[topic], data, log_time_ns)

    def tick(self, cdr: bytes, log_time_ns: int) -> None:
        self._add(TICK_TOPIC, cdr, log_time_ns)
        if log_time_ns >= self._next_tf_ns:  # on a 20 ms schedule (ticks come jittered)
            self._next_tf_ns = max(self._next_tf_ns + TF_EVERY_NS, log_time_ns - TF_EVERY_NS)
            tick = split_tick(TICK_STRUCT.unpack_from(cdr, 4))
            for tf in frame_transforms(tick, log_time_ns):
                self._add(TF_TOPIC, strict_json(tf), log_time_ns)

    def event(self, record: dict[str, Any], log_time_ns: int) -> None:
        self._add("/events", strict_json(record), log_time_ns)
        self._add(FOXGLOVE_LOG_TOPIC, strict_json(foxglove_log(record, log_time_ns)), log_time_ns)

    def link(self, data: bytes, log_time_ns: int) -> None:
        self._add("/link", data, log_time_ns)

    def frame(self, kind: int, payload: bytes, log_time_ns: int) -> bool:
        """A frame from the daemon's pipe onto its channels; False: not a channel's kind
        (metadata and attachments, which only a file has)."""
        if kind == KIND_TICK:
            self.tick(payload, log_time_ns)
        elif kind == KIND_EVENT:
            self.event(json.loads(payload), log_time_ns)
        elif kind == KIND_LINK:
            self.link(payload, log_time_ns)
        else:
            return False
        return True


# A value the tick did not have (a reference or an output on a tick no controller ran, a
# telemetry age before the first sample) is NaN, in memory and in the CDR tick. JSON has no
# NaN, and a viewer's JSON.parse rejects a message that holds one: in the JSON topics (and
# the per-topic ticks of logs before 0.6) it is null, and ``read_log`` gives NaN back.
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


def _decode(topic: str, data: bytes) -> dict[str, Any]:
    msg: dict[str, Any] = json.loads(data)
    return _none_to_nan(msg) if topic in TICK_TOPICS else msg


def split_tick(
    values: tuple[Any, ...] | list[Any],
    layout: list[tuple[str, list[tuple[str, int, str]]]] = TICK_LAYOUT,
) -> dict[str, dict[str, Any]]:
    """A flat tick → {topic: {field: number or list}}."""
    out: dict[str, dict[str, Any]] = {}
    i = 0
    for topic, fields in layout:
        msg: dict[str, Any] = {}
        for name, width, _ in fields:
            msg[name] = values[i] if width == 1 else list(values[i : i + width])
            i += width
        out[topic] = msg
    return out


def join_tick(topics: dict[str, dict[str, Any]]) -> list[Any]:
    """``split_tick``'s inverse, for the current layout (a field a message lacks is NaN)."""
    values: list[Any] = []
    for topic, fields in TICK_LAYOUT:
        msg = topics.get(topic, {})
        for name, width, kind in fields:
            missing = math.nan if kind in (F8, F4) else 0
            v = msg.get(name, [missing] * width if width > 1 else missing)
            values += v if width > 1 else [v]
    return [
        (int(v) if math.isfinite(v) else 0) if kind in (U8, U1) else v
        for v, kind in zip(values, _KINDS, strict=True)
    ]


# ---- daemon side ------------------------------------------------------------------------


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


# ---- writer process ---------------------------------------------------------------------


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


# ---- reader -----------------------------------------------------------------------------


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
        return STATE_NAMES if major_minor >= (0, 8) else _STATE_NAMES_BEFORE_AUTOPILOT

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


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "write":
        sys.exit(writer_main(sys.argv[2]))
    print("usage: python -m quadctl.recorder write OUT.mcap", file=sys.stderr)
    sys.exit(2)
