"""Output profiles: what one autopilot accepts as motor commands.

``ardupilot-passthrough``: the paper's per-motor pulse widths in RC_CHANNELS_OVERRIDE on
the configured channels; ArduPilot passes them straight to outputs whose SERVOn_FUNCTION
is RCINn (51–66), bypassing its mixer. It accepts overrides only from SYSID_MYGCS
(default 255), so the link must use that system id; channels we do not drive carry
UINT16_MAX ("leave alone"), never 0 (0 releases a channel back to the RC receiver).

``none``: sends nothing (dry runs).

A later profile (PX4 attitude target) fits the same contract.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

UINT16_MAX = 65535
RC_OVERRIDE_CHANNELS = 18  # MAVLink 2 RC_CHANNELS_OVERRIDE carries 18 channels


class OutputProfile(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def system_id(self) -> int:
        """The system id the link must send as, for this autopilot to listen."""
        ...

    def motor_messages(
        self, pwm_us: tuple[float, ...], target_system: int, target_component: int
    ) -> list[Any]:
        """Messages that command these per-motor pulse widths (µs, motor order)."""
        ...

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        """Messages that put every motor at its minimum (never a release to RC)."""
        ...


@dataclass(frozen=True)
class ArduPilotPassthrough:
    channels: tuple[int, ...]  # 1-based RC channel of each motor
    pwm_min_us: float
    pwm_max_us: float
    system_id: int = 255
    name: str = "ardupilot-passthrough"

    def __post_init__(self) -> None:
        if len(set(self.channels)) != len(self.channels) or not all(
            1 <= c <= RC_OVERRIDE_CHANNELS for c in self.channels
        ):
            raise ValueError(f"override channels must be distinct in 1..18, got {self.channels}")

    def _message(self, values: list[int], target_system: int, target_component: int) -> Any:
        raw = [UINT16_MAX] * RC_OVERRIDE_CHANNELS
        for ch, v in zip(self.channels, values, strict=True):
            raw[ch - 1] = v
        return mavlink2.MAVLink_rc_channels_override_message(target_system, target_component, *raw)

    def motor_messages(
        self, pwm_us: tuple[float, ...], target_system: int, target_component: int
    ) -> list[Any]:
        lo, hi = self.pwm_min_us, self.pwm_max_us
        # Rounded to whole µs (the field is uint16) and clamped: nothing above pwm_max leaves here.
        values = [round(min(max(p, lo), hi)) for p in pwm_us]
        return [self._message(values, target_system, target_component)]

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        values = [round(self.pwm_min_us)] * len(self.channels)
        return [self._message(values, target_system, target_component)]


@dataclass(frozen=True)
class NoOutput:
    """Dry run: compute everything, command nothing."""

    system_id: int = 255
    name: str = "none"

    def motor_messages(
        self, pwm_us: tuple[float, ...], target_system: int, target_component: int
    ) -> list[Any]:
        return []

    def stop_messages(self, target_system: int, target_component: int) -> list[Any]:
        return []
