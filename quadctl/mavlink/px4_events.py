"""PX4's own words: the MAVLink EVENT messages (id 410) PX4 reports its checks with.

PX4 1.15 says why it refuses to arm in EVENT messages, not in STATUSTEXT: on PX4 SIH an arm
in OFFBOARD without a setpoint stream is answered by COMMAND_ACK TEMPORARILY_REJECTED, one
EVENT "Arming denied: Resolve system health failures first" and, at the mode change before
it, the failing checks ("No offboard signal", ...), and by no STATUSTEXT at all
(``tests/data/firmware/px4.json``). An EVENT carries a 32-bit id and packed arguments; the
text lives in the firmware's event metadata (``etc/extras/all_events.json.xz`` of a PX4
build, which QGroundControl fetches over MAVLink FTP). ``px4_events_1.15.json`` beside this
module is that metadata for PX4 1.15, cut to what formats a message
(``scripts/px4_events_table.py`` regenerates it from a build).

pymavlink 2.4 has no EVENT in any dialect, so it hands the frame over as ``UNKNOWN_410``
without checking its CRC; ``parse_frame`` checks it (the message's CRC_EXTRA is computed
from its definition, as mavgen does) before anything reads the bytes.
"""

from __future__ import annotations

import functools
import json
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.generator.mavcrc import x25crc

EVENT_MSG_ID = 410
TABLE = Path(__file__).with_name("px4_events_1.15.json")
# common.xml's EVENT in wire order (mavgen sorts the fields by type size, arrays by their
# element): the CRC_EXTRA is a hash of exactly this.
_WIRE_FIELDS = (
    ("uint32_t", "id", 0),
    ("uint32_t", "event_time_boot_ms", 0),
    ("uint16_t", "sequence", 0),
    ("uint8_t", "destination_component", 0),
    ("uint8_t", "destination_system", 0),
    ("uint8_t", "log_levels", 0),
    ("uint8_t", "arguments", 40),
)
_PAYLOAD = struct.Struct("<IIHBBB40s")
_V2_HEADER = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
_SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED
_ARG = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
        "int32_t": "i", "uint64_t": "Q", "int64_t": "q", "float": "f"}  # fmt: skip
_UNITS = {"m": " m", "m_v": " m", "m/s": " m/s"}
_FIELD = re.compile(r"\{(\d+)(?::\.(\d+))?([a-z_/]*)\}")
_LEVELS = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")


def _crc_extra() -> int:
    crc = x25crc()
    crc.accumulate_str("EVENT ")
    for ftype, name, length in _WIRE_FIELDS:
        crc.accumulate_str(ftype + " ")
        crc.accumulate_str(name + " ")
        if length:
            crc.accumulate([length])
    return int((crc.crc & 0xFF) ^ (crc.crc >> 8))


EVENT_CRC_EXTRA = _crc_extra()


@dataclass(frozen=True)
class Event:
    id: int
    time_boot_ms: int
    sequence: int
    log_levels: int
    arguments: bytes
    system_id: int = 1  # the sender's, from the frame (pymavlink gives 0 for a message it lacks)
    component_id: int = 1

    @property
    def level(self) -> str:
        """The level PX4 gives it for a ground station (the low nibble of log_levels)."""
        return _LEVELS[self.log_levels & 0x0F] if self.log_levels & 0x0F < 8 else "unknown"


@dataclass(frozen=True)
class EventMessage:
    """An EVENT as the link hands it to its subscribers, shaped like a pymavlink message."""

    event: Event

    def get_type(self) -> str:
        return "EVENT"

    def get_srcSystem(self) -> int:  # pymavlink's names
        return self.event.system_id

    def get_srcComponent(self) -> int:
        return self.event.component_id


def parse_frame(frame: bytes) -> Event | None:
    """A MAVLink 2 frame of message 410 (the whole frame, as pymavlink keeps an unknown
    message's bytes): the EVENT, or None when it is not one or its CRC is wrong."""
    if len(frame) < _V2_HEADER + 2 or frame[0] != 0xFD:
        return None
    length, incompat = frame[1], frame[2]
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    end = _V2_HEADER + length
    if msg_id != EVENT_MSG_ID or len(frame) < end + 2 + (13 if incompat & _SIGNED else 0):
        return None
    crc = x25crc(frame[1:end])
    crc.accumulate([EVENT_CRC_EXTRA])
    if crc.crc != struct.unpack_from("<H", frame, end)[0]:
        return None
    payload = frame[_V2_HEADER:end].ljust(_PAYLOAD.size, b"\0")  # MAVLink 2 trims zeros
    event_id, boot_ms, seq, _, _, levels, args = _PAYLOAD.unpack(payload)
    return Event(event_id, boot_ms, seq, levels, args, frame[5], frame[6])


def encode_frame(seq: int, event: Event) -> bytes:
    """The MAVLink 2 frame (unsigned) PX4 sends for ``event``: what a simulated PX4 sends."""
    payload = _PAYLOAD.pack(event.id, event.time_boot_ms, event.sequence, 0, 0,
                            event.log_levels, event.arguments).rstrip(b"\0") or b"\0"  # fmt: skip
    msg_id = EVENT_MSG_ID.to_bytes(3, "little")
    header = bytes([0xFD, len(payload), 0, 0, seq & 0xFF, event.system_id, event.component_id])
    header += msg_id
    crc = x25crc(header[1:] + payload)
    crc.accumulate([EVENT_CRC_EXTRA])
    return header + payload + struct.pack("<H", crc.crc)


@functools.cache
def table() -> dict[str, Any]:
    return dict(json.loads(TABLE.read_text()))


def _spec(event: Event) -> dict[str, Any] | None:
    """The metadata of ``event``'s id: name, message, argument types (None: not in the table)."""
    spec = table()["events"].get(str(event.id))
    return None if spec is None else dict(spec)


def event_id(name: str) -> int:
    """The 32-bit id of the PX4 event called ``name`` (component << 24 | sub id)."""
    return int(table()["by_name"][name])


# PX4's nav_state for a HEARTBEAT custom mode's (main, sub): a check's "modes" argument
# (navigation_mode_group_t) has bit nav_state set for each mode it concerns (the metadata:
# "we directly map group == mode"). commander/px4_custom_mode.h, vehicle_status.msg.
_NAV_STATE = {(1, 0): 0, (2, 0): 1, (3, 0): 2, (4, 4): 3, (4, 3): 4, (4, 5): 5, (5, 0): 10,
              (6, 0): 14, (7, 0): 15, (4, 2): 17, (4, 6): 18}  # fmt: skip
_MODE_GROUP = ("navigation_mode_group_t", "px4::navigation_mode_group_t")


def concerns(event: Event, custom_mode: int) -> bool:
    """Whether a per-mode check's event concerns the mode ``custom_mode`` (PX4 reports every
    mode's failing checks at each change: "No valid global position estimate" for Mission
    and Hold while OFFBOARD on motion capture needs none). Other events concern any mode."""
    spec = _spec(event)
    if spec is None or not spec.get("args") or spec["args"][0] not in _MODE_GROUP:
        return True
    nav = _NAV_STATE.get(((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF))
    if nav is None:
        return True
    (modes,) = struct.unpack_from("<I", event.arguments, 0)
    return bool(modes >> nav & 1)


def event_name(event: Event) -> str | None:
    spec = _spec(event)
    return None if spec is None else str(spec["name"])


def describe(event: Event) -> str:
    """The event as PX4's metadata words it, its arguments filled in; an id the metadata
    does not have is named by its number (the firmware is newer than the table)."""
    spec = _spec(event)
    if spec is None:
        return f"PX4 event {event.id >> 24}:{event.id & 0xFFFFFF}"
    values = _arguments(spec.get("args", []), event.arguments)

    def field(m: re.Match[str]) -> str:
        index, digits, unit = int(m.group(1)) - 1, m.group(2), m.group(3)
        if index >= len(values):
            return m.group(0)
        value = values[index]
        precise = digits is not None and isinstance(value, float)
        text = f"{value:.{int(digits)}f}" if precise else str(value)
        return text + _UNITS.get(unit, "")

    return str(_FIELD.sub(field, spec["message"])).replace("\\<", "<").replace("\\>", ">")


def _arguments(types: list[str], raw: bytes) -> list[Any]:
    values: list[Any] = []
    offset = 0
    enums = table()["enums"]
    for arg_type in types:
        enum = enums.get(arg_type.removeprefix("px4::"))
        code = _ARG[enum["type"] if enum else arg_type]
        size = struct.calcsize("<" + code)
        if offset + size > len(raw):
            break
        (value,) = struct.unpack_from("<" + code, raw, offset)
        offset += size
        values.append(_enum_text(enum, value) if enum else value)
    return values


def _enum_text(enum: dict[str, Any], value: int) -> str:
    entries: dict[str, str] = enum["entries"]
    if not enum.get("bitfield"):
        return entries.get(str(value), str(value))
    return ", ".join(name for bit, name in entries.items() if value & int(bit)) or "none"
