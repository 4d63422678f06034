"""The fixed-rate loop on a real event loop, and the tick-driven UDP transport."""

from __future__ import annotations

import asyncio
import itertools
import socket
import time

import pytest

from quadctl.daemon.loop import FixedRateLoop, precise_event_loop, precise_timers
from quadctl.mavlink.transport import UdpTransport, parse_endpoint
from quadctl.sim.ports import free_loopback_port


def test_the_daemons_event_loop_has_precise_timers_and_the_default_does_not() -> None:
    loop = precise_event_loop()
    try:
        assert precise_timers(loop)
    finally:
        loop.close()
    default = asyncio.new_event_loop()  # epoll: its timeouts round up to whole milliseconds
    try:
        assert not precise_timers(default)
    finally:
        default.close()


@pytest.mark.parametrize("factory", [precise_event_loop, asyncio.new_event_loop])
def test_the_loop_ticks_in_order_and_stops_when_asked(factory: object) -> None:
    """Ticks come one after another, each with its start on the monotonic clock and its
    lateness, and ``after`` follows each; setting ``stop`` ends the run. On a busy
    machine ticks may be skipped, never doubled: so only order and count are checked."""
    starts: list[float] = []
    afters: list[float] = []

    async def scenario() -> None:
        stop = asyncio.Event()

        def tick(start_s: float, lateness_s: float) -> None:
            assert lateness_s >= -25e-6  # a timer this close to its deadline starts at once
            starts.append(start_s)
            if len(starts) == 20:
                stop.set()

        loop = FixedRateLoop(0.002, tick, afters.append)
        await asyncio.wait_for(loop.run(stop), 30.0)
        assert loop.ticks == 20

    runner_loop = factory()  # type: ignore[operator]
    try:
        runner_loop.run_until_complete(scenario())
    finally:
        runner_loop.close()
    assert len(starts) == len(afters) == 20
    assert all(b > a for a, b in itertools.pairwise(starts))


def test_an_exception_in_a_tick_ends_the_run_with_it() -> None:
    def tick(start_s: float, lateness_s: float) -> None:
        raise ZeroDivisionError("tick failed")

    async def scenario() -> None:
        await FixedRateLoop(0.002, tick, lambda end_s: None).run(asyncio.Event())

    with pytest.raises(ZeroDivisionError, match="tick failed"):
        asyncio.run(asyncio.wait_for(scenario(), 30.0))


def test_a_tick_driven_udp_socket_is_read_only_by_poll() -> None:
    """Before ``tick_driven(True)`` the event loop reads each datagram as it comes; after,
    datagrams wait in the socket until ``poll`` (the tick) takes them, all at once."""
    port = free_loopback_port()
    seen: list[bytes] = []

    async def scenario() -> None:
        transport = UdpTransport(parse_endpoint(f"udpin:127.0.0.1:{port}"))
        await transport.open(seen.append)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.sendto(b"a", ("127.0.0.1", port))
            deadline = time.monotonic() + 10.0
            while not seen and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            assert seen == [b"a"]  # read by the event loop
            transport.tick_driven(True)
            sock.sendto(b"b", ("127.0.0.1", port))
            sock.sendto(b"c", ("127.0.0.1", port))
            await asyncio.sleep(0.2)  # the event loop runs, but no longer reads it
            assert seen == [b"a"]
            transport.poll()
            assert seen == [b"a", b"b", b"c"]
            transport.tick_driven(False)
            sock.sendto(b"d", ("127.0.0.1", port))
            deadline = time.monotonic() + 10.0
            while len(seen) < 4 and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            assert seen[-1] == b"d"
        transport.close()

    asyncio.run(scenario())


@pytest.mark.parametrize("rate_hz", [250.0, 500.0, 1000.0])
def test_garbage_is_collected_at_every_rate_in_the_slack(rate_hz: float) -> None:
    """The daemon runs with the collector disabled and collects in a tick's slack. At
    500 Hz and above a period never leaves 2 ms: before 0.6 nothing was ever collected
    there. A cycle made in a tick is gone once a second has passed with slack."""
    import gc
    import weakref

    class Node:
        pass

    period = 1.0 / rate_hz
    loop = FixedRateLoop(period, lambda s, lat: None, lambda end_s: None)
    node = Node()
    node.self = node  # type: ignore[attr-defined]  # a cycle: only the collector frees it
    ref = weakref.ref(node)
    del node
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        t = time.monotonic() + 1.5  # a second and more since the loop began: one is due
        loop._collect_garbage(t, t + 0.3 * period)  # too little slack: not in this tick
        assert ref() is not None
        loop._collect_garbage(t + period, t + 1.7 * period)  # the next, with 0.7 periods
        assert ref() is None
        assert loop.gc_max_s > 0
    finally:
        if was_enabled:
            gc.enable()


def test_the_stage_clock_gives_each_stage_the_time_since_the_last_lap() -> None:
    from quadctl.daemon.loop import StageClock

    clock = StageClock()
    clock.start()
    time.sleep(0.02)
    clock.lap("link")
    clock.lap("observe")
    time.sleep(0.01)
    clock.lap("log")
    us = clock.totals_us()
    assert set(us) == set(StageClock.STAGES)
    assert us["link"] >= 20_000 and us["log"] >= 10_000
    assert us["supervise"] == 0  # never lapped
