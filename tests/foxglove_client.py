"""A Foxglove WebSocket client, as Foxglove's app speaks it (the ws-protocol: subprotocol
``foxglove.websocket.v1``, which foxglove-sdk 0.30 calls ``foxglove.sdk.v1`` and takes
alone; the client offers both, as the app does): it takes the server's advertised channels, subscribes to each, and decodes
each message with its channel's schema the way Foxglove does (CDR by its ros2msg schema
with ``mcap-ros2-support``'s stock decoder, JSON by parsing it strictly). Used by
tests/test_live.py and scripts/bench_live.py; it runs in a thread of its own.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # binary opcode: subscription id u32, log time u64 (ns), payload
_MESSAGE_HEADER = struct.Struct("<BIQ")


def _strict(token: str) -> Any:
    raise ValueError(f"not JSON: {token}")  # NaN, Infinity: what JSON.parse rejects


@dataclass
class Received:
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # id → advertisement
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # topic → decoded
    errors: list[str] = field(default_factory=list)
    server_info: dict[str, Any] | None = None


class FoxgloveClient:
    """Connect to ``url``, subscribe to every channel advertised and decode what comes,
    until ``close()``. ``stall()`` stops reading (a client on a jammed Wi-Fi) until
    ``resume()``: the server's buffer for it fills and it drops that client's oldest."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.got = Received()
        self._decoders: dict[int, Any] = {}
        self._stop = threading.Event()
        self._reading = threading.Event()
        self._reading.set()
        self.connected = threading.Event()
        self.subprotocol: str | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()

    def stall(self) -> None:
        self._reading.clear()

    def resume(self) -> None:
        self._reading.set()

    def close(self) -> Received:
        self._stop.set()
        self._reading.set()
        self._thread.join(10)
        return self.got

    def count(self, topic: str) -> int:
        return len(self.got.messages.get(topic, []))

    def wait_for(self, topics: set[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not all(self.count(t) for t in topics):
            missing = sorted(t for t in topics if not self.count(t))
            assert time.monotonic() < deadline, f"no message on {missing}: {self.got.errors}"
            time.sleep(0.05)

    async def _run(self) -> None:
        import websockets

        for _ in range(100):  # the server may still be starting
            try:
                ws = await websockets.connect(
                    self.url,
                    subprotocols=SUBPROTOCOLS,
                    max_size=None,  # type: ignore[arg-type]
                )
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            self.got.errors.append(f"cannot connect to {self.url}")
            return
        self.subprotocol = ws.subprotocol
        self.connected.set()
        next_sub = 1
        subs: dict[int, int] = {}  # subscription id → channel id
        try:
            while not self._stop.is_set():
                while not self._reading.is_set():
                    await asyncio.sleep(0.05)
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                except websockets.exceptions.ConnectionClosed as exc:
                    self.got.errors.append(f"closed by the server: {exc}")
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "serverInfo":
                        self.got.server_info = msg
                    elif msg["op"] == "advertise":
                        new = []
                        for ch in msg["channels"]:
                            self.got.channels[ch["id"]] = ch
                            subs[next_sub] = ch["id"]
                            new.append({"id": next_sub, "channelId": ch["id"]})
                            next_sub += 1
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    continue
                if frame[0] != MESSAGE_DATA:
                    continue
                _, sub, log_time = _MESSAGE_HEADER.unpack_from(frame)
                channel = self.got.channels[subs[sub]]
                try:
                    decoded = self._decode(channel, frame[_MESSAGE_HEADER.size :])
                except Exception as exc:  # a message its own schema cannot read: a failure
                    self.got.errors.append(f"{channel['topic']}: {exc!r}")
                    continue
                self.got.messages.setdefault(channel["topic"], []).append((log_time, decoded))
        finally:
            await ws.close()

    def _decode(self, channel: dict[str, Any], payload: bytes) -> Any:
        if channel["encoding"] == "json":
            return json.loads(payload, parse_constant=_strict)
        if channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg":
            decoder = self._decoders.get(channel["id"])
            if decoder is None:
                from mcap.records import Schema
                from mcap_ros2.decoder import DecoderFactory

                schema = Schema(id=1, name=channel["schemaName"], encoding="ros2msg",
                                data=channel["schema"].encode())  # fmt: skip
                decoder = DecoderFactory().decoder_for("cdr", schema)
                self._decoders[channel["id"]] = decoder
            return decoder(payload)
        raise ValueError(f"no decoder for {channel['encoding']}/{channel['schemaEncoding']}")
