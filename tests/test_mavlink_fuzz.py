"""Hostile and broken MAVLink input into quadctl's link, fuzzed with hypothesis.

Nothing raises, bad data never becomes the link's telemetry, and each kind is counted.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.mavlink.link import MavlinkLink

MAV = mavlink2
FIELDS = ["roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"]


def _link() -> MavlinkLink:
    # Not started: no sockets. Bytes go straight into the parser, as from a datagram.
    return MavlinkLink("udpin:127.0.0.1:0", system_id=255, target_system=1)


def _peer() -> object:
    return MAV.MAVLink(None, srcSystem=1, srcComponent=1)


def _attitude(peer: object, values: dict[str, float]) -> bytes:
    msg = MAV.MAVLink_attitude_message(1, *(values.get(f, 0.0) for f in FIELDS))
    return bytes(msg.pack(peer))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=20))
def test_random_bytes_never_raise_and_never_become_telemetry(chunks: list[bytes]) -> None:
    link = _link()
    for chunk in chunks:
        before = sum(link.counters.as_dict().values())
        link._on_bytes(chunk)
        # Every non-empty datagram leaves a trace in some counter (bad data, bad CRC, an
        # unknown id or, for a frame that happens to check out, a received message).
        assert not chunk or sum(link.counters.as_dict().values()) > before, chunk.hex()
    # A random frame that passes its CRC (~1 in 65536 candidates) is still ~1 in 65536 to be
    # an ATTITUDE or LOCAL_POSITION_NED from system 1: never seen in this many examples.
    assert link.attitude is None and link.position is None


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=60), st.integers(min_value=0, max_value=200))
def test_truncated_and_corrupted_frames_are_counted(noise: bytes, cut: int) -> None:
    link = _link()
    good = _attitude(_peer(), {"roll": 0.1})
    broken = bytearray(good)
    broken[10 + cut % (len(good) - 12)] ^= 0x5A  # flip a payload byte: the CRC no longer matches
    link._on_bytes(bytes(broken))
    link._on_bytes(good[: cut % len(good)] + noise)  # a truncated frame, then garbage
    link._on_bytes(good)
    c = link.counters
    assert c.bad_crc + c.bad_data >= 1
    # The good frame may be swallowed by the parser's resync after garbage, but whatever
    # attitude it holds is the good one, never the corrupted one.
    if link.attitude is not None:
        assert link.attitude.value.euler_rad[0] == struct.unpack("<f", struct.pack("<f", 0.1))[0]


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(FIELDS),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38]),
)
def test_nan_inf_and_extreme_values_in_every_field_are_dropped(field: str, value: float) -> None:
    link = _link()
    link._on_bytes(_attitude(_peer(), {field: value}))
    assert link.attitude is None
    assert link.counters.invalid_telemetry == 1


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(["x", "y", "z", "vx", "vy", "vz"]),
    st.sampled_from([math.nan, math.inf, 1e9, -1e9]),
)
def test_bad_position_fields_are_dropped(field: str, value: float) -> None:
    link = _link()
    values = dict.fromkeys(["x", "y", "z", "vx", "vy", "vz"], 0.0)
    values[field] = value
    msg = MAV.MAVLink_local_position_ned_message(1, *values.values())
    link._on_bytes(bytes(msg.pack(_peer())))
    assert link.position is None and link.counters.invalid_telemetry == 1


# Ours (255, and 0 = broadcast) as often as another system's; our component (191) and
# broadcast as often as another component: each branch of the target check is reached.
SYSIDS = st.one_of(st.sampled_from([0, 255]), st.integers(min_value=1, max_value=254))
COMPIDS = st.one_of(st.sampled_from([0, 191]), st.integers(min_value=1, max_value=255))


@settings(max_examples=200, deadline=None)
@given(SYSIDS, COMPIDS)
def test_messages_for_other_systems_or_components_are_ignored(sysid: int, compid: int) -> None:
    link = _link()
    assert link.component_id == 191
    peer = _peer()
    cmd = MAV.MAVLink_command_ack_message(400, 0, 0, 0, sysid, compid)
    link._on_bytes(bytes(cmd.pack(peer)))
    wrong = sysid not in (0, 255) or compid not in (0, link.component_id)
    assert link.counters.wrong_target == (1 if wrong else 0)
    assert link.counters.received == 1


def test_telemetry_from_another_vehicle_is_not_ours_and_counted() -> None:
    """Built as the daemon builds it (the autopilot learned from its first heartbeat): a
    second vehicle on the same link (a shared radio, a swarm's router) is dropped and
    counted, the autopilot's own telemetry taken."""
    link = MavlinkLink("udpin:127.0.0.1:0", system_id=255)
    ours, other = _peer(), MAV.MAVLink(None, srcSystem=7, srcComponent=1)
    heartbeat = MAV.MAVLink_heartbeat_message(
        MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, MAV.MAV_STATE_STANDBY, 3
    )
    link._on_bytes(bytes(heartbeat.pack(ours)))
    assert link.target_system == 1
    link._on_bytes(bytes(heartbeat.pack(other)))  # its heartbeat does not take the link over
    link._on_bytes(_attitude(other, {"roll": 0.2}))
    position = MAV.MAVLink_local_position_ned_message(1, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
    link._on_bytes(bytes(position.pack(other)))
    assert link.target_system == 1 and link.attitude is None and link.position is None
    assert link.counters.other_vehicle == 3
    link._on_bytes(_attitude(ours, {"roll": 0.1}))
    assert link.attitude is not None and link.counters.other_vehicle == 3


def test_telemetry_before_the_autopilots_first_heartbeat_is_no_ones_and_dropped() -> None:
    """Before any autopilot heartbeat a sample's vehicle is not known: another vehicle's
    telemetry then (a shared radio) must not become the state the first ticks fly on."""
    link = MavlinkLink("udpin:127.0.0.1:0", system_id=255)
    ours, other = _peer(), MAV.MAVLink(None, srcSystem=7, srcComponent=1)
    link._on_bytes(_attitude(other, {"roll": 0.2}))
    position = MAV.MAVLink_local_position_ned_message(1, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
    link._on_bytes(bytes(position.pack(other)))
    assert link.attitude is None and link.position is None and link.counters.other_vehicle == 2
    heartbeat = MAV.MAVLink_heartbeat_message(
        MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, MAV.MAV_STATE_STANDBY, 3
    )
    link._on_bytes(bytes(heartbeat.pack(ours)))
    link._on_bytes(_attitude(ours, {"roll": 0.1}))
    assert link.attitude is not None and abs(link.attitude.value.euler_rad[0]) == pytest.approx(0.1)


def test_replayed_signed_packet_is_rejected_and_counted() -> None:
    import os

    from quadctl.mavlink.signing import enable_signing

    key = os.urandom(32)
    link = MavlinkLink("udpin:127.0.0.1:0", system_id=255, target_system=1, signing_key=key)
    peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    enable_signing(peer, key)
    frame = _attitude(peer, {"roll": 0.3})
    link._on_bytes(frame)
    assert link.attitude is not None and link.counters.bad_signature == 0
    link.attitude = None
    link._on_bytes(frame)  # the same bytes again: its timestamp does not advance
    assert link.attitude is None and link.counters.bad_signature == 1
    unsigned = _attitude(_peer(), {"roll": 0.4})
    link._on_bytes(unsigned)
    assert link.attitude is None and link.counters.unsigned_rejected == 1


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=30))
def test_a_datagram_ending_in_a_partial_frame_cannot_swallow_the_next(junk: bytes) -> None:
    """Found by the flood test: garbage ending in a frame start (0xFD, a length) made the
    parser wait for more bytes and eat the next datagram's ATTITUDE. Frames never span UDP
    datagrams, so leftovers are dropped (and counted)."""
    link = _link()
    link._on_bytes(junk + b"\xfd\xf0\x00")  # a v2 start claiming a 240-byte payload
    link._on_bytes(_attitude(_peer(), {"roll": 0.25}))
    assert link.attitude is not None
    assert link.counters.bad_data >= 1
