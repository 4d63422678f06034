"""Closed-loop flights in process: controller and plant in one thread, faster than real time.

The controller ticks at the loop rate; between ticks the plant integrates at its own
rate with the motor pulse widths held (the same eq. 82 round trip a real ESC sees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from quadctl.core.allocation import Mixer
from quadctl.core.control.controller import Controller, baseline_controller, ndo_controller
from quadctl.core.params import Config, VehicleParams
from quadctl.core.trajectory import Trajectory, paper_circle
from quadctl.sim.disturbance import Disturbance, PaperGust
from quadctl.sim.plant import Plant


@dataclass
class FlightRecord:
    """Per-tick arrays of one flight (N ticks). Vectors are (N, 3), motors (N, 4)."""

    t_s: np.ndarray
    pos_m: np.ndarray
    pos_ref_m: np.ndarray
    euler_rad: np.ndarray
    att_ref_rad: np.ndarray
    dist_pos_est: np.ndarray  # d̂_p, m/s²
    dist_pos_true: np.ndarray  # d_p applied by the plant's disturbance model, m/s²
    dist_att_est: np.ndarray  # d̂_Θ, rad/s²
    dist_att_true: np.ndarray
    thrust_n: np.ndarray  # (N,) applied U1
    torque_n_m: np.ndarray  # applied τ
    motor_thrust_n: np.ndarray
    pwm_us: np.ndarray
    saturated: np.ndarray  # (N,) bool: some limit acted in the mixer
    motors_at_limit: np.ndarray  # (N,) int
    tilt_clamped: np.ndarray  # (N,) bool


def mismatched(vehicle: VehicleParams, mass_factor: float, inertia_factor: float) -> VehicleParams:
    """The same vehicle with mass and inertia scaled (plant/controller mismatch)."""
    return replace(
        vehicle,
        mass_kg=vehicle.mass_kg * mass_factor,
        inertia_kg_m2=tuple(i * inertia_factor for i in vehicle.inertia_kg_m2),  # type: ignore[arg-type]
    )


def fly(
    controller: Controller,
    plant: Plant,
    trajectory: Trajectory,
    duration_s: float,
    rate_hz: float,
    disturbance: Disturbance | None = None,
) -> FlightRecord:
    """Fly ``trajectory`` for ``duration_s`` with the controller ticking at ``rate_hz``."""
    dt = 1.0 / rate_hz
    n = round(duration_s * rate_hz)
    rows: dict[str, list[object]] = {k: [] for k in FlightRecord.__dataclass_fields__}
    t0 = plant.t_s
    truth_model = disturbance if disturbance is not None else plant.disturbance
    for k in range(n):
        t = k * dt
        state = plant.measure()
        ref = trajectory.sample(t)
        out = controller.step(state, ref, dt)
        plant.command_pwm(out.pwm_us)
        d_pos, d_att = truth_model.accel(t0 + t, state.vel_m_s)
        rows["t_s"].append(t)
        rows["pos_m"].append(state.pos_m)
        rows["pos_ref_m"].append(ref.pos_m)
        rows["euler_rad"].append(state.euler_rad)
        rows["att_ref_rad"].append(out.att_ref_rad)
        rows["dist_pos_est"].append(out.dist_pos_m_s2)
        rows["dist_pos_true"].append(d_pos)
        rows["dist_att_est"].append(out.dist_att_rad_s2)
        rows["dist_att_true"].append(d_att)
        rows["thrust_n"].append(out.thrust_n)
        rows["torque_n_m"].append(out.torque_n_m)
        rows["motor_thrust_n"].append(out.motor_thrust_n)
        rows["pwm_us"].append(out.pwm_us)
        rows["saturated"].append(out.saturation.any)
        rows["motors_at_limit"].append(out.saturation.motors_at_limit)
        rows["tilt_clamped"].append(out.tilt_clamped)
        plant.advance(dt)
    return FlightRecord(**{k: np.asarray(v) for k, v in rows.items()})


@dataclass(frozen=True)
class Metrics:
    rms_pos_err_m: float
    max_pos_err_m: float
    rms_pos_err_axis_m: tuple[float, float, float]
    rms_att_err_deg: float
    rms_dist_pos_err_m_s2: float  # ‖d̂_p − d_p‖ RMS
    rms_dist_att_err_rad_s2: float
    saturated_fraction: float  # ticks where the mixer had to give something up
    pwm_min_us: float
    pwm_max_us: float
    pwm_step_std_us: float  # std of tick-to-tick PWM change: command smoothness


def metrics(rec: FlightRecord, t_from_s: float = 10.0, t_to_s: float = math.inf) -> Metrics:
    """Tracking and actuation metrics over ticks with t ∈ [t_from, t_to]."""
    sel = (rec.t_s >= t_from_s) & (rec.t_s <= t_to_s)
    if not sel.any():
        raise ValueError(f"no ticks in [{t_from_s}, {t_to_s}] s")
    err = rec.pos_ref_m[sel] - rec.pos_m[sel]
    dist = np.linalg.norm(err, axis=1)
    att_err = rec.att_ref_rad[sel] - rec.euler_rad[sel]
    att_err[:, 2] = np.remainder(att_err[:, 2] + np.pi, 2 * np.pi) - np.pi
    dpe = np.linalg.norm(rec.dist_pos_est[sel] - rec.dist_pos_true[sel], axis=1)
    dae = np.linalg.norm(rec.dist_att_est[sel] - rec.dist_att_true[sel], axis=1)
    pwm = rec.pwm_us[sel]
    return Metrics(
        rms_pos_err_m=float(np.sqrt(np.mean(dist**2))),
        max_pos_err_m=float(dist.max()),
        rms_pos_err_axis_m=tuple(float(v) for v in np.sqrt(np.mean(err**2, axis=0))),  # type: ignore[arg-type]
        rms_att_err_deg=float(np.degrees(np.sqrt(np.mean(np.sum(att_err**2, axis=1))))),
        rms_dist_pos_err_m_s2=float(np.sqrt(np.mean(dpe**2))),
        rms_dist_att_err_rad_s2=float(np.sqrt(np.mean(dae**2))),
        saturated_fraction=float(np.mean(rec.saturated[sel])),
        pwm_min_us=float(pwm.min()),
        pwm_max_us=float(pwm.max()),
        pwm_step_std_us=float(np.std(np.diff(pwm, axis=0))) if len(pwm) > 1 else 0.0,
    )


def paper_scenario(
    config: Config,
    kind: str,
    duration_s: float = 40.0,
    rate_hz: float | None = None,
    mass_factor: float = 1.0,
    inertia_factor: float = 1.0,
) -> FlightRecord:
    """Sec. VII: the eq. 84 circle under the paper's gust, from hover at its start point.

    ``kind`` is "ndo" (the paper's scheme) or "baseline" (no observer, no switching).
    The plant's mass and inertia are the config's times the given factors.
    """
    factories = {"ndo": ndo_controller, "baseline": baseline_controller}
    if kind not in factories:
        raise ValueError(f"controller kind must be one of {sorted(factories)}, got {kind!r}")
    vehicle = config.vehicle
    mixer = Mixer(vehicle)
    controller = factories[kind](vehicle, config.gains, mixer)
    plant_vehicle = mismatched(vehicle, mass_factor, inertia_factor)
    gust = PaperGust()
    plant = Plant(plant_vehicle, config.sim, gust, Mixer(plant_vehicle))
    traj = paper_circle()
    start = traj.sample(0.0)
    plant.reset(pos_m=start.pos_m, hover=True)
    controller.reset(plant.measure())
    return fly(controller, plant, traj, duration_s, rate_hz or config.loop.rate_hz)
