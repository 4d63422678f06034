"""Trajectory files (YAML) → core trajectories, and the checks an upload must pass.

Format (the README documents it with examples)::

    trajectory:
      type: circle            # circle | lemniscate | hover | waypoints
      center_m: [0.0, 0.0, 1.0]
      radius_m: 0.5
      period_s: 40.0
      duration_s: 40.0
      phase_deg: 0.0          # optional
      yaw_deg: 0.0            # optional (circle, lemniscate, hover)

    trajectory:
      type: waypoints         # rest-to-rest minimum-jerk segments between timed points
      points:
        - {t_s: 0.0, pos_m: [0.0, 0.0, 1.0]}
        - {t_s: 4.0, pos_m: [1.0, 0.0, 1.0], yaw_deg: 90.0}

Positions are in the local z-up frame (x east, y north, z up, metres from the
autopilot's origin). ``paper_circle`` (eq. 84) is ``type: circle`` with the defaults above.

``validate`` samples the trajectory and refuses it when it leaves the geofence, moves
faster than the speed limit, or needs an acceleration the motors cannot give within the
tilt and thrust margins; the reason names the first offending time.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from quadctl.config import ConfigError, Section
from quadctl.core.allocation import Mixer
from quadctl.core.trajectory import (
    Circle,
    Hover,
    Lemniscate,
    Segment,
    Trajectory,
    TrajectorySequence,
)
from quadctl.core.vec import Vec3
from quadctl.settings import Config

MAX_DURATION_S = 3600.0
SAMPLE_HZ = 50.0  # validation sampling; the shapes are smooth far below this
TILT_MARGIN = 0.7  # a trajectory may use 70 % of the tilt limit: the rest is for disturbances
THRUST_MARGIN = 0.7  # and 70 % of the motors' total thrust


class TrajectoryError(ValueError):
    """An upload that cannot be flown; the message says where and why."""


@dataclass(frozen=True)
class Limits:
    fence_min_m: Vec3
    fence_max_m: Vec3
    max_speed_m_s: float
    tilt_max_rad: float
    max_thrust_n: float  # all four motors at f_max
    mass_kg: float
    gravity_m_s2: float

    @staticmethod
    def of(config: Config) -> Limits:
        """What an upload to a vehicle of ``config`` must respect: the geofence, the speed
        limit, tilt and thrust margins (the daemon's check and the CLI's, before the upload)."""
        f, v = config.daemon.flight, config.vehicle
        return Limits(f.fence_min_m, f.fence_max_m, f.max_speed_m_s, config.gains.tilt_max_rad,
                      4 * Mixer(v).thrust_max_n, v.mass_kg, v.gravity_m_s2)  # fmt: skip


def parse_trajectory(data: object, source: str) -> Trajectory:
    """A parsed YAML document → Trajectory, or TrajectoryError naming source, key and reason."""
    try:
        top = Section(data, "", source)
        sec = top.section("trajectory")
        kind = sec.choice("type", ("circle", "lemniscate", "hover", "waypoints"))
        traj = _build(sec, kind)
        sec.finish()
        top.finish()
    except ConfigError as exc:
        raise TrajectoryError(str(exc)) from exc
    return traj


def _yaw(sec: Section) -> float:
    return math.radians(sec.number("yaw_deg", ge=-360.0, le=360.0)) if sec.has("yaw_deg") else 0.0


def _duration(sec: Section) -> float:
    return sec.number("duration_s", gt=0.0, le=MAX_DURATION_S)


def _build(sec: Section, kind: str) -> Trajectory:
    if kind == "hover":
        return Hover(sec.vec3("point_m"), _yaw(sec), _duration(sec))
    if kind == "circle":
        phase = math.radians(sec.number("phase_deg")) if sec.has("phase_deg") else 0.0
        return Circle(
            sec.vec3("center_m"),
            sec.number("radius_m", gt=0.0, le=1000.0),
            sec.number("period_s", gt=0.0, le=MAX_DURATION_S),
            phase,
            _yaw(sec),
            _duration(sec),
        )
    if kind == "lemniscate":
        return Lemniscate(
            sec.vec3("center_m"),
            sec.number("half_width_m", gt=0.0, le=1000.0),
            sec.number("period_s", gt=0.0, le=MAX_DURATION_S),
            _yaw(sec),
            _duration(sec),
        )
    raw = sec.raw("points")
    if not isinstance(raw, list) or len(raw) < 2:
        raise sec.error("expected a list of at least 2 points", "points")
    points: list[tuple[float, Vec3, float]] = []
    for i, item in enumerate(raw):
        p = Section(item, f"{sec.path}.points[{i}]", sec.source)
        t = p.number("t_s", ge=0.0, le=MAX_DURATION_S)
        if points and t <= points[-1][0]:
            raise p.error(f"times must increase: {t:g} s after {points[-1][0]:g} s", "t_s")
        if not points and t != 0.0:
            raise p.error(f"the first point must be at t_s = 0, got {t:g}", "t_s")
        points.append(
            (
                t,
                p.vec3("pos_m"),
                _yaw(p) if p.has("yaw_deg") else (points[-1][2] if points else 0.0),
            )
        )
        p.finish()
    segments = [Segment(a[1], b[1], b[0] - a[0], a[2], b[2]) for a, b in itertools.pairwise(points)]
    return TrajectorySequence(segments)


def load_trajectory_text(text: str, source: str) -> Trajectory:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise TrajectoryError(
            f"{source}: {where}malformed YAML: {getattr(exc, 'problem', exc)}"
        ) from exc
    return parse_trajectory(data, source)


def load_trajectory_file(path: str | Path) -> Trajectory:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise TrajectoryError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    return load_trajectory_text(text, str(p))


def validate(traj: Trajectory, limits: Limits, source: str) -> None:
    """Refuse a trajectory that leaves the fence or exceeds speed, tilt or thrust limits."""
    for _ in validation_steps(traj, limits, source):
        pass


async def validate_async(traj: Trajectory, limits: Limits, source: str) -> None:
    """``validate`` in slices of ~0.5 ms, yielding to the event loop between them, so a long
    upload checked in flight never delays a control tick."""
    import asyncio

    for _ in validation_steps(traj, limits, source):
        await asyncio.sleep(0)


def validation_steps(
    traj: Trajectory, limits: Limits, source: str, slice_n: int = 50
) -> Iterator[None]:
    """The checks of ``validate``, yielding after every ``slice_n`` samples."""
    duration = traj.duration_s
    if not math.isfinite(duration) or duration <= 0:
        raise TrajectoryError(f"{source}: duration must be finite and positive, got {duration}")
    n = max(2, math.ceil(duration * SAMPLE_HZ) + 1)
    g = limits.gravity_m_s2
    tan_tilt = math.tan(TILT_MARGIN * limits.tilt_max_rad)
    thrust_cap = THRUST_MARGIN * limits.max_thrust_n
    for k in range(n):
        if k and k % slice_n == 0:
            yield
        t = min(duration, k / SAMPLE_HZ)
        ref = traj.sample(t)
        values = (
            *ref.pos_m,
            *ref.vel_m_s,
            *ref.acc_m_s2,
            ref.yaw_rad,
            ref.yaw_rate_rad_s,
            ref.yaw_acc_rad_s2,
        )
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryError(f"{source}: non-finite reference at t = {t:.2f} s")
        for i, axis in enumerate("xyz"):
            if not limits.fence_min_m[i] <= ref.pos_m[i] <= limits.fence_max_m[i]:
                raise TrajectoryError(
                    f"{source}: leaves the geofence at t = {t:.2f} s: "
                    f"{axis} = {ref.pos_m[i]:.2f} m outside "
                    f"[{limits.fence_min_m[i]:g}, {limits.fence_max_m[i]:g}]"
                )
        speed = math.sqrt(sum(v * v for v in ref.vel_m_s))
        if speed > limits.max_speed_m_s:
            raise TrajectoryError(
                f"{source}: too fast at t = {t:.2f} s: "
                f"{speed:.2f} m/s > limit {limits.max_speed_m_s:g} m/s"
            )
        ax, ay, az = ref.acc_m_s2
        vertical = az + g
        horizontal = math.hypot(ax, ay)
        if vertical <= 0.0 or horizontal > tan_tilt * vertical:
            need = math.degrees(math.atan2(horizontal, vertical))
            allowed = math.degrees(TILT_MARGIN * limits.tilt_max_rad)
            raise TrajectoryError(
                f"{source}: acceleration at t = {t:.2f} s needs {need:.0f}° of tilt, "
                f"more than {allowed:.0f}° (70 % of the tilt limit)"
            )
        thrust = limits.mass_kg * math.hypot(horizontal, vertical)
        if thrust > thrust_cap:
            raise TrajectoryError(
                f"{source}: acceleration at t = {t:.2f} s needs {thrust:.1f} N of thrust, "
                f"more than {thrust_cap:.1f} N (70 % of the motors' total)"
            )


def trajectory_from_any(payload: Any, source: str) -> Trajectory:
    """An upload's payload: YAML text or an already-parsed mapping."""
    if isinstance(payload, str):
        return load_trajectory_text(payload, source)
    return parse_trajectory(payload, source)
