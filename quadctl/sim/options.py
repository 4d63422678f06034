"""The simulated autopilot's options (``quadctl sim``'s, and the tests'): one place for their
defaults, light to import (the CLI's parser reads them for its own)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from quadctl.core.vec import Vec3


@dataclass
class PeerOptions:
    endpoints: list[str]
    system_id: int = 1
    component_id: int = 1
    ekf_settle_s: float = 1.0  # pre-arm refuses until this long after start
    refuse_disarmed_motors: bool = False
    wind_speed_m_s: float = 0.0
    wind_dir_deg: float = 0.0  # direction the wind comes from, like SIM_WIND_DIR
    turbulence_m_s: float = 0.0
    noise_pos_m: float = 0.0
    noise_att_rad: float = 0.0
    noise_rate_rad_s: float = 0.0
    latency_s: float = 0.0
    seed: int = 0
    signing_key: bytes | None = None
    truth_mcap: Path | None = None
    start_pos_m: Vec3 = (0.0, 0.0, 0.0)
    battery_capacity_mah: float = 2200.0
    battery_start_fraction: float = 1.0
    paper_gust: bool = False  # add the paper's Sec. VII gust to the wind
    # a .parm (ArduPilot) or QGroundControl .params (PX4) loaded over the defaults at start
    param_file: Path | None = None
    esc_outputs: tuple[int, ...] = (1, 2, 3, 4)  # servo output wired to motor 1..4's ESC
    autopilot: str = "ardupilot"  # personality: "ardupilot" (ArduCopter) or "px4"
    # ArduPilot: quadctl_failover.lua is on the SD card (it runs if SCR_ENABLE is 1 at boot)
    failover_script: bool = True
