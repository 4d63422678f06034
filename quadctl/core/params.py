"""Vehicle, gain and loop parameters: frozen, validated by ``quadctl.config``, units in names.

Every field says its unit and where its value comes from. The defaults in
``config/s500.yaml`` are the paper's where it gives them and marked placeholders
where its Tables 1 and 2 were lost in the text.
"""

from __future__ import annotations

from dataclasses import dataclass

from quadctl.core.vec import Vec3


@dataclass(frozen=True)
class MotorSpec:
    """One rotor: where it sits, which way it turns, which autopilot output drives it."""

    x_m: float  # position along body x (forward), m
    y_m: float  # position along body y (left), m
    spin: int  # +1: turns counter-clockwise seen from above (rotor ω along +z body); −1: clockwise
    output_channel: int  # 1-based RC/servo channel that carries this motor's pulse width


@dataclass(frozen=True)
class PwmPolynomial:
    """Eq. 82: pulse width (µs) = a2 f² + a1 f + a0, f the motor's thrust in N."""

    a2_us_per_n2: float  # paper: −13.0701
    a1_us_per_n: float  # paper: 227.6249
    a0_us: float  # paper: 1036.3


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float  # placeholder 1.3 (paper's Table 1 lost)
    inertia_kg_m2: Vec3  # diagonal (Ix, Iy, Iz); placeholder (0.0115, 0.0115, 0.021)
    arm_length_m: float  # h, paper Sec. VII: 0.225
    rotor_inertia_kg_m2: float  # J_r, paper Sec. VII: 3.357e−5
    thrust_factor_n_s2: float  # b in f = b ω², N/(rad/s)²; placeholder 1e−5 (gyroscopic term only)
    reaction_torque_slope_n_per_n_m: float  # eq. 83: f = slope·τ + offset; slope 72.17
    reaction_torque_offset_n: float  # eq. 83 offset, −0.047 N (cancels in the yaw sum)
    pwm: PwmPolynomial  # eq. 82
    pwm_min_us: float  # pulse width that stops a motor (sent on stop and disarm)
    pwm_max_us: float  # highest pulse width ever sent; sets the thrust ceiling
    gravity_m_s2: float  # paper Sec. VII: 9.81
    frame: str  # "plus", "x" or "custom": the preset the motor list came from
    motors: tuple[MotorSpec, ...]  # exactly four
    # First-order lag of a motor's thrust behind its command (ESC and rotor spin-up), s, as
    # the controller's observers assume it (0: instant, the paper's model). Identified on
    # the vehicle; ``sim.motor_time_constant_s`` is the simulated plant's own.
    motor_time_constant_s: float = 0.0
    # Why these are not a real vehicle's numbers (the paper's S500, whose Table 1 was lost):
    # `quadctl run` and `check-config` refuse such a vehicle without --allow-placeholder.
    placeholder: str | None = None

    @property
    def yaw_torque_per_thrust_m(self) -> float:
        """c = 1/72.17 m: reaction torque per newton of thrust (slope of eq. 83)."""
        return 1.0 / self.reaction_torque_slope_n_per_n_m

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


@dataclass(frozen=True)
class QuietGains:
    """Not in the paper: the position gains flown while the position telemetry is quiet
    (``GainSchedule``). Each stands for the ``Gains`` field of its name."""

    k2: Vec3  # 1/s
    l_pos: Vec3  # 1/s
    cmd_filter_bw_rad_s: float
    dist_filter_bw_rad_s: float  # 0 = off
    motor_lead_s: float  # s


@dataclass(frozen=True)
class GainSchedule:
    """Not in the paper: gains scheduled on the measured noise of the position telemetry.

    The stiffness that rejects the Sec. VII gust (a fast command filter, a fast observer with
    d̂ unfiltered) turns a noisy EKF's position into motor chatter and, with lagging motors
    and latency, into a tilt failsafe; the filters that stop that lag the gust. With a
    schedule, the ``Gains`` fields are the noisy vehicle's set and ``quiet`` the quiet one's;
    the controller blends them by the noise it measures (``core.control.schedule``)."""

    quiet: QuietGains
    noise_low_m: float  # position noise (1 σ) at and below which ``quiet`` flies
    noise_high_m: float  # at and above which the ``Gains`` fields fly
    release_s: float  # time constant of the return to ``quiet`` once the noise has gone


@dataclass(frozen=True)
class Gains:
    """Diagonal gains of the NDO + backstepping + sliding-mode law (paper's Table 2 was lost)."""

    k1: Vec3  # position error gain, 1/s
    k2: Vec3  # velocity error gain, 1/s
    k3: Vec3  # attitude error gain, 1/s
    k4: Vec3  # sliding-surface gain, 1/s
    a_smc: Vec3  # switching gain A, rad/s²
    boundary_layer: Vec3  # ς of sat(s) = s/(|s| + ς), rad/s
    l_pos: Vec3  # position observer gain L_p, 1/s
    l_att: Vec3  # attitude observer gain L_Θ, 1/s
    cmd_filter_bw_rad_s: float  # natural frequency of the critically damped φ_r, θ_r filter
    tilt_max_rad: float  # largest commanded tilt of the thrust axis from vertical
    min_vertical_thrust_n: float  # floor on the commanded vertical force U_z (keeps it positive)
    # Not in the paper: a first-order low-pass of d̂_p and d̂_Θ before the laws use them, rad/s
    # (0 = off, the paper's law). d̂ = z + L·ẋ passes the measured rate's noise through at
    # gain L; the filter keeps a slow disturbance (the Sec. VII gust is 4 rad/s) and cuts
    # that noise above its bandwidth (controller.py).
    dist_filter_bw_rad_s: float = 0.0
    # Not in the paper: a lead on the commanded torque for the motors' lag, (1 + T s)/(1 +
    # T_f s) with T this (0 = off) and T_f = schedule.LEAD_FILTER_S, so the torque the
    # motors deliver follows the law's (controller.py).
    motor_lead_s: float = 0.0
    # Not in the paper: the time constant of the estimate of the velocity's bias against the
    # position's own rate, which the laws' velocity is corrected by, s (0 = off, the paper's
    # law fed the estimate as it comes; core/control/velocity_bias.py).
    velocity_bias_tau_s: float = 0.0
    schedule: GainSchedule | None = None  # None: the fields above fly as they are


@dataclass(frozen=True)
class LoopParams:
    rate_hz: float  # control rate, 50–500 Hz (paper scenario: 250)


@dataclass(frozen=True)
class SimParams:
    """The in-process plant (not the controller's business)."""

    rate_hz: float  # RK4 integration rate, ≥ 1000 Hz
    motor_time_constant_s: float  # first-order thrust lag per motor; 0 = none
    drag_n_per_m_s: float  # linear aerodynamic drag against the air-relative velocity
