"""quadctl's own MAVLink link against the simulated peer (real UDP), and against raw bytes."""

from __future__ import annotations

import asyncio
import itertools
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.autopilot.profiles import for_config
from quadctl.config import load_config
from quadctl.daemon.flight import State
from quadctl.daemon.output import OutputStage
from quadctl.mavlink.link import MavlinkLink
from quadctl.mavlink.signing import SigningKeyError, load_key
from quadctl.mavlink.transport import EndpointError, parse_endpoint
from quadctl.sim.ports import free_loopback_port
from tests.conftest import DEFAULT_CONFIG
from tests.simproc import sim_process

MAV = mavlink2


def _key_file(tmp_path: Path, name: str, key: bytes, mode: int = 0o600) -> Path:
    p = tmp_path / name
    p.write_bytes(key.hex().encode() + b"\n")
    p.chmod(mode)
    return p


async def _until(done: Callable[[], bool], what: str, timeout_s: float = 10.0) -> None:
    """Until ``done()`` holds (a busy machine reads late); ``what`` names it if it never does."""
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, f"not within {timeout_s:g} s: {what}"
        await asyncio.sleep(0.01)


async def _run_until(link: MavlinkLink, done: Callable[[MavlinkLink], bool], what: str) -> None:
    async with link:
        await _until(lambda: done(link), what)


def test_endpoint_strings() -> None:
    assert str(parse_endpoint("udpin:0.0.0.0:14550")) == "udpin:0.0.0.0:14550"
    assert parse_endpoint("udp:127.0.0.1:14550").kind == "udpin"  # pymavlink spelling
    assert parse_endpoint("tcp:10.0.0.2:5760").port == 5760
    s = parse_endpoint("/dev/ttyACM0,921600")
    assert (s.kind, s.device, s.baud) == ("serial", "/dev/ttyACM0", 921600)
    assert parse_endpoint("serial:/dev/ttyS1:57600").device == "/dev/ttyS1"
    for bad in (
        "udpin:14550",
        "http://x:1",
        "udpout:h:notaport",
        "/dev/ttyS0:12345",
        "tcp:h:70000",
    ):
        with pytest.raises(EndpointError):
            parse_endpoint(bad)


def test_streams_are_requested_tracked_and_timesync_measured() -> None:
    with sim_process("--ekf-settle", "0") as (port,):
        link = MavlinkLink(
            f"udpout:127.0.0.1:{port}",
            system_id=255,
            streams={"ATTITUDE": 200.0, "LOCAL_POSITION_NED": 100.0},
        )
        counts: dict[str, tuple[int, float]] = {}

        async def run() -> None:
            async with link:
                # the requests answered, the streams running at the asked rates
                await _until(lambda: link.streams["ATTITUDE"].rate_hz(time.monotonic()) >= 150
                             and link.streams["LOCAL_POSITION_NED"].rate_hz(time.monotonic()) >= 75,
                             "the streams at 200 and 100 Hz")  # fmt: skip
                counts.update({n: (s.count, time.monotonic()) for n, s in link.streams.items()})
                await asyncio.sleep(2.5)

        asyncio.run(run())
    health = link.health()
    att, pos = health["streams"]["ATTITUDE"], health["streams"]["LOCAL_POSITION_NED"]
    # The status rate counts the last second only: ±25 % (a stall of this shared 2-core
    # machine shows in it whole); the delivered rate itself is checked below.
    assert 150 <= att["rate_hz"] <= 250, att
    assert 75 <= pos["rate_hz"] <= 125, pos
    # The delivered rate over the run's last 2.5 s, to ±10 % (scheduling noise averages out).
    for name, wanted_hz in (("ATTITUDE", 200.0), ("LOCAL_POSITION_NED", 100.0)):
        count, t = counts[name]
        rate_hz = (link.streams[name].count - count) / (link.streams[name].last_s - t)
        assert abs(rate_hz - wanted_hz) < 0.1 * wanted_hz, (name, rate_hz)
    assert link.streams["ATTITUDE"].requests_sent >= 1
    assert link.target_system == 1
    assert link.rtt_s is not None and 0 < link.rtt_s < 0.05
    assert link.latest_attitude() is not None and link.latest_position() is not None
    assert health["counters"]["bad_crc"] == 0


def test_signing_with_shared_key_works_and_wrong_key_is_rejected(tmp_path: Path) -> None:
    key = os.urandom(32)
    sim_key = _key_file(tmp_path, "sim.key", key)
    with sim_process("--ekf-settle", "0", "--signing-key", str(sim_key)) as (port,):
        good = MavlinkLink(
            f"udpout:127.0.0.1:{port}", system_id=255, streams={"ATTITUDE": 50.0}, signing_key=key
        )
        # Our signed SET_MESSAGE_INTERVAL accepted: far more than the default 4 Hz arrives.
        asyncio.run(_run_until(good, lambda k: k.streams["ATTITUDE"].count >= 40, "40 ATTITUDE"))
        wrong = MavlinkLink(
            f"udpout:127.0.0.1:{port}",
            system_id=255,
            streams={"ATTITUDE": 50.0},
            signing_key=os.urandom(32),
        )
        asyncio.run(_run_until(wrong, lambda k: k.counters.bad_signature >= 2, "2 rejected"))
    assert good.autopilot_heartbeat is not None
    assert good.counters.bad_signature == 0
    # With the wrong key nothing gets through, and each rejected packet is counted.
    assert wrong.autopilot_heartbeat is None and wrong.attitude is None
    assert wrong.counters.bad_signature >= 2


def test_unsigned_packets_are_rejected_when_signing_is_required() -> None:
    with sim_process("--ekf-settle", "0") as (port,):
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", system_id=255, signing_key=os.urandom(32))
        asyncio.run(_run_until(link, lambda k: k.counters.unsigned_rejected >= 1, "a rejection"))
    assert link.autopilot_heartbeat is None
    assert link.counters.unsigned_rejected >= 1


def test_key_file_readable_by_others_is_refused(tmp_path: Path) -> None:
    p = _key_file(tmp_path, "open.key", os.urandom(32), mode=0o644)
    with pytest.raises(SigningKeyError, match=r"accessible by group or others \(mode 0644\)"):
        load_key(p)
    short = _key_file(tmp_path, "short.key", os.urandom(16))
    with pytest.raises(SigningKeyError, match="32 raw bytes or 64 hex digits"):
        load_key(short)
    assert load_key(_key_file(tmp_path, "ok.key", b"\x01" * 32)) == b"\x01" * 32


def test_bad_crc_unknown_and_wrong_target_packets_are_counted() -> None:
    port = free_loopback_port()

    async def scenario() -> MavlinkLink:
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", system_id=255, target_system=1)
        async with link:
            peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            good = MAV.MAVLink_attitude_message(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(peer)
            bad = bytearray(good)
            bad[-1] ^= 0xFF  # break the CRC
            nan = MAV.MAVLink_attitude_message(2, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0).pack(peer)
            other = MAV.MAVLink_command_long_message(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer)
            unknown = bytearray(MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(peer))
            unknown[7:10] = (60000).to_bytes(3, "little")  # a message id no dialect knows
            for data in (bytes(bad), nan, other, bytes(unknown), b"\x00garbage", good):
                sock.sendto(data, ("127.0.0.1", port))
            # the good one is sent last, and a socket's datagrams are read in order
            await _until(lambda: link.latest_attitude() is not None, "the good ATTITUDE")
            sock.close()
        return link

    link = asyncio.run(scenario())
    c = link.counters
    assert c.bad_crc == 1
    assert c.invalid_telemetry == 1
    assert c.wrong_target == 1
    assert (
        c.unknown + c.bad_crc + c.bad_data >= 2
    )  # the renumbered frame fails its CRC or is unknown
    assert c.bad_data >= 1  # the garbage prefix
    assert link.latest_attitude() is not None  # the one good message got through


def test_serial_transport_over_a_pty() -> None:
    master, slave = os.openpty()
    name = os.ttyname(slave)

    async def scenario() -> MavlinkLink:
        link = MavlinkLink(f"serial:{name}:115200", system_id=255)
        async with link:
            peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
            os.write(master, MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(peer))
            await _until(lambda: link.autopilot_heartbeat is not None, "the peer's heartbeat")
            out = os.read(master, 4096)  # our heartbeat (sent at start) arrives at the far end
        parsed = MAV.MAVLink(None).parse_buffer(out) or []
        assert any(
            m.get_type() == "HEARTBEAT" and m.type == MAV.MAV_TYPE_ONBOARD_CONTROLLER
            for m in parsed
        )
        return link

    try:
        link = asyncio.run(scenario())
    finally:
        os.close(master)
        os.close(slave)
    assert link.target_system == 1 and link.autopilot_heartbeat is not None


def test_tcp_client_transport_reconnects_to_a_tcp_peer() -> None:
    async def scenario() -> MavlinkLink:
        peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
        received = bytearray()
        connections = 0

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            nonlocal connections
            connections += 1
            writer.write(MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(peer))
            await writer.drain()
            received.extend(await reader.read(4096))
            writer.close()  # hang up: the link must reconnect

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = MavlinkLink(f"tcp:127.0.0.1:{port}", system_id=255)
        async with link:
            await _until(lambda: connections >= 2 and b"\xfd" in received, "a reconnection")
        server.close()
        assert connections >= 2
        parsed = MAV.MAVLink(None).parse_buffer(bytes(received)) or []
        assert any(m.get_type() == "HEARTBEAT" for m in parsed)
        return link

    link = asyncio.run(scenario())
    assert link.target_system == 1


async def _taken_in(link: MavlinkLink, messages: int, timeout_s: float = 5.0) -> None:
    """Until the link has parsed ``messages`` in all (a busy machine reads late)."""
    deadline = time.monotonic() + timeout_s
    while link.counters.received < messages:
        assert time.monotonic() < deadline, f"{link.counters.received} of {messages} taken in"
        await asyncio.sleep(0.001)


def test_samples_get_measurement_times_and_reordered_or_repeated_ones_no_new_time() -> None:
    """Real datagrams: each ATTITUDE gets a measurement time on our clock from its
    time_boot_ms (spaced as the stamps are); a duplicate keeps the first one's time (no
    new observer interval), an older stamp (reordered) is dropped and counted, and a
    stamp far older (the autopilot rebooted) is taken as the new latest."""
    port = free_loopback_port()

    async def scenario() -> tuple[MavlinkLink, list[float], list[int]]:
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", system_id=255, target_system=1)
        times, stamps = [], []
        async with link:
            peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

            def att(ms: int, roll: float = 0.0) -> bytes:
                return bytes(MAV.MAVLink_attitude_message(ms, roll, 0, 0, 0, 0, 0).pack(peer))

            for ms, roll in [
                (60_000, 0.0),
                (60_004, 0.1),
                (60_004, 0.1),
                (60_002, 0.2),
                (60_008, 0.3),
                (5, 0.4),
            ]:
                sock.sendto(att(ms, roll), ("127.0.0.1", port))
                await asyncio.sleep(0.004)  # the stamps' spacing, at least
                await _taken_in(link, len(times) + 1)
                assert link.attitude is not None
                times.append(link.attitude.measured_s)
                stamps.append(link.attitude.value.time_boot_ms)
            sock.close()
        return link, times, stamps

    link, times, stamps = asyncio.run(scenario())
    assert stamps == [60_000, 60_004, 60_004, 60_004, 60_008, 5]
    assert times[2] == times[1] and times[3] == times[1]  # the duplicate, then the dropped one
    # spaced by their stamps (4 ms) to within the stamps' 1 ms (the reads were ~4 ms apart)
    assert times[1] - times[0] == pytest.approx(0.004, abs=0.0012)
    assert times[4] - times[1] == pytest.approx(0.004, abs=0.0012)
    assert link.counters.reordered_telemetry == 1
    assert link.stamp_clocks["ATTITUDE"].restarts == 1  # the reboot


def test_an_autopilot_that_does_not_advance_its_stamps_is_timed_by_arrival() -> None:
    """time_boot_ms stuck at 0 with the attitude changing: each sample is new (not a
    duplicate, which would freeze the observers), timed by its arrival, and counted."""
    port = free_loopback_port()

    async def scenario() -> tuple[MavlinkLink, list[float]]:
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", system_id=255, target_system=1)
        times = []
        async with link:
            peer = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for k in range(5):
                msg = MAV.MAVLink_attitude_message(0, 0.01 * k, 0, 0, 0, 0, 0).pack(peer)
                sock.sendto(bytes(msg), ("127.0.0.1", port))
                await asyncio.sleep(0.01)  # arrivals at least 10 ms apart
                await _taken_in(link, k + 1)
                assert link.attitude is not None
                times.append(link.attitude.measured_s)
            sock.close()
        return link, times

    link, times = asyncio.run(scenario())
    assert all(b - a > 0.005 for a, b in itertools.pairwise(times))
    assert link.counters.unstamped_telemetry == 4


def test_a_datagram_read_late_carries_its_kernel_arrival_time() -> None:
    """The loop reads the socket at the tick, up to a period after a datagram came: the
    kernel's receive timestamp (SO_TIMESTAMPNS) says when it really did. Here it waits
    30 ms unread (the event loop blocked); its arrival is placed within 5 ms of the send."""
    from quadctl.mavlink.transport import UdpTransport, parse_endpoint

    port = free_loopback_port()
    seen: list[tuple[float | None, float]] = []

    async def scenario() -> None:
        transport = UdpTransport(parse_endpoint(f"udpin:127.0.0.1:{port}"))
        await transport.open(lambda data: seen.append((transport.arrival_s, time.monotonic())))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sent = time.monotonic()
            sock.sendto(b"x", ("127.0.0.1", port))
            time.sleep(0.03)  # the event loop cannot read meanwhile
            transport.poll()
        transport.close()
        assert len(seen) == 1
        arrival, read = seen[0]
        assert arrival is not None
        assert sent - 0.001 <= arrival <= sent + 0.005
        assert read - arrival >= 0.025

    asyncio.run(scenario())


def test_a_ticks_messages_leave_in_one_write() -> None:
    """The passthrough tick's pulse widths and attitude target go in one datagram: a daemon
    frozen between two writes would send the second seconds later, stale (seen in the
    real-firmware tier: a SET_ATTITUDE_TARGET 2.035 s after a SIGSTOP, its RC override
    before it)."""
    config = load_config(DEFAULT_CONFIG)
    assert config.daemon.link.profile == "ardupilot-passthrough"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(2.0)
        link = MavlinkLink(f"udpout:127.0.0.1:{peer.getsockname()[1]}", system_id=255,
                           target_system=1)  # fmt: skip

        async def tick() -> None:
            await link.transport.open(lambda data: None)
            OutputStage(link, for_config(config)).send(
                (1500.0,) * 4, State.HOLD, None, 0.0, autopilot_armed=True
            )
            link.transport.close()

        asyncio.run(tick())
        datagram = peer.recv(4096)
    frames = mavlink2.MAVLink(None).parse_buffer(datagram)
    assert [f.get_type() for f in frames] == ["RC_CHANNELS_OVERRIDE", "SET_ATTITUDE_TARGET"]
    assert link.counters.sent == 2
