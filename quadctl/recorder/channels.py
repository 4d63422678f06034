"""The log's channels, by construction the same in the file and in the live view: one
table (``CHANNELS``), a ``Sink`` per destination, and Foxglove's well-known messages
(``/tf`` frames, ``/log`` lines) made from a tick and an event."""

from __future__ import annotations

import json
import math
from typing import Any, Protocol

from quadctl.core.frames import quat_from_euler
from quadctl.recorder.layout import (
    EVENT_SCHEMA,
    KIND_EVENT,
    KIND_LINK,
    KIND_TICK,
    LINK_SCHEMA,
    TICK_SCHEMA_NAME,
    TICK_STRUCT,
    TICK_TOPIC,
    split_tick,
    tick_schema_text,
)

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
