"""The live view through the real processes: sim, daemon with ``daemon.live`` on, its
Foxglove server, and a Foxglove WebSocket client (tests/foxglove_client.py) subscribed to
every channel during a flight, decoding each message with the schema the server
advertised for it."""

from __future__ import annotations

import socket
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from quadctl.recorder import read_log
from quadctl.recorder.channels import CHANNELS
from quadctl.recorder.layout import TICK_LAYOUT
from quadctl.sim.ports import free_loopback_port
from tests.foxglove_client import FoxgloveClient
from tests.rig import HOLD_ALT_M, rig, write_config

TICK_RATE_HZ = 50.0


def _live_config(tmp: Path, port: int) -> Path:
    live = {"enabled": True, "host": "127.0.0.1", "port": port, "tick_rate_hz": TICK_RATE_HZ}
    return write_config(tmp, live=live)


def _said(r: Any) -> str:
    live = r.call("status")["live"]
    return str(live["said"]) if live else ""


def test_a_client_gets_every_channel_of_a_flight_decoded_by_its_advertised_schema(
    tmp_path: Path,
) -> None:
    port = free_loopback_port()
    with rig(tmp_path, config=_live_config(tmp_path, port)) as r:
        r.wait_state({"ready"}, 20)
        client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        assert client.connected.wait(20), client.got.errors
        # before any flight: the vehicle at rest and the link's health, once a second
        client.wait_for({"/tick", "/tf", "/link"}, 10.0)
        stalled = FoxgloveClient(f"ws://127.0.0.1:{port}")
        assert stalled.connected.wait(20)
        stalled.wait_for({"/tick"}, 10.0)
        stalled.stall()  # a laptop whose Wi-Fi jammed: it reads nothing for the whole flight
        log_path = r.fly_to_hold()
        brief = FoxgloveClient(f"ws://127.0.0.1:{port}")  # comes and goes in the air
        assert brief.connected.wait(20)
        brief.wait_for({"/tick"}, 10.0)
        assert brief.close().errors == []
        r.wait_ticks(500)
        r.ok("land")
        r.wait_state({"disarmed", "ready"}, 30)
        client.wait_for({"/events", "/log"}, 10.0)
        live = r.call("status")["live"]
        assert live["running"] and live["frames_dropped"] == 0, live
        got = client.close()
        stalled.close()
    assert got.errors == []
    assert got.server_info is not None and got.server_info["name"] == "quadctl"
    # the log's channels, each with the log's schema
    advertised = {ch["topic"]: ch for ch in got.channels.values()}
    assert set(advertised) == set(CHANNELS)
    for topic, (encoding, (name, schema_encoding, _)) in CHANNELS.items():
        ch = advertised[topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
            encoding, name, schema_encoding)  # fmt: skip
    assert all(got.messages.get(topic) for topic in CHANNELS), {
        t: len(got.messages.get(t, [])) for t in CHANNELS}  # fmt: skip
    # /tick decoded by the stock ROS 2 decoder: its parts, the vehicle's pose and state
    ticks = [m for _, m in got.messages["/tick"]]
    assert [p for p, _ in TICK_LAYOUT] == ["/" + f for f in ticks[0].__slots__]
    states = {int(m.timing.state) for m in ticks}
    assert {3, 4, 6} <= states, states  # armed, takeoff, hold: the flight was seen live
    hover = [m for m in ticks if int(m.timing.state) == 6]
    assert abs(hover[-1].state.pos_m[2] - HOLD_ALT_M) < 0.05  # where fly_to_hold holds it
    # at tick_rate_hz: one in five of the loop's 250 ticks
    t_s = [m.timing.t_s for m in ticks]
    rate_hz = (len(t_s) - 1) / (t_s[-1] - t_s[0])
    assert TICK_RATE_HZ * 0.8 < rate_hz < TICK_RATE_HZ * 1.05, rate_hz
    frames = {tf["child_frame_id"] for _, tf in got.messages["/tf"]}
    assert frames == {"base_link", "reference"}
    assert any(m["message"].startswith("transition: ") for _, m in got.messages["/log"])
    kinds = {e["kind"] for _, e in got.messages["/events"]}
    assert {"transition", "landed"} <= kinds, kinds
    assert "ATTITUDE" in got.messages["/link"][-1][1]["streams"]
    # the stalled client and the one that came and went changed nothing: no failsafe,
    # nothing dropped from the log
    log = read_log(log_path)
    assert log.complete
    assert [e for e in log.topic("/events") if e["kind"] == "failsafe"] == []
    closed = [e for e in log.topic("/events") if e.get("message") == "log closed"]
    assert closed and closed[-1]["dropped"] == 0, closed


def test_a_port_already_taken_is_a_warning_and_the_vehicle_still_flies(tmp_path: Path) -> None:
    taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        with rig(tmp_path, config=_live_config(tmp_path, port)) as r:
            r.wait_state({"ready"}, 20)
            deadline = time.monotonic() + 10
            while not (said := _said(r)):
                assert time.monotonic() < deadline, "the live view said nothing"
                time.sleep(0.1)
            assert said.startswith(f"live view: ERROR cannot serve on 127.0.0.1:{port}"), said
            r.fly_to_hold()
            r.ok("land")
            r.wait_state({"disarmed", "ready"}, 30)
    finally:
        taken.close()


def test_without_foxglove_sdk_the_daemon_says_what_to_install_and_serves_nothing(
    monkeypatch: Any,
) -> None:
    """``sys.modules[name] = None`` is Python's own way to make a package absent."""
    import sys

    from quadctl.live import LiveFeed
    from quadctl.settings import LIVE_OFF

    monkeypatch.setitem(sys.modules, "foxglove", None)
    said: list[str] = []
    feed = LiveFeed(replace(LIVE_OFF, enabled=True), 250.0, said.append)
    assert feed.pipe is None and not feed.due(0)
    assert said == [
        "live view off: daemon.live is on but foxglove-sdk is not installed: "
        f"{sys.executable} -m pip install 'foxglove-sdk>=0.30' (the 'live' extra)"
    ]
