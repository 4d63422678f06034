"""Telemetry time stamps (the autopilot's time_boot_ms) placed on our monotonic clock.

The controller needs each sample's measurement time on the clock its ticks run on.
Arrival times carry the transport's jitter and, worse, the moment we happened to read
the socket (up to ~2 ms late while the loop waits for or runs a tick); stamps are
exact in spacing but on another clock, in whole (floored) milliseconds.

The offset between the clocks is tracked as a leaky minimum of (arrival − stamp): it
drops at once to any lower value (nothing arrives before it was sent) and rises no
faster than ``max_drift`` (a crystal drifts ~50 ppm; 1000 ppm is 20 times that), so a
late read or a slow packet cannot drag it up. The offset is then the clock offset plus
the quickest delivery, plus up to a millisecond of the stamps' rounding.

A sample's time is its arrival, but no later than its stamp allows: min(arrival,
stamp + offset + 1 ms). Read promptly, that is the arrival, good to the transport's
jitter; read late, the stamp bounds the error to the millisecond of its rounding.
An offset that jumps by more than ``restart_s`` (the autopilot rebooted, or its uint32
ms counter wrapped) starts the estimate afresh.
"""

from __future__ import annotations

STAMP_RESOLUTION_S = 0.001  # time_boot_ms


class StampClock:
    def __init__(self, max_drift: float = 1e-3, restart_s: float = 0.5) -> None:
        self.max_drift = max_drift
        self.restart_s = restart_s
        self.offset_s: float | None = None  # our clock minus the autopilot's, as estimated
        self._last_arrival_s = 0.0
        self.restarts = 0

    def to_local(self, stamp_s: float, arrival_s: float) -> float:
        """The sample's measurement time on our clock (call once per sample, on arrival)."""
        lag = arrival_s - stamp_s
        offset = self.offset_s
        if offset is None or abs(lag - offset) > self.restart_s:
            if offset is not None:
                self.restarts += 1
            offset = lag
        else:
            allowed = offset + self.max_drift * max(arrival_s - self._last_arrival_s, 0.0)
            offset = min(lag, allowed)
        self.offset_s = offset
        self._last_arrival_s = arrival_s
        return min(arrival_s, stamp_s + offset + STAMP_RESOLUTION_S)
