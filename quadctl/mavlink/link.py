"""The MAVLink link: one transport, pymavlink's MAVLink 2 parser, and link housekeeping.

Housekeeping runs in background tasks and never blocks the caller: a 1 Hz heartbeat
(as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID by default), stream requests by
MAV_CMD_SET_MESSAGE_INTERVAL repeated while a stream runs below 80 % of its rate,
TIMESYNC answers and round-trip measurement, per-stream rate and age tracking, and
counters for every kind of packet we drop.

Received messages are parsed as they arrive (in the datagram/reader callback) and handed
to subscribers; the newest ATTITUDE and LOCAL_POSITION_NED are kept decoded in the
core's frame, so the control loop reads them without parsing anything.

Size: one transport's parse, stamps, streams, commands and heartbeats share the link's
state (what arrived, when, from whom).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.mavlink import px4_events
from quadctl.mavlink.clock import StampClock
from quadctl.mavlink.codec import (
    Attitude,
    Position,
    TelemetryError,
    decode_attitude,
    decode_position,
)
from quadctl.mavlink.lean import take_telemetry
from quadctl.mavlink.signing import advance_timestamp, enable_signing
from quadctl.mavlink.transport import Endpoint, Transport, make_transport, parse_endpoint

log = logging.getLogger(__name__)

MAV = mavlink2
MAVLINK2_MAGIC = 0xFD  # a MAVLink 2 frame's first byte (MAVLink 1: 0xFE)
Message = Any  # pymavlink's generated message classes are untyped

RATE_WINDOW_S = 1.0  # stream rate = messages in the last second
REREQUEST_FRACTION = 0.8  # re-request a stream delivered below this share of its rate
TIMESYNC_PERIOD_S = 1.0
# A sample stamped older than the latest by less than this is a reordered datagram; by
# more, the autopilot rebooted (its time_boot_ms started again) and the sample counts.
REORDER_WINDOW_S = 0.5


def reset_parser(mav: Any) -> None:
    """Drop pymavlink's partial-frame state (its attributes, as its own constructor sets them)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = MAV.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


@dataclass
class StreamStats:
    wanted_hz: float
    arrivals: deque[float] = field(default_factory=deque)
    last_s: float | None = None
    count: int = 0
    requests_sent: int = 0

    def note(self, now: float) -> None:
        self.arrivals.append(now)
        self.last_s = now
        self.count += 1
        self._trim(now)

    def _trim(self, now: float) -> None:
        while self.arrivals and self.arrivals[0] < now - RATE_WINDOW_S:
            self.arrivals.popleft()

    def rate_hz(self, now: float) -> float:
        self._trim(now)
        return len(self.arrivals) / RATE_WINDOW_S

    def span_rate_hz(self, now: float, min_span_s: float) -> float | None:
        """The rate over the arrivals of the last second, from the first to the last: exact
        before the second is full (``rate_hz`` counts it low then); None before they span
        ``min_span_s``."""
        self._trim(now)
        a = self.arrivals
        if len(a) < 2 or a[-1] - a[0] < min_span_s:
            return None
        return (len(a) - 1) / (a[-1] - a[0])

    def age_s(self, now: float) -> float:
        return float("inf") if self.last_s is None else now - self.last_s


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad_crc: int = 0
    bad_data: int = 0  # bad prefix, bad length, undecodable payload
    unknown: int = 0  # message ids not in the dialect
    unsigned_rejected: int = 0  # unsigned packet while signing is required
    bad_signature: int = 0  # signed with another key, or a replayed (stale) timestamp
    wrong_target: int = 0  # addressed to another system/component
    other_vehicle: int = 0  # telemetry or an autopilot heartbeat from another system (or
    # telemetry before the first autopilot heartbeat, whose system is not known yet): dropped
    invalid_telemetry: int = 0  # NaN/Inf or impossible values in ATTITUDE/LOCAL_POSITION_NED
    reordered_telemetry: int = 0  # older than the latest sample: dropped
    unstamped_telemetry: int = 0  # a new sample under the last one's stamp: timed by arrival

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Stamped:
    """A decoded value and the monotonic time (s) it arrived (the kernel's receive time
    where the transport knows it: the loop reads the socket at its ticks).

    ``measured_s``: for telemetry, when the autopilot measured it, on the same clock
    (its time_boot_ms placed by a ``StampClock``).
    """

    value: Any
    received_s: float
    measured_s: float = math.nan


class MavlinkLink:
    """One MAVLink connection for the companion computer.

    ``streams`` maps message names (``"ATTITUDE"``) to the wanted rate in Hz.
    ``target_system`` is learned from the first autopilot heartbeat unless given.
    """

    def __init__(
        self,
        url: str | Endpoint,
        *,
        system_id: int,
        component_id: int = MAV.MAV_COMP_ID_ONBOARD_COMPUTER,
        mav_type: int = MAV.MAV_TYPE_ONBOARD_CONTROLLER,
        streams: dict[str, float] | None = None,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        target_system: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.endpoint = url if isinstance(url, Endpoint) else parse_endpoint(url)
        self.transport: Transport = make_transport(self.endpoint)
        self.mav = MAV.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.signing = signing_key is not None
        self.lean = True  # the lean decoder for telemetry (lean.py); False: pymavlink alone
        if signing_key is not None:
            enable_signing(self.mav, signing_key, signing_link_id)
        self.system_id = system_id
        self.component_id = component_id
        self.mav_type = mav_type
        self.clock = clock
        self.counters = LinkCounters()
        self.streams = {name: StreamStats(rate) for name, rate in (streams or {}).items()}
        self.target_system = target_system
        self.target_component = 1
        self.autopilot_heartbeat: Stamped | None = None
        self.attitude: Stamped | None = None  # Attitude
        self.position: Stamped | None = None  # Position
        self.stamp_clocks = {"ATTITUDE": StampClock(), "LOCAL_POSITION_NED": StampClock()}
        self.rtt_s: float | None = None
        self._timesync_sent: dict[int, float] = {}
        self._subscribers: list[Callable[[Message], None]] = []
        self._acks: dict[int, asyncio.Future[Message]] = {}
        self._tasks: list[asyncio.Task[None]] = []

    # ---- lifecycle -------------------------------------------------------------------

    async def start(self) -> None:
        await self.transport.open(self._on_bytes)
        self._tasks = [
            asyncio.create_task(self._heartbeat_loop(), name="mavlink heartbeat"),
            asyncio.create_task(self._supervise_loop(), name="mavlink streams+timesync"),
        ]

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks = []
        self.transport.close()

    async def __aenter__(self) -> MavlinkLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ---- sending ---------------------------------------------------------------------

    def send(self, msg: Message) -> None:
        self.send_all([msg])

    def send_all(self, msgs: Sequence[Message]) -> None:
        """``msgs`` in one write: a process stopped between two of them (SIGSTOP, a swap
        storm) cannot send the rest seconds later, when they are stale. One datagram may
        carry several MAVLink frames; a stream carries them back to back."""
        buf = bytearray()
        for msg in msgs:
            if self.signing:
                advance_timestamp(self.mav)
            buf += msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        if buf:
            self.transport.write(bytes(buf))
            self.counters.sent += len(msgs)

    def poll(self) -> None:
        """Parse what the transport already holds, so a tick sees the freshest telemetry."""
        self.transport.poll()

    def wait_readable(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for bytes (``Transport.wait_readable``)."""
        return self.transport.wait_readable(timeout_s)

    def subscribe(self, callback: Callable[[Message], None]) -> None:
        self._subscribers.append(callback)

    def unsubscribe(self, callback: Callable[[Message], None]) -> None:
        with contextlib.suppress(ValueError):
            self._subscribers.remove(callback)

    async def command(
        self, command: int, *params: float, timeout_s: float = 1.0, retries: int = 3
    ) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns MAV_RESULT.

        Retries with the confirmation counter, as the command protocol prescribes.
        Raises TimeoutError when no ACK comes back.
        """
        p = list(params) + [0.0] * (7 - len(params))
        loop = asyncio.get_running_loop()
        for attempt in range(retries):
            fut: asyncio.Future[Message] = loop.create_future()
            self._acks[command] = fut
            self.send(
                MAV.MAVLink_command_long_message(
                    self.target_system or 1, self.target_component, command, attempt, *p
                )
            )
            try:
                ack = await asyncio.wait_for(fut, timeout_s)
                return int(ack.result)
            except TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
        raise TimeoutError(f"no COMMAND_ACK for command {command} after {retries} tries")

    def request_stream(self, name: str, rate_hz: float) -> None:
        msg_id = getattr(MAV, f"MAVLINK_MSG_ID_{name}")
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
        self.send(
            MAV.MAVLink_command_long_message(
                self.target_system or 1,
                self.target_component,
                MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                msg_id,
                interval_us,
                0,
                0,
                0,
                0,
                0,
            )
        )
        if name in self.streams:
            self.streams[name].requests_sent += 1

    # ---- receiving -------------------------------------------------------------------

    def _on_bytes(self, data: bytes) -> None:
        if self.lean and not self.signing and self.mav.buf_len() == 0:  # none of pymavlink's
            data = self._take_telemetry(data)
            if not data:
                return
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # pymavlink can raise on pathological input even when robust
            self.counters.bad_data += 1
            reset_parser(self.mav)
            return
        if self.transport.datagrams and self.mav.buf_len() > 0:
            # MAVLink frames never span UDP datagrams: bytes left over are a truncated frame.
            # Kept, they would swallow the start of the next (good) datagram.
            self.counters.bad_data += 1
            reset_parser(self.mav)
        if not msgs:
            return
        now = self.clock()
        for msg in msgs:
            self._dispatch(msg, now)

    def _take_telemetry(self, data: bytes) -> bytes:
        """The leading ATTITUDE and LOCAL_POSITION_NED frames of ``data`` through the lean
        decoder (``lean.take_telemetry``: the same message objects, a fraction of the cost),
        dispatched; returns the bytes from the first frame it leaves to pymavlink on."""
        start = 0
        now = 0.0
        mav = self.mav
        while (taken := take_telemetry(data, start)) is not None:
            msg, end = taken
            mav.total_bytes_received += end - start
            mav.total_packets_received += 1
            if start == 0:
                now = self.clock()
            start = end
            self._dispatch(msg, now)
        return data[start:] if start else data

    def _classify_bad(self, msg: Message) -> None:
        reason = str(getattr(msg, "reason", ""))
        if "CRC" in reason:
            self.counters.bad_crc += 1
        elif "signature" in reason:
            raw = bytes(msg.data)
            signed = len(raw) > 2 and raw[0] == 0xFD and raw[2] & MAV.MAVLINK_IFLAG_SIGNED
            if signed:
                self.counters.bad_signature += 1
            else:
                self.counters.unsigned_rejected += 1
        else:
            self.counters.bad_data += 1

    def _dispatch(self, msg: Message, now: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._classify_bad(msg)
            return
        if mtype == f"UNKNOWN_{px4_events.EVENT_MSG_ID}":
            # PX4's EVENT, which pymavlink lacks: checked (CRC) and decoded here.
            event = px4_events.parse_frame(bytes(msg.data))
            if event is None:
                self.counters.bad_crc += 1
                return
            msg = px4_events.EventMessage(event)
            mtype = "EVENT"
        elif mtype.startswith("UNKNOWN_"):
            self.counters.unknown += 1
            return
        self.counters.received += 1
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.system_id):
            self.counters.wrong_target += 1
            return
        target_comp = getattr(msg, "target_component", None)
        if target is not None and target_comp not in (None, 0, self.component_id):
            self.counters.wrong_target += 1
            return
        src = msg.get_srcSystem()
        stream = self.streams.get(mtype)
        if mtype == "HEARTBEAT":
            if msg.autopilot == MAV.MAV_AUTOPILOT_INVALID:
                stream = None  # a GCS's: not the autopilot's stream
            elif self.target_system is not None and src != self.target_system:
                stream = None  # another vehicle's
                self.counters.other_vehicle += 1
            else:
                first = self.autopilot_heartbeat is None
                self.target_system = src
                self.target_component = msg.get_srcComponent()
                self.autopilot_heartbeat = Stamped(msg, self._arrival_s(now))
                if first:  # ask for our streams now, not at the next supervision round
                    for name, stats in self.streams.items():
                        self.request_stream(name, stats.wanted_hz)
        elif mtype == "TIMESYNC":
            self._on_timesync(msg, now)
        elif mtype == "COMMAND_ACK":
            fut = self._acks.get(int(msg.command))
            if fut is not None and not fut.done():
                fut.set_result(msg)
        elif mtype in ("ATTITUDE", "LOCAL_POSITION_NED"):
            if src != self.target_system:
                # Another vehicle's on a shared link, or any before the autopilot's first
                # heartbeat: until then no sample can be told from another vehicle's.
                self.counters.other_vehicle += 1
                return
            try:
                value = decode_attitude(msg) if mtype == "ATTITUDE" else decode_position(msg)
            except TelemetryError as exc:
                self.counters.invalid_telemetry += 1
                log.debug("dropped %s: %s", mtype, exc)
                return
            stamped = self._place(mtype, value, now)
            if stamped is None:
                return
            if mtype == "ATTITUDE":
                self.attitude = stamped
            else:
                self.position = stamped
        if stream is not None:
            stream.note(now)
        for cb in self._subscribers:
            cb(msg)

    def _place(self, mtype: str, value: Any, now: float) -> Stamped | None:
        """A telemetry sample with its measurement time on our clock; None to drop it.

        A stamp older than the latest (by less than a reboot's jump) is a reordered
        datagram: dropped, so an old sample never replaces a newer one. An equal stamp
        with equal values is the same sample again (a duplicate): it keeps the first
        one's time, so the observers see no new interval. An equal stamp with other
        values means the autopilot does not advance its stamps (some leave them 0): the
        sample is timed by its arrival, and counted.
        """
        last = self.attitude if mtype == "ATTITUDE" else self.position
        stamp_s = value.time_boot_ms / 1000.0
        arrival_s = self._arrival_s(now)
        if last is not None:
            last_stamp_s = last.value.time_boot_ms / 1000.0
            if last_stamp_s - REORDER_WINDOW_S < stamp_s < last_stamp_s:
                self.counters.reordered_telemetry += 1
                return None
            if stamp_s == last_stamp_s:
                if value == last.value:
                    return Stamped(value, arrival_s, last.measured_s)
                self.counters.unstamped_telemetry += 1
                return Stamped(value, arrival_s, arrival_s)
        return Stamped(value, arrival_s, self.stamp_clocks[mtype].to_local(stamp_s, arrival_s))

    def _arrival_s(self, now: float) -> float:
        """When the bytes being parsed came: the kernel's receive time where the transport
        has one (a datagram read at the tick waited up to a period), else now."""
        arrival = self.transport.arrival_s
        return now if arrival is None or arrival > now else arrival

    def _on_timesync(self, msg: Message, now: float) -> None:
        if msg.tc1 == 0:
            # A request: echo ts1, put our clock in tc1 (ns).
            self.send(MAV.MAVLink_timesync_message(round(self.clock() * 1e9), msg.ts1))
            return
        sent = self._timesync_sent.pop(int(msg.ts1), None)
        if sent is not None:
            self.rtt_s = now - sent

    # ---- background ------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        while True:
            self.send(
                MAV.MAVLink_heartbeat_message(
                    self.mav_type, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE, 3
                )
            )
            await asyncio.sleep(1.0)

    async def _supervise_loop(self) -> None:
        while True:
            now = self.clock()
            if self.target_system is not None:
                for name, stats in self.streams.items():
                    if stats.rate_hz(now) < REREQUEST_FRACTION * stats.wanted_hz:
                        self.request_stream(name, stats.wanted_hz)
            ts1 = round(self.clock() * 1e9)
            self._timesync_sent = {k: v for k, v in self._timesync_sent.items() if now - v < 5.0}
            self._timesync_sent[ts1] = now
            self.send(MAV.MAVLink_timesync_message(0, ts1))
            await asyncio.sleep(TIMESYNC_PERIOD_S)

    # ---- health ----------------------------------------------------------------------

    def heartbeat_age_s(self) -> float:
        hb = self.autopilot_heartbeat
        return float("inf") if hb is None else self.clock() - hb.received_s

    def autopilot_mavlink_version(self) -> int | None:
        """The MAVLink version the autopilot's heartbeats arrive in (1 or 2; None before
        any): 1 means its port is set to MAVLink 1 (ArduPilot SERIALn_PROTOCOL 1, PX4
        MAV_PROTO_VER 1), which answers quadctl's MAVLink 2 in MAVLink 1."""
        hb = self.autopilot_heartbeat
        if hb is None:
            return None
        return 2 if hb.value.get_msgbuf()[0] == MAVLINK2_MAGIC else 1

    def silence_hint(self) -> str:
        """Why a link that never heard the autopilot may be silent, from what did arrive:
        bytes that never made a frame are what a baud rate other than the autopilot port's
        gives ("" when none came, or once a heartbeat has)."""
        garbled = self.counters.bad_data + self.counters.bad_crc
        if not garbled or self.autopilot_heartbeat is not None:
            return ""
        return (
            f"; {garbled} undecodable bytes or frames arrived: is the baud rate the one of "
            "the autopilot's port (ArduPilot SERIALn_BAUD, PX4 SER_TELn_BAUD)?"
        )

    def autopilot_armed(self) -> bool:
        """Whether the autopilot's latest heartbeat says it is armed (False before any)."""
        hb = self.autopilot_heartbeat
        return hb is not None and bool(hb.value.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    def health(self) -> dict[str, Any]:
        now = self.clock()
        return {
            "endpoint": str(self.endpoint),
            "heartbeat_age_s": self.heartbeat_age_s(),
            "rtt_s": self.rtt_s,
            "streams": {
                n: {"wanted_hz": s.wanted_hz, "rate_hz": s.rate_hz(now), "age_s": s.age_s(now)}
                for n, s in self.streams.items()
            },
            "counters": self.counters.as_dict(),
        }

    def latest_attitude(self) -> Attitude | None:
        return None if self.attitude is None else self.attitude.value

    def latest_position(self) -> Position | None:
        return None if self.position is None else self.position.value
