"""The flight log's format: the tick's record (declared once, ``TickRecord``), its
ROS 2 CDR encoding and schema, the flight states' names, the daemon's JSON records' schemas."""

from __future__ import annotations

import math
import struct
from typing import Annotated, Any, NamedTuple, get_type_hints

from quadctl.core.types import ControlOutput, Reference, VehicleState
from quadctl.core.vec import Vec3

# A frame on the pipe to the writer (or the live view): ``<B kind><I length><Q log_time_ns>``
# then the payload. Kinds: tick (the CDR message), event/link (JSON), metadata (JSON {name,
# data}), attachment (JSON {name, media_type, text}).
HEADER = struct.Struct("<BIQ")
KIND_TICK, KIND_EVENT, KIND_LINK, KIND_METADATA, KIND_ATTACHMENT = 1, 2, 3, 4, 5

# /timing ``state``: the daemon's flight state as its index in this list (the order of
# daemon.flight.State, which the daemon checks at import). Each log names them in its
# "quadctl" metadata ("states", comma-separated); a log of 0.8.0 without that has these,
# one of an earlier version has no "autopilot" and its 9 is "disarmed" (FlightLog.state_names).
STATE_NAMES = (
    "disconnected", "connected", "ready", "armed", "takeoff", "tracking", "hold", "landing",
    "failsafe", "autopilot", "disarmed",
)  # fmt: skip
STATE_NAMES_BEFORE_AUTOPILOT = tuple(n for n in STATE_NAMES if n != "autopilot")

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
