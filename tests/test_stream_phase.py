"""Tick on arrival (``StreamPhase``): the loop's deadlines follow a stream at its rate, and
stay on their own clock for one that is not; in step, a tick waits for a late sample."""

from __future__ import annotations

import itertools
import math
import socket
import time
from collections.abc import Callable

import pytest

from quadctl.daemon.loop import (
    PHASE_LEAD_S,
    PHASE_OUT,
    PHASE_STEP_MAX,
    PHASE_WAIT_MAX,
    PHASE_WINDOW_S,
    FixedRateLoop,
    StreamPhase,
)
from quadctl.mavlink.transport import UdpTransport, parse_endpoint

PERIOD_S = 0.004  # 250 Hz, the shipped loop


def fly_schedule(
    arrivals_s: Callable[[float], float | None], seconds: float, stream_hz: float = 250.0
) -> tuple[FixedRateLoop, StreamPhase, list[float], list[float | None]]:
    """Deadlines as ``FixedRateLoop.next_deadline`` makes them, a tick at each (taking no
    time), each reading the newest sample that arrived by its deadline; the link counts
    the stream at ``stream_hz``."""
    newest: list[float | None] = [None]
    phase = StreamPhase(PERIOD_S, lambda: newest[0], lambda: [stream_hz, stream_hz])
    loop = FixedRateLoop(PERIOD_S, lambda s, lat: None, lambda end_s: None, phase=phase)
    deadlines: list[float] = []
    used: list[float | None] = []
    deadline = 10.0
    while deadline < 10.0 + seconds:
        newest[0] = arrivals_s(deadline)
        deadlines.append(deadline)
        used.append(newest[0])
        deadline, overran = loop.next_deadline(deadline, deadline)
        assert not overran
    return loop, phase, deadlines, used


def on_the_clock(deadlines: list[float]) -> bool:
    """Whether every deadline is a period after the one before (1 ns: float sums)."""
    return all(abs(b - a - PERIOD_S) < 1e-9 for a, b in itertools.pairwise(deadlines))


def stream(
    period_s: float, phase_s: float, until_s: float = math.inf
) -> Callable[[float], float | None]:
    """The newest arrival at ``t`` of a stream every ``period_s`` from ``phase_s``."""

    def newest(t: float) -> float | None:
        t = min(t, until_s)
        k = math.floor((t - phase_s) / period_s)
        return phase_s + k * period_s if k >= 0 else None

    return newest


@pytest.mark.parametrize("offset", [0.1, 0.45, 0.55, 0.9])
def test_a_stream_at_the_loops_rate_pulls_the_ticks_just_after_its_arrivals(offset: float) -> None:
    """From any phase (``offset`` of a period after the loop's grid) the ticks come to start
    PHASE_LEAD_S after each arrival within a second, the driver says so, and no tick
    interval leaves the period by more than PHASE_STEP_MAX: the rate is the contract."""
    _, phase, deadlines, used = fly_schedule(stream(PERIOD_S, 10.0 + offset * PERIOD_S), 2.0)
    assert phase.driver == "telemetry"
    late = [d - u for d, u in zip(deadlines, used, strict=True) if u is not None and d > 11.5]
    # 1 µs: the lock's residue after 1.5 s of a first-order correction, in exact arithmetic
    assert all(abs(age - PHASE_LEAD_S) < 1e-6 for age in late)
    steps = [b - a for a, b in itertools.pairwise(deadlines)]
    assert all(abs(s - PERIOD_S) <= PHASE_STEP_MAX * PERIOD_S + 1e-12 for s in steps)
    assert len(deadlines) == pytest.approx(2.0 / PERIOD_S, abs=2)  # no tick gained or lost


def test_a_stream_on_another_grid_leaves_the_loop_on_its_own_clock() -> None:
    """ArduCopter sends a 250 Hz stream on its 400 Hz loop's slots (2.5 and 5 ms apart,
    seen on ArduCopter SITL): about four ticks in five find a new sample. That is no phase to
    follow: the deadlines stay exactly a period apart and the driver stays the clock."""
    slots = [0.0, 0.005, 0.0075, 0.0125, 0.015]  # 5 samples in 20 ms on 2.5 ms slots

    def newest(t: float) -> float | None:
        base = math.floor((t - 10.0) / 0.02) * 0.02 + 10.0
        return max(base + s for s in slots if base + s <= t)

    _, phase, deadlines, _ = fly_schedule(newest, 2.0)
    assert phase.judged and phase.driver == "clock"
    assert on_the_clock(deadlines)


@pytest.mark.parametrize("stream_hz", [200.0, 240.0, 245.0, 256.0])
def test_a_stream_at_another_rate_leaves_the_loop_on_its_clock(stream_hz: float) -> None:
    """PX4 granted 152–260 Hz of the 250 asked. At 240 Hz a new sample still comes at 96 %
    of the ticks; followed, its phase would have slowed the loop to 240 Hz (the tier's PX4
    flight ran at 248 Hz, tracking 9 cm). No phase to follow: the deadlines stay a period
    apart and the driver stays the clock."""
    _, phase, deadlines, _ = fly_schedule(stream(1 / stream_hz, 10.0013), 2.0, stream_hz)
    assert phase.judged and phase.driver == "clock"
    assert on_the_clock(deadlines)


def test_a_stream_a_crystal_off_is_followed_at_its_own_rate() -> None:
    """An autopilot's clock 0.05 % fast of ours (more than crystals differ): still followed,
    the loop then ticks at the stream's rate, 0.05 % off its own."""
    _, phase, deadlines, used = fly_schedule(stream(PERIOD_S / 1.0005, 10.0021), 3.0, 250.125)
    assert phase.driver == "telemetry"
    late = [d - u for d, u in zip(deadlines, used, strict=True) if u is not None and d > 12.0]
    # within 1 µs of the lead: the first-order lock's lag on a 2 µs-a-tick drift is ~7 µs
    assert all(abs(age - PHASE_LEAD_S) < 10e-6 for age in late)


def test_when_the_stream_stops_the_clock_takes_over_at_once() -> None:
    """In step, then the telemetry stops at 12 s: the driver is the clock again once a tenth
    of the window's ticks found nothing new (0.05 s), and the deadlines stop moving."""
    _, phase, deadlines, _ = fly_schedule(stream(PERIOD_S, 10.0021, until_s=12.0), 3.0)
    assert phase.driver == "clock"
    after = [d for d in deadlines if d > 12.0 + (1 - PHASE_OUT) * PHASE_WINDOW_S + 2 * PERIOD_S]
    assert on_the_clock(after)


def test_a_tick_in_step_waits_for_its_late_sample_on_a_real_socket_and_not_on_the_clock() -> None:
    """In step, at a deadline with nothing new: the loop waits on the socket (a real UDP
    one) until bytes come or PHASE_WAIT_MAX of a period has gone; off step it never waits."""
    import asyncio

    async def scenario() -> None:
        transport = UdpTransport(parse_endpoint("udpin:127.0.0.1:0"))
        await transport.open(lambda data: None)
        transport.tick_driven(True)
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            phase = StreamPhase(
                PERIOD_S, lambda: None, lambda: [250.0, 250.0], transport.wait_readable
            )
            phase.driver = "clock"
            t0 = time.monotonic()
            phase.wait_for_sample(t0 + PHASE_WAIT_MAX * PERIOD_S)
            assert phase.waits == 0
            phase.driver = "telemetry"  # as after a lock
            t0 = time.monotonic()
            phase.wait_for_sample(t0 + PHASE_WAIT_MAX * PERIOD_S)
            waited = time.monotonic() - t0
            assert phase.waits == 1
            # nothing came: it waited the whole bound (the select's timeout; a busy machine
            # may add to it, never take from it)
            assert waited >= 0.9 * PHASE_WAIT_MAX * PERIOD_S
            sender.sendto(b"x", ("127.0.0.1", transport.local_port))
            time.sleep(0.01)  # delivered over loopback
            phase.wait_for_sample(time.monotonic() + 1.0)  # readable: no wait at all
            assert phase.waits == 1
        finally:
            sender.close()
            transport.close()

    asyncio.run(scenario())
