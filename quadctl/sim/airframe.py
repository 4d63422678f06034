"""How the simulated vehicle moves: the airframe under the simulated autopilot.

The plant (quaternion rigid body, its motors and the mixer's thrust per pulse width), the
wind and the paper's gust it flies in, its battery, and the ground truth it can write. It
knows no MAVLink message and no autopilot's rules: ``peer.SimulatedAutopilot`` decides
what pulse widths reach the ESCs (its outputs, its own attitude loops) and says what the
autopilot would say; this moves the vehicle under them.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from quadctl.core.allocation import Mixer
from quadctl.core.vec import Vec3
from quadctl.mavlink.codec import ned_to_up
from quadctl.settings import Config
from quadctl.sim.disturbance import Combined, Disturbance, PaperGust, Turbulence, Wind
from quadctl.sim.plant import Plant

TRUTH_PERIOD_S = 0.01  # the ground truth log's rate: 100 Hz


class TruthLog:
    """Optional ground truth at 100 Hz in an MCAP file (JSON channel ``/sim/truth``)."""

    def __init__(self, path: Path) -> None:
        from mcap.writer import CompressionType, Writer

        self._file = path.open("wb")
        self._writer = Writer(self._file, chunk_size=64 * 1024, compression=CompressionType.NONE)
        self._writer.start(profile="", library="quadctl-sim")
        schema = self._writer.register_schema(
            name="quadctl.SimTruth",
            encoding="jsonschema",
            data=json.dumps({"type": "object", "title": "quadctl.SimTruth"}).encode(),
        )
        self._channel = self._writer.register_channel(
            topic="/sim/truth", message_encoding="json", schema_id=schema
        )

    def write(self, t_ns: int, record: dict[str, Any]) -> None:
        self._writer.add_message(
            self._channel, log_time=t_ns, data=json.dumps(record).encode(), publish_time=t_ns
        )

    def close(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()


class Airframe:
    """The plant in its air, with a battery. ``step`` moves it under the ESCs' pulse widths."""

    def __init__(
        self,
        config: Config,
        *,
        start_pos_m: Vec3,
        paper_gust: bool,
        battery_capacity_mah: float,
        battery_start_fraction: float,
        seed: int,
        truth_mcap: Path | None = None,
    ) -> None:
        self.mixer = Mixer(config.vehicle)
        self.seed = seed
        self.wind = Wind((0.0, 0.0, 0.0), config.sim.drag_n_per_m_s, config.vehicle.mass_kg)
        disturbance: Disturbance = self.wind
        if paper_gust:
            disturbance = Combined([self.wind, PaperGust()])
        self.plant = Plant(config.vehicle, config.sim, disturbance, self.mixer)
        self.plant.reset(pos_m=start_pos_m)
        self.battery_capacity_mah = battery_capacity_mah
        self.battery_used_mah = (1.0 - battery_start_fraction) * battery_capacity_mah
        self.current_a = 0.0
        self._truth = TruthLog(truth_mcap) if truth_mcap else None
        self._next_truth_s = 0.0

    def set_wind(self, speed_m_s: float, from_deg: float, turbulence_m_s: float) -> None:
        """SITL's SIM_WIND_SPD / SIM_WIND_DIR (blowing from; 0 = from the north) /
        SIM_WIND_TURB."""
        direction = math.radians(from_deg)
        ned = (-speed_m_s * math.cos(direction), -speed_m_s * math.sin(direction), 0.0)
        self.wind.mean_m_s = ned_to_up(ned)
        sigma = turbulence_m_s
        if sigma > 0:
            if self.wind.turbulence is None or self.wind.turbulence.sigma_m_s[0] != sigma:
                self.wind.turbulence = Turbulence(
                    (sigma, sigma, 0.5 * sigma), airspeed_m_s=max(speed_m_s, 1.0), seed=self.seed
                )
        else:
            self.wind.turbulence = None

    def step(self, esc_pwm_us: tuple[float, ...], dt_s: float) -> None:
        """``dt_s`` of flight with these pulse widths on the ESCs of motors 1..4."""
        self.plant.command_pwm(esc_pwm_us)  # type: ignore[arg-type]
        self.plant.advance(dt_s)
        thrust = sum(self.plant.truth().motor_thrust_n)
        # Battery: ~1.2 A per newton of thrust plus 0.5 A of avionics (a 3S S500 hovers near 16 A).
        self.current_a = 0.5 + 1.2 * thrust
        self.battery_used_mah += self.current_a * dt_s / 3.6

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.battery_used_mah / self.battery_capacity_mah)

    def battery_voltage_v(self) -> float:
        # 3S: 12.6 V full, 9.9 V empty, less the internal resistance's drop
        return 3 * (3.3 + 0.9 * self.battery_remaining) - 0.01 * self.current_a

    def truth_due(self, now_s: float) -> bool:
        """Whether the ground truth log (if there is one) wants a record now (TRUTH_PERIOD_S)."""
        return self._truth is not None and now_s >= self._next_truth_s

    def record_truth(self, now_s: float, servo_us: list[int], armed: bool) -> None:
        """The ground truth to its log (``truth_due`` said when)."""
        if self._truth is None:
            return
        self._next_truth_s = now_s + TRUTH_PERIOD_S
        t = self.plant.truth()
        self._truth.write(
            time.time_ns(),
            {
                "t_s": t.t_s,
                "pos_m": t.pos_m,
                "vel_m_s": t.vel_m_s,
                "quat_wxyz": t.quat,
                "rate_body_rad_s": t.rate_body_rad_s,
                "motor_thrust_n": t.motor_thrust_n,
                "servo_us": servo_us,
                "armed": armed,
                "on_ground": t.on_ground,
            },
        )

    def close(self) -> None:
        if self._truth is not None:
            self._truth.close()
            self._truth = None
