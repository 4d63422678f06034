"""YAML → ``Config``, with errors that name the file, the key and the reason.

Every key is required (a flight config should say what it means, not inherit a
default silently), unknown keys are rejected (a typo would otherwise be ignored), and
each number is checked for type, finiteness and range. Duplicate keys in a mapping are
an error too: PyYAML would otherwise keep the last one without a word.

Size: one validator per section, each key checked where it is read: the schema is this
code, and its error messages name the key they check.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from quadctl.autopilot.profiles import PROFILES
from quadctl.core.allocation import Mixer, PwmMap
from quadctl.core.params import (
    Gains,
    GainSchedule,
    LoopParams,
    MotorSpec,
    PwmPolynomial,
    QuietGains,
    SimParams,
    VehicleParams,
)
from quadctl.core.vec import Vec3
from quadctl.settings import (
    AUDIT_MODES,
    FAILSAFE_ACTIONS,
    LIVE_OFF,
    RETIRED_FAILSAFE_KEYS,
    Config,
    DaemonParams,
    FailsafeAction,
    FailsafeParams,
    FlightParams,
    LinkParams,
    LiveParams,
)

LOOP_RATE_RANGE_HZ = (50.0, 1000.0)


# The velocity bias estimate must be slow against the position law (k1, k2 of 1-12 1/s).
MIN_VELOCITY_BIAS_TAU_S = 1.0


class ConfigError(ValueError):
    """A config file is unusable; the message names file, key and reason."""


class _UniqueKeyLoader(yaml.SafeLoader):
    pass


def _construct_unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen[key] = loader.construct_object(value_node, deep=True)
    return seen


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping
)


def load_yaml(path: Path) -> Any:
    """Parse a YAML file; a missing file or malformed YAML is a ConfigError."""
    return _read_yaml(path)[0]


def _read_yaml(path: Path) -> tuple[Any, str]:
    """(the parsed document, its text) of a YAML file, as ``load_yaml``."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader), text
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{path}: {where}malformed YAML: {problem}") from exc


class Section:
    """One YAML mapping with its dotted path; typed getters that record which keys were read."""

    def __init__(self, data: object, path: str, source: str) -> None:
        self.source = source
        self.path = path
        if not isinstance(data, dict):
            raise self.error(f"expected a mapping, got {_type_name(data)}")
        self.data = data
        self.used: set[str] = set()

    def error(self, reason: str, key: str | None = None) -> ConfigError:
        where = f"{self.path}.{key}" if key and self.path else (key or self.path or "<top>")
        return ConfigError(f"{self.source}: {where}: {reason}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str) -> object:
        if key not in self.data:
            raise self.error("missing required key", key)
        self.used.add(key)
        return self.data[key]

    def section(self, key: str) -> Section:
        return Section(self.raw(key), f"{self.path}.{key}" if self.path else key, self.source)

    def number(
        self,
        key: str,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        lt: float | None = None,
        default: float | None = None,
    ) -> float:
        """The number at ``key``; ``default``: what an absent key means (else required)."""
        if default is not None and key not in self.data:
            return default
        return self._check_number(self.raw(key), key, gt=gt, ge=ge, le=le, lt=lt)

    def _check_number(
        self,
        value: object,
        key: str,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        lt: float | None = None,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(f"expected a number, got {_type_name(value)} {value!r}", key)
        x = float(value)
        if not math.isfinite(x):
            raise self.error(f"must be finite, got {value!r}", key)
        if gt is not None and not x > gt:
            raise self.error(f"must be > {gt:g}, got {x:g}", key)
        if ge is not None and not x >= ge:
            raise self.error(f"must be >= {ge:g}, got {x:g}", key)
        if le is not None and not x <= le:
            raise self.error(f"must be <= {le:g}, got {x:g}", key)
        if lt is not None and not x < lt:
            raise self.error(f"must be < {lt:g}, got {x:g}", key)
        return x

    def vec3(self, key: str, *, gt: float | None = None, ge: float | None = None) -> Vec3:
        value = self.raw(key)
        if not isinstance(value, list) or len(value) != 3:
            raise self.error(f"expected a list of 3 numbers, got {value!r}", key)
        x, y, z = (self._check_number(v, f"{key}[{i}]", gt=gt, ge=ge) for i, v in enumerate(value))
        return (x, y, z)

    def integer(self, key: str, *, ge: int, le: int) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(f"expected an integer, got {_type_name(value)} {value!r}", key)
        if not ge <= value <= le:
            raise self.error(f"must be in [{ge}, {le}], got {value}", key)
        return value

    def choice(self, key: str, options: tuple[str, ...]) -> str:
        value = self.raw(key)
        if value not in options:
            raise self.error(f"must be one of {', '.join(options)}, got {value!r}", key)
        return str(value)

    def finish(self) -> None:
        """Reject keys nobody read: typos must not be ignored."""
        unknown = sorted(str(k) for k in self.data if k not in self.used)
        if unknown:
            raise self.error("unknown key (not part of the config schema)", unknown[0])


def _type_name(value: object) -> str:
    return {dict: "mapping", list: "list", str: "string", type(None): "null"}.get(
        type(value), type(value).__name__
    )


def frame_preset(frame: str, arm_length_m: float) -> list[tuple[float, float, int]]:
    """Motor (x_m, y_m, spin) in motor-number order for the '+' and 'X' presets.

    'plus' is the paper's eq. 3 layout: 1 front, 2 right, 3 back, 4 left; 1 and 3 turn
    counter-clockwise, 2 and 4 clockwise (they push yaw positive). 'x' is ArduPilot's
    Quad-X numbering: 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW.
    """
    h = arm_length_m
    if frame == "plus":
        return [(h, 0.0, +1), (0.0, -h, -1), (-h, 0.0, +1), (0.0, h, -1)]
    d = h / math.sqrt(2.0)
    return [(d, -d, +1), (-d, d, +1), (d, d, -1), (-d, -d, -1)]


def _vehicle(sec: Section) -> VehicleParams:
    mass = sec.number("mass_kg", gt=0.0, le=100.0)
    inertia = sec.vec3("inertia_kg_m2", gt=0.0)
    arm = sec.number("arm_length_m", gt=0.0, le=5.0)
    poly_sec = sec.section("pwm_poly_us")
    poly = PwmPolynomial(
        a2_us_per_n2=poly_sec.number("a2"),
        a1_us_per_n=poly_sec.number("a1", gt=0.0),
        a0_us=poly_sec.number("a0", ge=500.0, le=2500.0),
    )
    poly_sec.finish()
    pwm_min = sec.number("pwm_min_us", ge=500.0, le=2500.0)
    pwm_max = sec.number("pwm_max_us", ge=500.0, le=2500.0)
    if pwm_min > poly.a0_us:
        raise sec.error(
            f"{pwm_min:g} µs is above the zero-thrust pulse width a0 = {poly.a0_us:g} µs: "
            "the stop command would spin the motors",
            "pwm_min_us",
        )
    if pwm_max <= poly.a0_us:
        raise sec.error(f"{pwm_max:g} µs gives no thrust (a0 = {poly.a0_us:g} µs)", "pwm_max_us")
    pwm_map = PwmMap(poly)
    if math.isfinite(pwm_map.vertex_n):
        peak_us = pwm_map.thrust_to_pwm_us(pwm_map.vertex_n)
        if peak_us < pwm_max:
            raise sec.error(
                f"not monotonic over the thrust range: it peaks at {peak_us:.1f} µs "
                f"(f = {pwm_map.vertex_n:.3f} N), below pwm_max_us = {pwm_max:g}",
                "pwm_poly_us",
            )
    frame = sec.choice("frame", ("plus", "x", "custom"))
    channels_raw = sec.raw("output_channels")
    if (
        not isinstance(channels_raw, list)
        or len(channels_raw) != 4
        or not all(isinstance(c, int) and not isinstance(c, bool) for c in channels_raw)
    ):
        raise sec.error(f"expected a list of 4 integers, got {channels_raw!r}", "output_channels")
    if len(set(channels_raw)) != 4 or not all(1 <= c <= 18 for c in channels_raw):
        raise sec.error(
            f"channels must be 4 distinct numbers in 1..18, got {channels_raw}", "output_channels"
        )
    if frame == "custom":
        layout = _custom_motors(sec)
    else:
        if sec.has("motors"):
            raise sec.error(f"only allowed with frame: custom (frame is {frame!r})", "motors")
        layout = frame_preset(frame, arm)
    motors = tuple(
        MotorSpec(x, y, spin, ch) for (x, y, spin), ch in zip(layout, channels_raw, strict=True)
    )
    vehicle = VehicleParams(
        mass_kg=mass,
        inertia_kg_m2=inertia,
        arm_length_m=arm,
        rotor_inertia_kg_m2=sec.number("rotor_inertia_kg_m2", ge=0.0, le=1.0),
        thrust_factor_n_s2=sec.number("thrust_factor_n_s2", gt=0.0),
        reaction_torque_slope_n_per_n_m=sec.number("reaction_torque_slope_n_per_n_m", gt=0.0),
        reaction_torque_offset_n=sec.number("reaction_torque_offset_n"),
        pwm=poly,
        pwm_min_us=pwm_min,
        pwm_max_us=pwm_max,
        gravity_m_s2=sec.number("gravity_m_s2", gt=0.0, le=30.0),
        frame=frame,
        motors=motors,
        motor_time_constant_s=sec.number("motor_time_constant_s", ge=0.0, le=0.5, default=0.0),
        placeholder=_optional_str(sec, "placeholder") if sec.has("placeholder") else None,
    )
    try:
        mixer = Mixer(vehicle)
    except ValueError as exc:
        raise sec.error(str(exc), "motors" if frame == "custom" else "frame") from exc
    if vehicle.weight_n >= 4.0 * mixer.thrust_max_n:
        raise sec.error(
            f"weight {vehicle.weight_n:.2f} N needs more than the four motors' "
            f"{4.0 * mixer.thrust_max_n:.2f} N at pwm_max_us",
            "mass_kg",
        )
    sec.finish()
    return vehicle


def _custom_motors(sec: Section) -> list[tuple[float, float, int]]:
    raw = sec.raw("motors")
    if not isinstance(raw, list) or len(raw) != 4:
        raise sec.error(f"expected a list of 4 motors, got {raw!r}", "motors")
    layout = []
    for i, item in enumerate(raw):
        m = Section(item, f"{sec.path}.motors[{i}]", sec.source)
        spin = {"ccw": +1, "cw": -1}[m.choice("spin", ("ccw", "cw"))]
        layout.append((m.number("x_m", ge=-5.0, le=5.0), m.number("y_m", ge=-5.0, le=5.0), spin))
        m.finish()
    if sum(s for _, _, s in layout) != 0:
        raise sec.error("two motors must turn each way (cw and ccw) for a yaw balance", "motors")
    return layout


# What ``attitude_target_gains`` may override: the position subsystem's gains.
POSITION_GAIN_KEYS = ("k1", "k2", "l_pos", "cmd_filter_bw_rad_s", "tilt_max_deg",
                      "min_vertical_thrust_n", "dist_filter_bw_rad_s")  # fmt: skip


def _gains(sec: Section, vehicle: VehicleParams, loop_rate_hz: float) -> Gains:
    pos = {"gt": 0.0}
    gains = Gains(
        k1=sec.vec3("k1", **pos),
        k2=sec.vec3("k2", **pos),
        k3=sec.vec3("k3", **pos),
        k4=sec.vec3("k4", **pos),
        a_smc=sec.vec3("a_smc", ge=0.0),
        boundary_layer=sec.vec3("boundary_layer", **pos),
        l_pos=sec.vec3("l_pos", **pos),
        l_att=sec.vec3("l_att", **pos),
        cmd_filter_bw_rad_s=sec.number("cmd_filter_bw_rad_s", gt=0.0),
        tilt_max_rad=math.radians(sec.number("tilt_max_deg", gt=0.0, le=60.0)),
        min_vertical_thrust_n=sec.number("min_vertical_thrust_n", gt=0.0, lt=vehicle.weight_n),
        dist_filter_bw_rad_s=sec.number("dist_filter_bw_rad_s", ge=0.0, default=0.0),
        motor_lead_s=sec.number("motor_lead_s", ge=0.0, le=MAX_MOTOR_LEAD_S, default=0.0),
        velocity_bias_tau_s=sec.number("velocity_bias_tau_s", ge=0.0, default=0.0),
        schedule=_schedule(sec.section("schedule"), loop_rate_hz) if sec.has("schedule") else None,
    )
    _check_rates(sec, loop_rate_hz, l_pos=gains.l_pos, l_att=gains.l_att,
                 dist_filter_bw_rad_s=gains.dist_filter_bw_rad_s,
                 cmd_filter_bw_rad_s=gains.cmd_filter_bw_rad_s)  # fmt: skip
    if 0.0 < gains.velocity_bias_tau_s < MIN_VELOCITY_BIAS_TAU_S:
        raise sec.error(
            f"{gains.velocity_bias_tau_s:g} s would reshape the position law's dynamics (its "
            f"poles are near k1 and k2, 1/s): 0 (off) or at least {MIN_VELOCITY_BIAS_TAU_S:g} s",
            "velocity_bias_tau_s",
        )
    if gains.schedule is not None and gains.schedule.quiet.motor_lead_s < gains.motor_lead_s:
        raise sec.error(
            f"the quiet set's motor_lead_s ({gains.schedule.quiet.motor_lead_s:g}) is below "
            f"the noisy set's ({gains.motor_lead_s:g}): the lead is for the stiffer gains",
            "schedule.quiet.motor_lead_s",
        )
    sec.finish()
    return gains


# A lead of T on the torque multiplies its high frequencies by T / LEAD_FILTER_S (0.01 s).
MAX_MOTOR_LEAD_S = 0.1


def _check_rates(sec: Section, loop_rate_hz: float, **values: Vec3 | float) -> None:
    """The observers' gains and the filters' bandwidths against the loop's period: each
    discretization stays exact only below 1/dt."""
    dt = 1.0 / loop_rate_hz
    for key, value in values.items():
        fastest = max(value) if isinstance(value, tuple) else value
        if fastest * dt >= 1.0:
            what = "L·dt" if key.startswith("l_") else "ω·dt"
            off = "; 0 turns the filter off" if key == "dist_filter_bw_rad_s" else ""
            raise sec.error(
                f"{fastest:g}{'/s' if key.startswith('l_') else ' rad/s'} is too fast for a "
                f"{loop_rate_hz:g} Hz loop ({what} = {fastest * dt:.2f}, must stay below 1{off})",
                key,
            )


def _schedule(sec: Section, loop_rate_hz: float) -> GainSchedule:
    """``gains.schedule``: the quiet vehicle's position gains and the noise band between."""
    q = sec.section("quiet")
    quiet = QuietGains(
        k2=q.vec3("k2", gt=0.0),
        l_pos=q.vec3("l_pos", gt=0.0),
        cmd_filter_bw_rad_s=q.number("cmd_filter_bw_rad_s", gt=0.0),
        dist_filter_bw_rad_s=q.number("dist_filter_bw_rad_s", ge=0.0),
        motor_lead_s=q.number("motor_lead_s", ge=0.0, le=MAX_MOTOR_LEAD_S),
    )
    _check_rates(q, loop_rate_hz, l_pos=quiet.l_pos, cmd_filter_bw_rad_s=quiet.cmd_filter_bw_rad_s,
                 dist_filter_bw_rad_s=quiet.dist_filter_bw_rad_s)  # fmt: skip
    q.finish()
    low = sec.number("noise_low_m", gt=0.0, le=1.0)
    high = sec.number("noise_high_m", gt=0.0, le=1.0)
    if high <= low:
        raise sec.error(f"must be above noise_low_m ({low:g}), got {high:g}", "noise_high_m")
    schedule = GainSchedule(quiet, low, high, sec.number("release_s", gt=0.0, le=60.0))
    sec.finish()
    return schedule


def _optional_str(sec: Section, key: str) -> str | None:
    value = sec.raw(key)
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise sec.error(f"expected a non-empty string or null, got {value!r}", key)
    return value


def _string(sec: Section, key: str) -> str:
    value = sec.raw(key)
    if not isinstance(value, str) or not value:
        raise sec.error(f"expected a non-empty string, got {value!r}", key)
    return value


def _daemon(sec: Section, vehicle: VehicleParams, loop_rate_hz: float) -> DaemonParams:
    from quadctl.mavlink.transport import EndpointError, parse_endpoint

    link_sec = sec.section("link")
    url = _string(link_sec, "url")
    try:
        parse_endpoint(url)
    except EndpointError as exc:
        raise link_sec.error(str(exc), "url") from exc
    link = LinkParams(
        url=url,
        profile=link_sec.choice("profile", tuple(PROFILES)),
        system_id=link_sec.integer("system_id", ge=1, le=255),
        component_id=link_sec.integer("component_id", ge=1, le=255),
        telemetry_rate_hz=link_sec.number("telemetry_rate_hz", ge=10.0, le=500.0),
        heartbeat_rate_hz=link_sec.number("heartbeat_rate_hz", ge=1.0, le=50.0),
        signing_key_file=_optional_str(link_sec, "signing_key_file"),
    )
    link_sec.finish()

    fs = sec.section("failsafe")

    def action(key: str) -> FailsafeAction:
        return FailsafeAction(fs.choice(key, FAILSAFE_ACTIONS))

    failsafe = FailsafeParams(
        telemetry_timeout_s=fs.number("telemetry_timeout_s", gt=0.0, le=5.0),
        telemetry_min_rate_hz=fs.number("telemetry_min_rate_hz", ge=0.0, le=500.0),
        heartbeat_timeout_s=fs.number("heartbeat_timeout_s", gt=0.0, le=30.0),
        tilt_max_rad=math.radians(fs.number("tilt_max_deg", gt=0.0, le=90.0)),
        land_timeout_s=fs.number("land_timeout_s", gt=0.0, le=600.0),
        on_telemetry_loss=action("on_telemetry_loss"),
        on_heartbeat_loss=action("on_heartbeat_loss"),
        on_geofence=action("on_geofence"),
        fence_cut_margin_m=(  # optional: configs (and logs) from before 0.8 have none
            fs.number("fence_cut_margin_m", gt=0.0, le=100.0)
            if fs.has("fence_cut_margin_m") and fs.raw("fence_cut_margin_m") is not None
            else None
        ),
        on_tilt=action("on_tilt"),
        on_stop_request=action("on_stop_request"),
        loop_min_rate_fraction=fs.number("loop_min_rate_fraction", ge=0.0, lt=1.0),
        on_loop_starved=action("on_loop_starved"),
    )
    for key in RETIRED_FAILSAFE_KEYS:  # old configs and flight logs: no effect now
        if fs.has(key):
            fs.raw(key)
    fs.finish()

    fl = sec.section("flight")
    idle = fl.number("idle_pwm_us", ge=vehicle.pwm_min_us, le=vehicle.pwm_max_us)
    from quadctl.core.allocation import PwmMap

    idle_thrust = PwmMap(vehicle.pwm).pwm_to_thrust_n(idle)
    if 4 * idle_thrust >= 0.5 * vehicle.weight_n:
        raise fl.error(
            f"{idle:g} µs gives {4 * idle_thrust:.1f} N in all, half the weight or more: "
            "idle must not lift",
            "idle_pwm_us",
        )
    fence_min = fl.vec3("fence_min_m")
    fence_max = fl.vec3("fence_max_m")
    if not all(a < b for a, b in zip(fence_min, fence_max, strict=True)):
        raise fl.error(
            f"fence_min_m {fence_min} must be below fence_max_m {fence_max}", "fence_max_m"
        )
    flight = FlightParams(
        idle_pwm_us=idle,
        takeoff_alt_m=fl.number("takeoff_alt_m", gt=0.0, le=100.0),
        climb_speed_m_s=fl.number("climb_speed_m_s", gt=0.0, le=5.0),
        descent_speed_m_s=fl.number("descent_speed_m_s", gt=0.0, le=3.0),
        max_speed_m_s=fl.number("max_speed_m_s", gt=0.0, le=20.0),
        fence_min_m=fence_min,
        fence_max_m=fence_max,
    )
    fl.finish()
    daemon = DaemonParams(
        link=link,
        failsafe=failsafe,
        flight=flight,
        socket_path=_string(sec, "socket_path"),
        socket_group=_optional_str(sec, "socket_group"),
        log_dir=_string(sec, "log_dir"),
        log_required=_boolean(sec, "log_required"),
        audit=sec.choice("audit", AUDIT_MODES),
        live=_live(sec.section("live"), loop_rate_hz) if sec.has("live") else LIVE_OFF,
    )
    sec.finish()
    return daemon


def _live(sec: Section, loop_rate_hz: float) -> LiveParams:
    live = LiveParams(
        enabled=_boolean(sec, "enabled"),
        host=_string(sec, "host"),
        port=sec.integer("port", ge=1, le=65535),
        tick_rate_hz=sec.number("tick_rate_hz", gt=0.0, le=loop_rate_hz),
    )
    sec.finish()
    return live


def _boolean(sec: Section, key: str) -> bool:
    value = sec.raw(key)
    if not isinstance(value, bool):
        raise sec.error(f"expected true or false, got {value!r}", key)
    return value


def parse_config(data: object, source: str, document: str = "") -> Config:
    top = Section(data, "", source)
    vehicle = _vehicle(top.section("vehicle"))
    loop_sec = top.section("loop")
    loop = LoopParams(
        rate_hz=loop_sec.number("rate_hz", ge=LOOP_RATE_RANGE_HZ[0], le=LOOP_RATE_RANGE_HZ[1])
    )
    loop_sec.finish()
    gains_sec = top.section("gains")
    gains = _gains(gains_sec, vehicle, loop.rate_hz)
    attitude_target_gains: dict[str, Gains] = {}
    if top.has("attitude_target_gains"):
        per_profile = top.section("attitude_target_gains")
        for profile in (name for name, f in PROFILES.items() if f.attitude_targets):
            if not per_profile.has(profile):
                continue
            over = per_profile.section(profile)
            for key in over.data:
                if key not in POSITION_GAIN_KEYS:
                    raise over.error(
                        "not a gain of the position subsystem (the autopilot flies the "
                        f"attitude in this profile); one of {', '.join(POSITION_GAIN_KEYS)}",
                        str(key),
                    )
            # The schedule and the lead are for quadctl's own attitude loop: off where the
            # autopilot flies the attitude (the quiet set's k2 of 14/s would meet its loop).
            own = {k: v for k, v in gains_sec.data.items() if k not in ("schedule", "motor_lead_s")}
            merged = Section({**own, **over.data}, over.path, source)
            attitude_target_gains[profile] = _gains(merged, vehicle, loop.rate_hz)
        per_profile.finish()
    sim_sec = top.section("sim")
    sim = SimParams(
        rate_hz=sim_sec.number("rate_hz", ge=1000.0, le=20000.0),
        motor_time_constant_s=sim_sec.number("motor_time_constant_s", ge=0.0, le=0.5),
        drag_n_per_m_s=sim_sec.number("drag_n_per_m_s", ge=0.0, le=100.0),
    )
    sim_sec.finish()
    daemon = _daemon(top.section("daemon"), vehicle, loop.rate_hz)
    top.finish()
    return Config(vehicle=vehicle, gains=gains, loop=loop, sim=sim, daemon=daemon, source=source,
                  attitude_target_gains=attitude_target_gains, document=document)  # fmt: skip


def load_config(path: str | Path) -> Config:
    """Load and validate a config file; any problem is a ConfigError naming file and key.

    A file whose top level has ``base: OTHER.yaml`` (relative to it) is that file with its
    own keys over it, mapping by mapping: a variant states only what differs, and each
    physical fact stays in one file. Errors then name the variant and its base."""
    p = Path(path)
    data, text = _read_yaml(p)
    if not (isinstance(data, dict) and "base" in data):
        return parse_config(data, str(p), text)
    merged, chain = _with_base(p, data, [p.resolve()])
    bases = ", ".join(map(str, chain))
    source = f"{p} (over {bases})"
    document = f"# {p}, its base ({bases}) merged in: what it flew with\n" + yaml.safe_dump(
        merged, sort_keys=False
    )
    return parse_config(merged, source, document)


def _with_base(
    path: Path, data: dict[Any, Any], seen: list[Path]
) -> tuple[dict[Any, Any], list[Path]]:
    """``data`` (from ``path``) with its ``base`` file's mapping under it, recursively; the
    base files in order."""
    ref = data["base"]
    if not isinstance(ref, str) or not ref.strip():
        raise ConfigError(f"{path}: base: expected the name of another config file, got {ref!r}")
    base_path = path.parent / ref
    if base_path.resolve() in seen:
        raise ConfigError(
            f"{path}: base: {ref} is already in the chain ({' -> '.join(map(str, seen))})"
        )
    if not base_path.is_file():
        raise ConfigError(f"{path}: base: {ref}: no such file ({base_path})")
    base = load_yaml(base_path)
    if not isinstance(base, dict):
        raise ConfigError(f"{base_path}: <top>: expected a mapping, got {_type_name(base)}")
    chain = [base_path]
    if "base" in base:
        base, more = _with_base(base_path, base, [*seen, base_path.resolve()])
        chain += more
    own = {k: v for k, v in data.items() if k != "base"}
    return _merge(base, own), chain


def _merge(under: dict[Any, Any], over: dict[Any, Any]) -> dict[Any, Any]:
    """``over`` on ``under``: mappings key by key, anything else (a list, a number) whole."""
    out = dict(under)
    for key, value in over.items():
        below = out.get(key)
        out[key] = (
            _merge(below, value) if isinstance(value, dict) and isinstance(below, dict) else value
        )
    return out
