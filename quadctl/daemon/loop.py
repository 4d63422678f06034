"""The fixed-rate clock: deadlines, pauses, garbage collection in the slack, the watchdog,
and the loop's own health.

The loop is scheduled by absolute deadlines: it sleeps on the event loop until the
deadline (so the heartbeat and the control socket are served meanwhile). The daemon's
event loop (``precise_event_loop``) waits in ``select()``, precise to microseconds, so a
tick is one wake-up; on another loop (epoll rounds its timeout up to whole milliseconds)
it sleeps until shortly before and waits the last stretch with ``time.sleep``. A tick
that overruns into the next period skips the periods it missed: never a burst of ticks.

Size: the clock, the pause accounting, the collection in the slack, the watchdog and
``LoopHealth`` all read the same deadlines; apart, each would keep its own copy.
"""

from __future__ import annotations

import asyncio
import gc
import math
import selectors
import time
from collections import deque
from collections.abc import Callable

FINE_WAIT_S = 0.0015  # the last stretch before a deadline is waited with time.sleep
SLEEP_MIN_S = 20e-6  # a timer this close to its deadline starts the tick at once
# Collect garbage only when the next tick is at least this far off, or, at rates whose
# period never leaves that much (500 Hz and up), this share of a period: a young
# collection of what is not frozen takes ~0.1 ms. (Before 0.6, 500 Hz never collected.)
GC_SLACK_S = 0.002
GC_SLACK_PERIODS = 0.6
# The controller integrates over the real interval between ticks, but never more than
# this: after a pause the vehicle's state is measured afresh, not extrapolated.
MAX_TICK_INTERVAL_S = 0.02
# The loop's health is judged over this much of its recent past: long enough that one
# VM stall (60 ms was seen in the demo) does not land the vehicle, short enough that a
# loop starved to 60 % of its rate (the demo that flipped, 2.4 s into the circle) acts
# within a second.
HEALTH_WINDOW_S = 1.0
# Tick on arrival (StreamPhase). A tick in step is aimed this long after its sample's expected
# arrival: a sample a little later is waited for (PHASE_WAIT_MAX), so the lead only saves
# the wait's wake-up on most ticks.
PHASE_LEAD_S = 0.0001
# The stream is judged over the last half second of ticks. In step: a new sample at ≥ 95 % of
# them (at 250 Hz, a datagram lost in twenty) and the phase error's mean size under an
# eighth of a period; out of step below 90 % or above a quarter, so that a stream at the
# edge does not flip the driver back and forth. ArduCopter SITL's 250 Hz stream (on its
# 400 Hz loop's slots, 2.5 and 5 ms apart) has a new sample at about 80 % of ticks.
PHASE_WINDOW_S = 0.5
PHASE_IN, PHASE_OUT = 0.95, 0.90
# And each stream's own rate (the link's count of the last second) within 1 % of the
# loop's (out at 2 %): a stream a little slower or faster also brings a new sample at most
# ticks (PX4's ATTITUDE at 240 Hz of 250: 96 %), and following its phase would move the
# loop to its rate. Crystals of two computers differ by ~0.005 %.
PHASE_RATE_IN, PHASE_RATE_OUT = 0.01, 0.02
# The link's rates are taken over at least this much of each stream (read at the ticks,
# its arrivals are a period apart at worst: 0.8 % of error over 0.5 s at 250 Hz).
PHASE_RATE_SPAN_S = 0.5
PHASE_LOCKED_IN, PHASE_LOCKED_OUT = 0.125, 0.25
PHASE_ERROR_AVERAGE = 0.05  # weight of each tick's |error| in its running mean (~20 ticks)
# Corrections start at PHASE_OUT's rate, after a tenth of a second of ticks. One tick moves
# the next deadline by at most this share of a period: the phase moves, the rate does not
# (tick intervals within ±5 % of the period). From the worst phase, half a period off, the
# lock takes ~20 ticks.
PHASE_STEP_MAX = 0.05
PHASE_GAIN = 0.3  # of the phase error corrected per tick (a first-order lock, no overshoot)
# A tick in step whose sample has not come by its deadline waits for it this long at most (a
# share of a period), then runs on what it has: a sample a little late (the autopilot's
# loop or the machine's scheduling) is still used at once, not a period later.
PHASE_WAIT_MAX = 0.25


def tick_interval_s(last_t_s: float | None, t_s: float, period_s: float) -> float:
    """What the controller integrates over at the tick starting at ``t_s``: the real time
    since the last tick, bounded (the period for the first)."""
    return period_s if last_t_s is None else min(t_s - last_t_s, MAX_TICK_INTERVAL_S)


class PausedTime:
    """Time the control loop did not run, so that telemetry ages can leave it out.

    Ticks start a period apart. A longer gap between two tick starts, whether the tick
    started late or the one before it never finished in time, means the daemon, or the
    whole machine (with a simulated autopilot on it), was stopped: we were not listening.
    What we did not hear then is no evidence against the link, so a sample's age counts
    only the time since it came that we were running. A sample that came before the
    pause could have begun (the moment the tick was due) is credited with it; one that
    came later came after it. A link that is really gone is still found within the timeout
    of listening after the pause, and the stream-rate check (over a second of wall time)
    leaves nothing out.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.total_s = 0.0
        self._last_start_s: float | None = None
        self._before_tick_s = 0.0
        self._credit_before_s = -math.inf
        self._seen: dict[str, tuple[float, float]] = {}  # key → (received_s, total_s then)

    def tick(self, start_s: float) -> float:
        """Account for the tick starting now; returns the pause before it (s)."""
        last, self._last_start_s = self._last_start_s, start_s
        paused_s = 0.0 if last is None else max(0.0, start_s - last - self.period_s)
        self._before_tick_s = self.total_s
        self.total_s += paused_s
        self._credit_before_s = start_s - paused_s
        return paused_s

    def age_s(self, key: str, received_s: float, now: float) -> float:
        seen = self._seen.get(key)
        if seen is None or seen[0] != received_s:
            before = received_s < self._credit_before_s
            seen = self._seen[key] = (received_s, self._before_tick_s if before else self.total_s)
        return now - received_s - (self.total_s - seen[1])


class LoopHealth:
    """Whether the loop keeps its rate: its achieved rate and how late its ticks start,
    over the last ``HEALTH_WINDOW_S``.

    Starved is either of: fewer ticks than ``min_rate_fraction`` of the rate (the ticks
    the loop skipped after overruns, and the time it was stopped), or most ticks starting
    more than half a period late (every telemetry sample then waits that much longer).
    A window must be full before it is judged: the first second after ``restart`` says
    nothing. ``min_rate_fraction`` 0 turns the check off.
    """

    def __init__(self, period_s: float, min_rate_fraction: float) -> None:
        self.period_s = period_s
        self.min_rate_fraction = min_rate_fraction
        self._ticks: deque[tuple[float, bool]] = deque()  # (start s, late)
        self._late = 0
        self._since_s: float | None = None

    def restart(self) -> None:
        self._ticks.clear()
        self._late = 0
        self._since_s = None

    def tick(self, start_s: float, lateness_s: float) -> str | None:
        """Count the tick starting now; returns why the loop is starved, or None."""
        late = lateness_s > 0.5 * self.period_s
        self._ticks.append((start_s, late))
        self._late += late
        while self._ticks[0][0] <= start_s - HEALTH_WINDOW_S:
            self._late -= self._ticks.popleft()[1]
        if self._since_s is None:
            self._since_s = start_s
        if self.min_rate_fraction <= 0 or start_s - self._since_s < HEALTH_WINDOW_S:
            return None
        n = len(self._ticks)
        rate_hz = n / HEALTH_WINDOW_S
        wanted_hz = 1.0 / self.period_s
        if rate_hz < self.min_rate_fraction * wanted_hz:
            return (
                f"control loop starved: {rate_hz:.0f} Hz of {wanted_hz:g} over the last "
                f"{HEALTH_WINDOW_S:g} s (below {self.min_rate_fraction:.0%})"
            )
        if self._late > n / 2:
            return (
                f"control loop starved: {self._late} of {n} ticks over the last "
                f"{HEALTH_WINDOW_S:g} s started over {0.5 * self.period_s * 1e3:.0f} ms late"
            )
        return None


def precise_timers(loop: asyncio.AbstractEventLoop) -> bool:
    """Whether the loop's timers fire within microseconds: its selector is ``select()``,
    whose timeout has microsecond resolution (epoll's and poll()'s round up to 1 ms)."""
    return isinstance(getattr(loop, "_selector", None), selectors.SelectSelector)


def precise_event_loop() -> asyncio.AbstractEventLoop:
    """The daemon's event loop: ``select()`` for microsecond timers. Its limit of 1024 file
    descriptors is far off: the control socket holds at most ``MAX_CLIENTS``."""
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


class StageClock:
    """Where a tick's time goes: wall time per stage, summed since the start.

    ``perf_counter_ns`` reads the vDSO clock (~50 ns), so it can stay on in flight; on an
    otherwise idle machine wall time in a tick is its CPU time. ``status`` reports the
    sums, a benchmark divides their differences by the ticks between two reports.
    """

    STAGES = ("link", "observe", "supervise", "flight", "output", "log")

    def __init__(self) -> None:
        self.total_ns = dict.fromkeys(self.STAGES, 0)
        self._t_ns = 0

    def start(self) -> None:
        self._t_ns = time.perf_counter_ns()

    def lap(self, stage: str) -> None:
        """The time since ``start`` or the last lap goes to ``stage``."""
        t_ns = time.perf_counter_ns()
        self.total_ns[stage] += t_ns - self._t_ns
        self._t_ns = t_ns

    def totals_us(self) -> dict[str, float]:
        return {stage: ns / 1e3 for stage, ns in self.total_ns.items()}


def _wrap_period(x_s: float, period_s: float) -> float:
    """``x_s`` folded into [−period/2, period/2)."""
    return (x_s + 0.5 * period_s) % period_s - 0.5 * period_s


class StreamPhase:
    """Tick on arrival: moves the loop's deadlines (never its rate) so that each tick starts
    just after the telemetry sample it uses arrived.

    A fixed-rate clock and the autopilot's stream are not in step, so a sample would wait up
    to a whole period for the tick that uses it; the autopilots run their own controllers on
    each new sample. Where the stream comes at the loop's rate (a new sample at nearly every
    tick), each tick measures how long before its deadline the newest sample arrived and
    moves the next deadline by a bounded share of the difference from ``PHASE_LEAD_S``; in
    step, a tick whose sample has not come by its deadline waits for it, up to
    ``PHASE_WAIT_MAX`` of a period (``wait_for_sample``). Where the stream comes slower,
    irregularly or not at all, nothing moves and the loop keeps its own clock; the telemetry
    rules judge the samples' ages as always. ``driver`` says which of the two sets the
    phase: "telemetry" or "clock" (``judged`` once PHASE_WINDOW_S of ticks has been seen).

    ``newest_arrival()`` is when the newest sample the tick used arrived (the later of the
    attitude and position streams'; a kernel receive time where the transport has one), or
    None before there is any. ``stream_rates_hz()`` is each stream's rate as the link counts
    it (None until it spans PHASE_RATE_SPAN_S): the ticks alone cannot see a stream faster
    than they are. ``wait_readable(s)`` blocks up to ``s`` for bytes on the link and says
    whether they came (False at once where it cannot wait; None: never wait).
    """

    def __init__(
        self,
        period_s: float,
        newest_arrival: Callable[[], float | None],
        stream_rates_hz: Callable[[], list[float | None]],
        wait_readable: Callable[[float], bool] | None = None,
    ) -> None:
        self.period_s = period_s
        self._newest_arrival = newest_arrival
        self._stream_rates_hz = stream_rates_hz
        self._wait_readable = wait_readable
        self._window = max(1, round(PHASE_WINDOW_S / period_s))
        self._new: deque[bool] = deque()
        self._new_count = 0
        self._counted_since_s: float | None = None  # the link's rates known since
        self._last_arrival_s: float | None = None
        self._error_mean_s = 0.5 * period_s  # running mean of |error|: out of phase at first
        self.driver = "clock"
        self.judged = False
        self.last_error_s = math.nan  # the latest new sample's (age at its deadline − lead)
        self.waits = 0  # ticks that waited for their sample
        self.waited_s = 0.0

    def wait_for_sample(self, until_s: float) -> None:
        """In step, at the deadline: if nothing has arrived since the last tick, wait for
        bytes until ``until_s``. Nothing is read here (the tick's own link stage reads, and
        its start, from which telemetry ages count, stays before it); the two streams of a
        sample come back to back, so the first byte of one means the sample is there."""
        if self.driver != "telemetry" or self._wait_readable is None:
            return
        if self._wait_readable(0.0):
            return
        t0 = time.monotonic()
        self._wait_readable(until_s - t0)
        self.waits += 1
        self.waited_s += time.monotonic() - t0

    def correction(self, deadline_s: float) -> float:
        """After the tick due at ``deadline_s``: how far to move the next deadline (s)."""
        arrival = self._newest_arrival()
        if arrival is None:  # no telemetry yet: nothing to judge
            return 0.0
        new = arrival != self._last_arrival_s
        self._last_arrival_s = arrival
        self._new.append(new)
        self._new_count += new
        if len(self._new) > self._window:
            self._new_count -= self._new.popleft()
        if new:
            self.last_error_s = _wrap_period(deadline_s - arrival - PHASE_LEAD_S, self.period_s)
            self._error_mean_s += PHASE_ERROR_AVERAGE * (
                abs(self.last_error_s) - self._error_mean_s
            )
        # Nothing moves until the link's rates are known, and nothing is judged until the
        # lock has had a window's time after that.
        counted = self._stream_rates_hz()
        rates = [r for r in counted if r is not None]
        if not rates or len(rates) < len(counted):  # (again, after a silence): the clock
            self._counted_since_s = None
            self.driver = "clock"
            return 0.0
        if self._counted_since_s is None:
            self._counted_since_s = arrival
        seen = len(self._new)
        share = self._new_count / seen
        size = self._error_mean_s / self.period_s
        rate_off = max(abs(r * self.period_s - 1.0) for r in rates)
        followable = share >= PHASE_OUT and rate_off < PHASE_RATE_OUT
        if seen < self._window or arrival - self._counted_since_s < PHASE_WINDOW_S:  # not yet
            acquiring = new and seen >= self._window // 10 and followable
            return self._step() if acquiring else 0.0
        self.judged = True
        if self.driver == "telemetry":
            if not followable or size > PHASE_LOCKED_OUT:
                self.driver = "clock"
        elif share >= PHASE_IN and size < PHASE_LOCKED_IN and rate_off < PHASE_RATE_IN:
            self.driver = "telemetry"
        return self._step() if new and followable else 0.0

    def _step(self) -> float:
        """The move of the next deadline for the latest error: a share of it, bounded."""
        step_max = PHASE_STEP_MAX * self.period_s
        return -min(max(PHASE_GAIN * self.last_error_s, -step_max), step_max)


class FixedRateLoop:
    """Calls ``tick(start_s, lateness_s)`` every period, then ``after(end_s)``.

    Counts what a status report and the log want: ticks, overruns, lateness, the time
    a tick took, the longest garbage collection. The watchdog is pinged from here, so
    a loop that stalls stops the pings (systemd then restarts the service).
    """

    def __init__(
        self,
        period_s: float,
        tick: Callable[[float, float], None],
        after: Callable[[float], None],
        watchdog: Callable[[], None] | None = None,
        watchdog_s: float = 0.0,
        phase: StreamPhase | None = None,
    ) -> None:
        """``phase``: the stream to tick on the arrival of (see ``StreamPhase``); None keeps
        the loop on its own clock."""
        self.period_s = period_s
        self.phase = phase
        self._tick = tick
        self._after = after
        self._watchdog = watchdog
        self._watchdog_s = watchdog_s
        self.ticks = 0
        self.overruns = 0
        self.last_lateness_s = 0.0
        self.max_lateness_s = 0.0
        self.last_compute_s = 0.0
        self.gc_max_s = 0.0
        self._last_gc = self._last_full_gc = time.monotonic()
        self._last_watchdog = 0.0
        self._running = False
        self._after_tick: list[asyncio.Future[None]] = []

    def after_tick(self) -> asyncio.Future[None]:
        """Done right after the next tick, where its period has the most slack left; at
        once when the loop is not running. The control socket's requests wait for it:
        with one wake-up a tick there is no early margin, and a request handled just
        before a deadline (a status reply is a few hundred µs from cold caches) would
        start the tick late."""
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        if self._running:
            self._after_tick.append(fut)
        else:
            fut.set_result(None)
        return fut

    def _release_after_tick(self) -> None:
        waiting, self._after_tick = self._after_tick, []
        for fut in waiting:
            if not fut.done():
                fut.set_result(None)

    async def run(self, stop: asyncio.Event) -> None:
        """Tick until ``stop`` is set; an exception of a tick ends the run with it.

        Each tick runs in a timer callback of the event loop (no task switch, no future a
        tick), which then schedules the next: every wake-up costs CPU (~50 µs on a VM).
        Where the loop's timers are precise that is one wake-up a tick; elsewhere the
        timer fires ``FINE_WAIT_S`` early and ``time.sleep`` waits the rest.
        """
        loop = asyncio.get_running_loop()
        fine_wait_s = 0.0 if precise_timers(loop) else FINE_WAIT_S
        period = self.period_s
        deadline = time.monotonic() + period
        done: asyncio.Future[None] = loop.create_future()
        handle: asyncio.TimerHandle | None = None

        def fire() -> None:
            nonlocal deadline, handle
            if done.done():
                return
            if stop.is_set():
                done.set_result(None)
                return
            try:
                remaining = deadline - time.monotonic()
                if remaining > SLEEP_MIN_S:  # a few µs early is not worth a wake-up
                    time.sleep(remaining)
                woke = time.monotonic()
                if self.phase is not None:
                    self.phase.wait_for_sample(deadline + PHASE_WAIT_MAX * period)
                deadline = self._one_tick(deadline, woke)
            except Exception as exc:  # the awaiting task raises it, as the loop did before 0.6
                done.set_exception(exc)
                return
            handle = loop.call_at(deadline - fine_wait_s, fire)

        handle = loop.call_at(deadline - fine_wait_s, fire)
        self._running = True
        try:
            await done
        finally:
            self._running = False
            self._release_after_tick()
            if handle is not None:
                handle.cancel()

    def _one_tick(self, deadline: float, woke: float) -> float:
        """The tick due at ``deadline``, woken at ``woke`` (the lateness is the wake-up's: a
        wait for a late sample is counted by the phase, not here), and its bookkeeping;
        returns the next deadline."""
        start = time.monotonic()
        lateness = woke - deadline
        self.ticks += 1
        self.last_lateness_s = lateness
        self.max_lateness_s = max(self.max_lateness_s, lateness)
        self._tick(start, lateness)
        end = time.monotonic()
        self.last_compute_s = end - start
        deadline, overran = self.next_deadline(deadline, end)
        self.overruns += overran
        self._collect_garbage(end, deadline)
        if self._watchdog is not None and end - self._last_watchdog > self._watchdog_s / 2:
            self._watchdog()
            self._last_watchdog = end
        self._after(end)
        if self._after_tick:
            self._release_after_tick()
        return deadline

    def next_deadline(self, deadline_s: float, end_s: float) -> tuple[float, bool]:
        """The deadline after the tick due at ``deadline_s`` that ended at ``end_s``, and
        whether it overran: a period on, moved by the stream's phase, and past the periods
        the tick overran into (skipped, never a burst)."""
        period = self.period_s
        nxt = deadline_s + period
        if self.phase is not None:
            nxt += self.phase.correction(deadline_s)
        overran = end_s > nxt
        if overran:
            nxt += math.ceil((end_s - nxt) / period) * period
        return nxt, overran

    def _collect_garbage(self, now: float, next_deadline: float) -> None:
        """Young generations every second, all of them every minute, only with slack."""
        if next_deadline - now < min(GC_SLACK_S, GC_SLACK_PERIODS * self.period_s):
            return
        if now - self._last_full_gc > 60.0:
            generation = 2
            self._last_full_gc = now
        elif now - self._last_gc > 1.0:
            generation = 1
        else:
            return
        self._last_gc = now
        t0 = time.monotonic()
        gc.collect(generation)
        self.gc_max_s = max(self.gc_max_s, time.monotonic() - t0)
