"""What both simulated autopilots' rules share: an automatic disarm's verdict and the
arrivals of a companion's setpoint stream (PX4's OFFBOARD rules, ArduPilot's guided
timeout)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Disarm:
    """An automatic disarm: the STATUSTEXT the autopilot sends (None: it sends none) and why."""

    text: str | None
    method: str


@dataclass
class SetpointArrivals:
    """When the companion's last setpoints arrived (monotonic s), the last eight."""

    times_s: list[float] = field(default_factory=list)

    def received(self, now_s: float) -> None:
        self.times_s.append(now_s)
        del self.times_s[:-8]

    def last_s(self) -> float | None:
        return self.times_s[-1] if self.times_s else None

    def streaming(self, now_s: float, loss_s: float, min_rate_hz: float) -> bool:
        """A setpoint within ``loss_s`` and the last ones at ``min_rate_hz`` at least."""
        if len(self.times_s) < 2 or now_s - self.times_s[-1] > loss_s:
            return False
        span = self.times_s[-1] - self.times_s[0]
        return span > 0 and (len(self.times_s) - 1) / span >= min_rate_hz

    def lost(self, now_s: float, loss_s: float) -> bool:
        last = self.last_s()
        return last is None or now_s - last > loss_s
