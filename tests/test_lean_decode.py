"""The lean telemetry decoder (quadctl/mavlink/lean.py) against pymavlink's: the same
messages from the same bytes, and the link the same with it as without it."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.mavlink.lean import take_telemetry
from quadctl.mavlink.link import MavlinkLink

MAV = mavlink2
F32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
# Zeros often: a MAVLink 2 payload drops its trailing zero bytes, which the decoder pads back.
VALUE = st.one_of(st.just(0.0), F32)


def pymavlink_decode(frame: bytes) -> object:
    parser = MAV.MAVLink(None)
    parser.robust_parsing = True
    msgs = parser.parse_buffer(frame)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


def same_message(a: object, b: object) -> None:
    """Field for field (NaN equal to NaN), header, buffer and CRC."""
    assert a.get_type() == b.get_type()  # type: ignore[attr-defined]
    for name in a.fieldnames:  # type: ignore[attr-defined]
        x, y = getattr(a, name), getattr(b, name)
        assert x == y or (math.isnan(x) and math.isnan(y)), name
        assert type(x) is type(y)
    for attr in ("_crc", "_msgbuf", "_payload", "_signed"):
        assert getattr(a, attr) == getattr(b, attr), attr
    assert vars(a._header) == vars(b._header)  # type: ignore[attr-defined]  # it has no __eq__


telemetry = st.builds(
    lambda kind, t, values: (
        MAV.MAVLink_attitude_message if kind else MAV.MAVLink_local_position_ned_message
    )(t, *values),
    st.booleans(),
    st.integers(min_value=0, max_value=2**32 - 1),
    st.lists(VALUE, min_size=6, max_size=6),
)


@settings(max_examples=400, deadline=None)
@given(telemetry, st.integers(0, 255), st.integers(1, 255), st.integers(0, 255))
def test_every_telemetry_frame_decodes_as_pymavlink_decodes_it(
    msg: object, seq: int, sysid: int, compid: int
) -> None:
    sender = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    sender.seq = seq
    frame = bytes(msg.pack(sender))  # type: ignore[attr-defined]
    taken = take_telemetry(b"\x00" + frame, 1)  # at an offset, as after another frame
    assert taken is not None
    lean, end = taken
    assert end == len(frame) + 1
    same_message(lean, pymavlink_decode(frame))
    assert lean.get_srcSystem() == sysid and lean.get_srcComponent() == compid  # type: ignore[attr-defined]


@settings(max_examples=400, deadline=None)
@given(telemetry, st.integers(0, 200), st.integers(1, 255))
def test_a_broken_frame_is_left_to_pymavlink(msg: object, where: int, flip: int) -> None:
    """A flipped byte anywhere, a cut, a MAVLink 1 frame, a signed one: not decoded here."""
    frame = bytearray(msg.pack(MAV.MAVLink(None, 1, 1)))  # type: ignore[attr-defined]
    broken = bytearray(frame)
    broken[where % len(frame)] ^= flip
    assert take_telemetry(bytes(broken), 0) is None or bytes(broken) == bytes(frame)
    assert take_telemetry(bytes(frame[: where % len(frame)]), 0) is None
    v1 = MAV.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    assert take_telemetry(bytes(msg.pack(v1, force_mavlink1=True)), 0) is None  # type: ignore[attr-defined]
    signed = MAV.MAVLink(None, 1, 1)
    signed.signing.secret_key = bytes(32)
    signed.signing.sign_outgoing = True
    assert take_telemetry(bytes(msg.pack(signed)), 0) is None  # type: ignore[attr-defined]
    heartbeat = MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(MAV.MAVLink(None, 1, 1))
    assert take_telemetry(bytes(heartbeat), 0) is None


def _frames() -> st.SearchStrategy[bytes]:
    """Datagrams of whole frames (telemetry from systems 1 and 2, heartbeats), broken
    frames and noise, in any order and packed any way."""
    peer = st.sampled_from([1, 2])
    good = st.builds(
        lambda m, s: bytes(m.pack(MAV.MAVLink(None, s, 1))),
        telemetry | st.just(MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)),
        peer,
    )
    cut = st.builds(lambda f, n: f[: max(1, n % len(f))], good, st.integers(0, 99))
    flipped = st.builds(
        lambda f, i: f[: i % len(f)] + bytes((f[i % len(f)] ^ 0x41,)) + f[i % len(f) + 1 :],
        good, st.integers(0, 99),
    )  # fmt: skip
    frame = st.one_of(good, good, good, cut, flipped, st.binary(max_size=20))
    return st.lists(frame, min_size=1, max_size=4).map(b"".join)


@settings(max_examples=300, deadline=None)
@given(st.lists(_frames(), min_size=1, max_size=12))
def test_the_link_is_the_same_with_the_lean_decoder_as_without(datagrams: list[bytes]) -> None:
    """Every counter, the telemetry it holds and what its subscribers saw, datagram by
    datagram, for any mix of good, broken and foreign input."""
    links = []
    for lean in (True, False):
        link = MavlinkLink("udpin:127.0.0.1:0", system_id=255, target_system=1)
        link.lean = lean
        seen: list[object] = []
        link.subscribe(seen.append)
        links.append((link, seen))
    (a, seen_a), (b, seen_b) = links
    for data in datagrams:
        a._on_bytes(data)
        b._on_bytes(data)
        assert a.counters.as_dict() == b.counters.as_dict()
        for got, want in ((a.attitude, b.attitude), (a.position, b.position)):
            assert (got is None) == (want is None)
            if got is not None and want is not None:
                assert got.value == want.value
        assert a.mav.buf_len() == b.mav.buf_len()
        assert a.mav.total_packets_received == b.mav.total_packets_received
    assert len(seen_a) == len(seen_b)
    for x, y in zip(seen_a, seen_b, strict=True):
        assert x.get_type() == y.get_type()  # type: ignore[attr-defined]
        if x.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):  # type: ignore[attr-defined]
            same_message(x, y)


def test_the_f32_fields_come_back_as_pymavlinks_python_floats() -> None:
    frame = bytes(MAV.MAVLink_attitude_message(7, 0.1, -0.2, 3.0, 0, 0, 0).pack(MAV.MAVLink(None)))
    taken = take_telemetry(frame, 0)
    assert taken is not None
    assert taken[0].roll == struct.unpack("<f", struct.pack("<f", 0.1))[0]  # type: ignore[attr-defined]
