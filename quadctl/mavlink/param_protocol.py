"""Reading an autopilot's parameters by name over a ``MavlinkLink``.

PARAM_REQUEST_READ by name, a few in flight at once, each retried on its own timeout (a
request or its PARAM_VALUE may be lost). An autopilot answers nothing for a name it does
not have (ArduPilot, PX4), so a name unanswered after every retry is taken as absent,
unless no name at all was answered: then the autopilot is not answering, and that is an
error of its own (``NoAnswer``).
"""

from __future__ import annotations

import asyncio
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadctl.mavlink.link import MavlinkLink

MAV = mavlink2
# A try needs the request and its answer through: at 30 % loss each way that is p = 0.49,
# and 15 tries leave 4e-5 per name. A name really absent costs all of them (3 s), in
# parallel with the others.
READ_TIMEOUT_S = 0.2
READ_RETRIES = 15
IN_FLIGHT = 8  # requests outstanding at once: a burst a serial link and ArduPilot take


PARAM_TYPE_REAL32 = MAV.MAV_PARAM_TYPE_REAL32
# How each integer MAV_PARAM_TYPE sits in the four bytes of a bytewise-encoded float.
_BYTEWISE_FORMAT = {
    MAV.MAV_PARAM_TYPE_UINT8: "<B3x", MAV.MAV_PARAM_TYPE_INT8: "<b3x",
    MAV.MAV_PARAM_TYPE_UINT16: "<H2x", MAV.MAV_PARAM_TYPE_INT16: "<h2x",
    MAV.MAV_PARAM_TYPE_UINT32: "<I", MAV.MAV_PARAM_TYPE_INT32: "<i",
}  # fmt: skip


def encodes_bytewise(autopilot: int | None) -> bool:
    """Whether this autopilot (HEARTBEAT ``autopilot``) puts integer parameters into
    PARAM_VALUE/PARAM_SET's float as their bytes: PX4 does (it announces
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), ArduPilot casts (C-style)."""
    return bool(autopilot == MAV.MAV_AUTOPILOT_PX4)


def decode_param(value: float, param_type: int, bytewise: bool) -> float:
    """A PARAM_VALUE's number, by its type and the autopilot's encoding. Read as a plain
    float, PX4's MAV_SYS_ID 1 would be 1.4e-45."""
    fmt = _BYTEWISE_FORMAT.get(param_type)
    if not bytewise or fmt is None:
        return float(value)
    return float(struct.unpack(fmt, struct.pack("<f", value))[0])


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    """The float for PARAM_SET's ``param_value``: the value itself (ArduPilot casts it), or
    for an integer type on an autopilot that encodes bytewise the int's bytes as a float."""
    fmt = _BYTEWISE_FORMAT.get(param_type)
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack(fmt, round(value))
    return float(struct.unpack("<f", raw)[0])


class NoAnswer(RuntimeError):
    """The autopilot answered none of the parameter reads."""


def _param_id(msg: Any) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return str(pid).rstrip("\x00")


class ParamReader:
    """Subscribes to the link's PARAM_VALUE messages; ``read`` asks for names."""

    def __init__(self, link: MavlinkLink) -> None:
        self.link = link
        self._waiting: dict[str, asyncio.Future[float]] = {}
        # PARAM_VALUEs nobody here asked for: a parameter changed (an autopilot announces a
        # set on every link) or another station reads. Either may mean what was read is old.
        self.unsolicited = 0
        link.subscribe(self._on_message)

    def _on_message(self, msg: Any) -> None:
        if msg.get_type() != "PARAM_VALUE":
            return
        fut = self._waiting.get(_param_id(msg))
        if fut is None:
            self.unsolicited += 1
        if fut is not None and not fut.done():
            hb = self.link.autopilot_heartbeat
            bytewise = encodes_bytewise(int(hb.value.autopilot) if hb is not None else None)
            fut.set_result(decode_param(msg.param_value, int(msg.param_type), bytewise))

    async def _read_one(self, name: str, timeout_s: float, retries: int) -> float | None:
        loop = asyncio.get_running_loop()
        for _ in range(retries):
            fut: asyncio.Future[float] = loop.create_future()
            self._waiting[name] = fut
            self.link.send(
                MAV.MAVLink_param_request_read_message(
                    self.link.target_system or 1, self.link.target_component, name.encode(), -1
                )
            )
            try:
                return await asyncio.wait_for(fut, timeout_s)
            except TimeoutError:
                continue
            finally:
                self._waiting.pop(name, None)
        return None

    async def read(
        self,
        names: list[str],
        *,
        timeout_s: float = READ_TIMEOUT_S,
        retries: int = READ_RETRIES,
        require_answer: bool = True,
    ) -> dict[str, float | None]:
        """Values by name (None: not answered, i.e. absent); raises NoAnswer if none came
        (unless ``require_answer`` is false: names that may well be absent)."""
        gate = asyncio.Semaphore(IN_FLIGHT)

        async def one(name: str) -> float | None:
            async with gate:
                return await self._read_one(name, timeout_s, retries)

        unique = list(dict.fromkeys(names))
        values = await asyncio.gather(*(one(n) for n in unique))
        result = dict(zip(unique, values, strict=True))
        if require_answer and unique and all(v is None for v in values):
            raise NoAnswer(
                f"no answer to {len(unique)} parameter reads ({retries} tries of "
                f"{timeout_s:g} s each)"
            )
        return result
