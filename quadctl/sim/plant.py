"""The simulated vehicle: full rigid-body dynamics integrated by fixed-step RK4.

State: world position and velocity (z up), the body → world unit quaternion
(w, x, y, z) and body rates Ω (FLU). Translational dynamics are Newton's in the world
frame, rotational ones the body-frame Euler equations of ``core.model`` — not the
Euler-angle form the controller uses, so that the two are independent checks of each
other. Motor commands are held between control ticks (zero-order hold), optionally
through a first-order thrust lag.

The ground (z = 0) is an inelastic, high-friction plane: a vehicle that reaches it
stops there and sits level (landing gear), and one resting on it stays until its
thrust lifts it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from quadctl.core.allocation import Mixer, Motors
from quadctl.core.frames import (
    Quat,
    euler_from_quat,
    euler_rate_matrix_inv,
    quat_from_euler,
    rotation_from_quat,
)
from quadctl.core.model import RigidBodyModel
from quadctl.core.params import SimParams, VehicleParams
from quadctl.core.types import VehicleState
from quadctl.core.vec import ZERO3, Vec3, mat_vec
from quadctl.sim.disturbance import Disturbance, NoDisturbance

_State = tuple[float, ...]  # 13 floats: pos(3), vel(3), quat(4), rate_body(3)


@dataclass(frozen=True)
class PlantTruth:
    """Ground truth at one instant."""

    t_s: float
    pos_m: Vec3
    vel_m_s: Vec3
    quat: Quat
    rate_body_rad_s: Vec3
    motor_thrust_n: Motors
    on_ground: bool


class Plant:
    def __init__(
        self,
        vehicle: VehicleParams,
        sim: SimParams,
        disturbance: Disturbance | None = None,
        mixer: Mixer | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.model = RigidBodyModel(vehicle)
        self.mixer = mixer if mixer is not None else Mixer(vehicle)
        self.disturbance: Disturbance = disturbance if disturbance is not None else NoDisturbance()
        self.step_s = 1.0 / sim.rate_hz
        self.motor_time_constant_s = sim.motor_time_constant_s
        self._lag = (
            1.0 - math.exp(-self.step_s / sim.motor_time_constant_s)
            if sim.motor_time_constant_s > 0.0
            else 1.0
        )
        self.t_s = 0.0
        self._x: _State = (0.0,) * 6 + (1.0, 0.0, 0.0, 0.0) + (0.0,) * 3
        self._cmd: Motors = (0.0, 0.0, 0.0, 0.0)
        self._motor: Motors = (0.0, 0.0, 0.0, 0.0)
        self.on_ground = True
        self.touchdown_speed_m_s = 0.0  # speed at the last ground contact

    def reset(
        self,
        pos_m: Vec3 = ZERO3,
        euler_rad: Vec3 = ZERO3,
        vel_m_s: Vec3 = ZERO3,
        hover: bool = False,
        t_s: float = 0.0,
    ) -> None:
        """Place the vehicle; ``hover`` starts the motors at the weight, shared equally."""
        self.t_s = t_s
        self._x = tuple(pos_m) + tuple(vel_m_s) + quat_from_euler(euler_rad) + ZERO3
        f = self.vehicle.weight_n / 4.0 if hover else 0.0
        self._cmd = self._motor = (f, f, f, f)
        self.on_ground = pos_m[2] <= 0.0

    def command_thrust(self, motor_thrust_n: Motors) -> None:
        """Hold these motor thrusts (clipped to [0, f_max]) until the next command."""
        fmax = self.mixer.thrust_max_n
        self._cmd = tuple(min(max(f, 0.0), fmax) for f in motor_thrust_n)  # type: ignore[assignment]

    def command_pwm(self, pwm_us: Motors) -> None:
        """Hold the thrusts these pulse widths produce (eq. 82 inverse)."""
        self._cmd = self.mixer.thrusts_from_pwm(pwm_us)

    def _derivative(
        self, t_s: float, x: Sequence[float], thrust_n: float, torque: Vec3, h_r: float
    ) -> _State:
        _, _, _, vx, vy, vz, qw, qx, qy, qz, p, q, r = x
        r_wb = rotation_from_quat((qw, qx, qy, qz))
        axis = (r_wb[0][2], r_wb[1][2], r_wb[2][2])
        acc = self.model.translational_accel(axis, thrust_n)
        d_pos, d_att = self.disturbance.accel(t_s, (vx, vy, vz))
        ang = self.model.body_angular_accel((p, q, r), torque, h_r)
        if d_att != ZERO3:
            # Θ̈ = … + d_Θ means Ω̇ = … + M(Θ) d_Θ; M from R: −Sθ = R20, SφCθ = R21, CφCθ = R22.
            r20, r21, r22 = r_wb[2]
            ct = math.hypot(r21, r22)
            cf, sf = r22 / ct, r21 / ct
            ang = (
                ang[0] + d_att[0] + r20 * d_att[2],
                ang[1] + cf * d_att[1] + r21 * d_att[2],
                ang[2] - sf * d_att[1] + r22 * d_att[2],
            )
        return (
            vx,
            vy,
            vz,
            acc[0] + d_pos[0],
            acc[1] + d_pos[1],
            acc[2] + d_pos[2],
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q - qx * r + qz * p),
            0.5 * (qw * r + qx * q - qy * p),
            ang[0],
            ang[1],
            ang[2],
        )

    def _rk4(self, dt: float) -> None:
        x, t = self._x, self.t_s
        thrust, torque = self.mixer.wrench(self._motor)
        h_r = self.model.rotor_momentum(self._motor)
        f = self._derivative
        k1 = f(t, x, thrust, torque, h_r)
        half = 0.5 * dt
        # zip without strict: all have 13 entries, and this loop is the simulator's hot path.
        k2 = f(t + half, [a + half * b for a, b in zip(x, k1)], thrust, torque, h_r)  # noqa: B905
        k3 = f(t + half, [a + half * b for a, b in zip(x, k2)], thrust, torque, h_r)  # noqa: B905
        k4 = f(t + dt, [a + dt * b for a, b in zip(x, k3)], thrust, torque, h_r)  # noqa: B905
        h6 = dt / 6.0
        y = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]  # noqa: B905
        n = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
        y[6] /= n
        y[7] /= n
        y[8] /= n
        y[9] /= n
        if y[2] <= 0.0 and y[5] <= 0.0:
            self._ground_contact(y, x)
        else:
            self.on_ground = False
        self._x = tuple(y)

    def _ground_contact(self, y: list[float], before: _State) -> None:
        if self.on_ground:
            # Resting: friction holds it where it was, whatever pushes sideways.
            y[0], y[1] = before[0], before[1]
            yaw = euler_from_quat((before[6], before[7], before[8], before[9]))[2]
        else:
            self.touchdown_speed_m_s = math.sqrt(y[3] ** 2 + y[4] ** 2 + y[5] ** 2)
            yaw = euler_from_quat((y[6], y[7], y[8], y[9]))[2]
        self.on_ground = True
        y[2:13] = [0.0, 0.0, 0.0, 0.0, *quat_from_euler((0.0, 0.0, yaw)), 0.0, 0.0, 0.0]

    def advance(self, duration_s: float) -> None:
        """Integrate for ``duration_s`` (a whole number of plant steps, rounded)."""
        steps = max(1, round(duration_s / self.step_s))
        dt = self.step_s
        for _ in range(steps):
            if self._lag < 1.0:
                self._motor = tuple(
                    m + self._lag * (c - m) for m, c in zip(self._motor, self._cmd, strict=True)
                )  # type: ignore[assignment]
            else:
                self._motor = self._cmd
            self.disturbance.advance(self.t_s, dt)
            self._rk4(dt)
            self.t_s += dt

    def truth(self) -> PlantTruth:
        x = self._x
        return PlantTruth(
            t_s=self.t_s,
            pos_m=(x[0], x[1], x[2]),
            vel_m_s=(x[3], x[4], x[5]),
            quat=(x[6], x[7], x[8], x[9]),
            rate_body_rad_s=(x[10], x[11], x[12]),
            motor_thrust_n=self._motor,
            on_ground=self.on_ground,
        )

    def measure(self) -> VehicleState:
        """The exact state in the controller's terms: Euler angles and Euler rates Θ̇ = M⁻¹ Ω."""
        x = self._x
        euler = euler_from_quat((x[6], x[7], x[8], x[9]))
        rates = mat_vec(euler_rate_matrix_inv(euler), (x[10], x[11], x[12]))
        return VehicleState((x[0], x[1], x[2]), (x[3], x[4], x[5]), euler, rates)
