"""A lean decoder for the two messages every tick reads: ATTITUDE and LOCAL_POSITION_NED.

pymavlink parses byte by byte in Python (its ``parse_char`` state machine) and then decodes
through generic tables: ~60 µs a message on this machine, two messages a tick, the largest
part of the daemon's link stage. These two are fixed-size frames of seven 4-byte fields, so a
whole unsigned MAVLink 2 frame of either is checked and unpacked here in one go: the same
checks (length, CRC with the message's CRC_EXTRA), the same zero-padding of a truncated
payload, the same message object with the same header, as ``MAVLink.decode`` makes.

Anything else goes to pymavlink, as before: another message, a MAVLink 1 frame, a signed
frame (its signature is pymavlink's to check), a bad CRC (pymavlink counts and classifies
it), a frame cut short, a link with signing on (``MavlinkLink`` never calls this then). The
CRC is pymavlink's own ``x25crc``, compiled where ``fastcrc`` is installed (a pymavlink
dependency with wheels for armhf and aarch64), pure Python where not: the same value.
tests/test_lean_decode.py holds every result to pymavlink's, for random and broken frames.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as MAV
from pymavlink.generator.mavcrc import x25crc

HEADER_LEN = 10  # MAVLink 2: magic, len, incompat, compat, seq, sysid, compid, msgid (3)
CRC_LEN = 2

# msgid → the pymavlink class; both have one unpacker of seven 4-byte fields, in wire order
# equal to the constructor's (no field is reordered by size).
_LEAN: dict[int, Any] = {
    cls.id: cls for cls in (MAV.MAVLink_attitude_message, MAV.MAVLink_local_position_ned_message)
}
_PAYLOAD_LEN = 28
assert all(
    cls.unpacker.size == _PAYLOAD_LEN and cls.fieldnames == cls.ordered_fieldnames
    for cls in _LEAN.values()
)
_UNPACK = struct.Struct("<Iffffff").unpack
_Header = MAV.MAVLink_header


def take_telemetry(data: bytes, start: int) -> tuple[Any, int] | None:
    """The frame at ``data[start:]`` decoded, if it is a whole unsigned MAVLink 2 ATTITUDE or
    LOCAL_POSITION_NED with a good CRC: (message, index after it); otherwise None and the
    bytes are pymavlink's."""
    if len(data) - start < HEADER_LEN + CRC_LEN or data[start] != 0xFD:
        return None
    mlen, incompat = data[start + 1], data[start + 2]
    end = start + HEADER_LEN + mlen + CRC_LEN
    if incompat != 0 or end > len(data) or mlen > _PAYLOAD_LEN:
        return None
    msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
    cls = _LEAN.get(msg_id)
    if cls is None:
        return None
    crc = x25crc(data[start + 1 : end - CRC_LEN])
    crc.accumulate(bytes((cls.crc_extra,)))
    got = data[end - 2] | data[end - 1] << 8
    if got != crc.crc:
        return None
    payload = data[start + HEADER_LEN : end - CRC_LEN]
    if mlen < _PAYLOAD_LEN:  # MAVLink 2 drops trailing zero bytes
        payload += bytes(_PAYLOAD_LEN - mlen)
    msg = cls(*_UNPACK(payload))
    msgbuf = bytearray(data[start:end])
    msg._signed = False
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:-CRC_LEN]  # as pymavlink's decode slices it
    msg._crc = got
    msg._header = _Header(
        msg_id, incompat, data[start + 3], mlen, data[start + 4], data[start + 5], data[start + 6]
    )
    return msg, end
