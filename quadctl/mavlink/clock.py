"""Telemetry time stamps (the autopilot's time_boot_ms) placed on our monotonic clock.

The controller needs each sample's measurement time on the clock its ticks run on.
Arrival times carry the transport's jitter and, worse, the moment we happened to read
the socket (up to ~2 ms late while the loop waits for or runs a tick); stamps are
exact in spacing but on another clock, in whole (floored) milliseconds.

The offset between the clocks is tracked as a leaky minimum of (arrival − stamp): it
drops at once to any lower value (nothing arrives before it was sent) and rises no
faster than the clocks' measured skew plus ``max_drift`` (a crystal drifts ~50 ppm;
1000 ppm is 20 times that), so a late read or a slow packet cannot drag it up. The skew
is the slope of the lowest lag of each ``SKEW_WINDOW_S`` window: a crystal's is ppm, but a
simulator's clock runs as fast as its machine lets it. PX4 SITL's lockstep clock (SIH)
fell 150 ms behind ours in 40 s on a busy 2-core machine (~4000 ppm): with the rise held
to 1000 ppm every sample was then taken for 150 ms old, carried forward by that much, and
the controller diverged. The offset is then the clock offset plus
the quickest delivery, plus up to a millisecond of the stamps' rounding.

A sample's time is its arrival, but no later than its stamp allows: min(arrival,
stamp + offset + 1 ms). Read promptly, that is the arrival, good to the transport's
jitter; read late, the stamp bounds the error to the millisecond of its rounding.
An offset that jumps by more than ``restart_s`` (the autopilot rebooted, or its uint32
ms counter wrapped) starts the estimate afresh.
"""

from __future__ import annotations

STAMP_RESOLUTION_S = 0.001  # time_boot_ms
SKEW_WINDOW_S = 2.0  # the lowest lag of each window of arrivals this long gives the skew
SKEW_MAX = 0.05  # |skew| beyond 5 % is not a clock: the estimate is held within it


class StampClock:
    def __init__(self, max_drift: float = 1e-3, restart_s: float = 0.5) -> None:
        self.max_drift = max_drift
        self.restart_s = restart_s
        self.offset_s: float | None = None  # our clock minus the autopilot's, as estimated
        self._last_arrival_s = 0.0
        self.restarts = 0
        self.skew = 0.0  # d(our clock − theirs)/dt as measured, s/s (positive: theirs slow)
        self._window: tuple[float, float] | None = None  # (start arrival, lowest lag) now
        self._last_window: tuple[float, float] | None = None  # the finished one before it

    def to_local(self, stamp_s: float, arrival_s: float) -> float:
        """The sample's measurement time on our clock (call once per sample, on arrival)."""
        lag = arrival_s - stamp_s
        offset = self.offset_s
        if offset is None or abs(lag - offset) > self.restart_s:
            if offset is not None:
                self.restarts += 1
                self.skew, self._last_window = 0.0, None
            offset = lag
            self._window = (arrival_s, lag)
        else:
            rise = max(self.skew, 0.0) + self.max_drift
            allowed = offset + rise * max(arrival_s - self._last_arrival_s, 0.0)
            offset = min(lag, allowed)
        self.offset_s = offset
        self._track_skew(arrival_s, lag)
        self._last_arrival_s = arrival_s
        return min(arrival_s, stamp_s + self.offset_s + STAMP_RESOLUTION_S)

    def _track_skew(self, arrival_s: float, lag: float) -> None:
        assert self._window is not None
        start, low = self._window
        if arrival_s - start < SKEW_WINDOW_S:
            self._window = (start, min(low, lag))
            return
        if self._last_window is not None:
            (t0, low0), (t1, low1) = self._last_window, (start, low)
            slope = (low1 - low0) / (t1 - t0)
            self.skew = max(-SKEW_MAX, min(SKEW_MAX, slope))
        # Their clock slow, the lag rises: the window's lowest lag came at its start, and
        # carried to now along the skew it is where the offset should be (never above this
        # sample's own lag): an offset left behind catches up at once.
        if self.skew > 0 and self.offset_s is not None:
            caught_up = low + self.skew * (arrival_s - start)
            self.offset_s = max(self.offset_s, min(caught_up, lag))
        self._last_window = (start, low)
        self._window = (arrival_s, lag)
