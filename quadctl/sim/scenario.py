"""Closed-loop flights in process: controller and plant in one thread, faster than real time.

The controller ticks at the loop rate; between ticks the plant integrates at its own
rate with the motor pulse widths held (the same eq. 82 round trip a real ESC sees).
By default each tick measures the plant exactly; with ``LinkTiming`` the controller sees
telemetry as a MAVLink link delivers it: sampled on the autopilot's clock, late, and out
of step with the loop.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from quadctl.core.allocation import Mixer
from quadctl.core.attitude_target import attitude_target
from quadctl.core.control.controller import Controller, baseline_controller, ndo_controller
from quadctl.core.params import VehicleParams
from quadctl.core.trajectory import Trajectory, paper_circle
from quadctl.core.types import SampleTimes, VehicleState
from quadctl.mavlink.clock import StampClock
from quadctl.settings import Config
from quadctl.sim.disturbance import Disturbance, PaperGust
from quadctl.sim.inner_loop import InnerLoop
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


@dataclass(frozen=True)
class LinkTiming:
    """Telemetry timing of a real link, for in-process flights.

    The autopilot sends ATTITUDE and LOCAL_POSITION_NED at ``rate_hz`` from its own main
    loop (``autopilot_loop_hz``; ArduCopter's default is 400 Hz), so a message goes out
    on the first loop tick at or after it is due: at 250 Hz from a 400 Hz loop the
    intervals are 2.5 and 5 ms, averaging 4. The autopilot's clock also runs
    ``clock_error`` fast against ours, so the samples' phase drifts through our ticks:
    some ticks see no new sample and others two. Each sample arrives after a delay drawn
    from [0, ``max_latency_s``] (in order, as on a serial line) and carries its time in
    whole milliseconds, as time_boot_ms does.

    The daemon reads a sample up to ``max_read_delay_s`` after it arrives (while a tick
    runs the socket waits).

    ``times`` is what the controller is told of when the samples were measured:
    "mapped", the stamps placed on our clock from the read times by a ``StampClock``, as
    the daemon does; "exact", the true times; "none", nothing, so every tick counts as a
    new sample (to show what the times are for).
    """

    rate_hz: float = 250.0
    autopilot_loop_hz: float = 400.0
    clock_error: float = 50e-6
    max_latency_s: float = 0.002
    max_read_delay_s: float = 0.0005
    seed: int = 0
    times: str = "mapped"


class TelemetryStream:
    """One telemetry stream: (read s, time_boot s, measured s, state) samples on their way.

    ``latest_read_s`` is when the newest sample in use was read, and ``reads_s`` the read
    times of the last second (what the daemon's age and rate checks look at)."""

    def __init__(self, timing: LinkTiming, phase_s: float, rng: np.random.Generator) -> None:
        self.timing = timing
        self.period_s = 1.0 / timing.rate_hz
        self.loop_s = 1.0 / timing.autopilot_loop_hz
        self.phase_s = phase_s
        self.next_due_s = phase_s  # on the autopilot's clock
        self.sent = 0
        self.rng = rng
        self.in_flight: deque[tuple[float, float, float, VehicleState]] = deque()
        self.last_arrival_s = 0.0
        self.clock = StampClock()
        self.latest: tuple[float, VehicleState] | None = None
        self.latest_read_s = -math.inf
        self.reads_s: deque[float] = deque()

    def due(self, t_s: float) -> bool:
        return t_s * (1.0 + self.timing.clock_error) >= self.next_due_s

    def sample(self, t_s: float, state: VehicleState, delay: bool = True) -> None:
        t_boot_s = t_s * (1.0 + self.timing.clock_error)
        self.sent += 1
        # The next one goes out on the first autopilot loop tick at or after it is due.
        due = self.phase_s + self.sent * self.period_s
        self.next_due_s = math.ceil(due / self.loop_s - 1e-9) * self.loop_s
        late_s = self.rng.uniform(0.0, self.timing.max_latency_s) if delay else 0.0
        arrival = max(self.last_arrival_s, t_s + late_s)
        self.last_arrival_s = arrival
        read = arrival + (self.rng.uniform(0.0, self.timing.max_read_delay_s) if delay else 0.0)
        self.in_flight.append((read, math.floor(t_boot_s * 1000.0) / 1000.0, t_s, state))

    def receive(self, t_s: float) -> tuple[float, VehicleState]:
        """The latest sample read by ``t_s`` (every one is by the tick after it arrived),
        and its time as ``times`` says."""
        while self.in_flight and self.in_flight[0][0] <= t_s:
            read, stamp, measured_s, state = self.in_flight.popleft()
            mapped = self.clock.to_local(stamp, read)
            self.latest = (measured_s if self.timing.times == "exact" else mapped, state)
            self.latest_read_s = read
            self.reads_s.append(read)
        while self.reads_s and self.reads_s[0] <= t_s - 1.0:
            self.reads_s.popleft()
        assert self.latest is not None, "a stream's first sample is taken before the first tick"
        return self.latest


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
    link: LinkTiming | None = None,
    inner: InnerLoop | None = None,
    lead_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
    noise_seed: int = 0,
    velocity_bias_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> FlightRecord:
    """Fly ``trajectory`` for ``duration_s`` with the controller ticking at ``rate_hz``.

    With ``link``, the controller gets the latest telemetry that has arrived and the
    samples' times; the record holds the plant's true state either way. With ``inner``,
    the controller's output is an attitude target that the autopilot's loops fly (at
    their own rate, on the plant's true attitude and rates, as from its IMU), sent with
    the profile's attitude ``lead_s`` (``core.attitude_target``). ``noise``: standard
    deviations of what the controller is told (position m, velocity 2× that in m/s, Euler
    angles rad, their rates rad/s), as the simulated peer's ``--noise-*``.
    ``velocity_bias_m_s``: a constant error of the velocity it is told (world frame), as
    ArduCopter SITL's estimate has in wind.
    """
    rng_noise = np.random.default_rng(noise_seed)

    def sense(s: VehicleState) -> VehicleState:
        b = velocity_bias_m_s
        if b != (0.0, 0.0, 0.0):
            v = s.vel_m_s
            s = VehicleState(s.pos_m, (v[0] + b[0], v[1] + b[1], v[2] + b[2]), s.euler_rad,
                             s.euler_rate_rad_s)  # fmt: skip
        if noise == (0.0, 0.0, 0.0):
            return s
        n_pos, n_att, n_rate = noise
        g = rng_noise.standard_normal(12)
        return VehicleState(
            tuple(v + n_pos * g[i] for i, v in enumerate(s.pos_m)),
            tuple(v + 2 * n_pos * g[3 + i] for i, v in enumerate(s.vel_m_s)),
            tuple(v + n_att * g[6 + i] for i, v in enumerate(s.euler_rad)),
            tuple(v + n_rate * g[9 + i] for i, v in enumerate(s.euler_rate_rad_s)),
        )

    dt = 1.0 / rate_hz
    n = round(duration_s * rate_hz)
    rows: dict[str, list[object]] = {k: [] for k in FlightRecord.__dataclass_fields__}
    t0 = plant.t_s
    truth_model = disturbance if disturbance is not None else plant.disturbance
    streams: tuple[TelemetryStream, TelemetryStream] | None = None
    timed = link is not None and link.times != "none"
    if link is not None:
        rng = np.random.default_rng(link.seed)
        # Position half a period after attitude: the two streams are not in step either.
        streams = (TelemetryStream(link, 0.5 / link.rate_hz, rng), TelemetryStream(link, 0.0, rng))
        for stream in streams:  # the flight starts with telemetry in hand
            stream.sample(0.0, sense(plant.measure()), delay=False)
    inner_clock_s = 1.0 / inner.gains.loop_hz if inner is not None else 0.0  # runs at once
    for k in range(n):
        t = k * dt
        state = plant.measure()
        ref = trajectory.sample(t)
        if streams is None:
            out = controller.step(sense(state), ref, dt)
        else:
            (t_pos, pos), (t_att, att) = streams[0].receive(t), streams[1].receive(t)
            seen = VehicleState(pos.pos_m, pos.vel_m_s, att.euler_rad, att.euler_rate_rad_s)
            out = controller.step(seen, ref, dt, SampleTimes(t, t_pos, t_att) if timed else None)
        target = None
        if inner is None:
            plant.command_pwm(out.pwm_us)
        else:
            target = attitude_target(out, inner.throttle_map, inner.mixer.pwm, lead_s)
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
        if streams is None and target is None:
            plant.advance(dt)
            continue
        for _ in range(max(1, round(dt / plant.step_s))):
            if inner is not None and target is not None:
                inner_clock_s += plant.step_s
                if inner_clock_s >= 1.0 / inner.gains.loop_hz - 1e-12:
                    truth = plant.truth()
                    plant.command_pwm(
                        inner.step(inner_clock_s, truth.quat, truth.rate_body_rad_s, target,
                                   truth.on_ground and target.throttle <= 0.0)
                    )  # fmt: skip
                    inner_clock_s = 0.0
            plant.advance(plant.step_s)
            if streams is None:
                continue
            t_plant = plant.t_s - t0
            for stream in streams:
                if stream.due(t_plant):
                    stream.sample(t_plant, sense(plant.measure()))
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
    link: LinkTiming | None = None,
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
    return fly(controller, plant, traj, duration_s, rate_hz or config.loop.rate_hz, link=link)
