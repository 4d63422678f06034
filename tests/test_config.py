"""Config loading: the default file loads; each kind of broken file names file, key and reason."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from quadctl.config import ConfigError, load_config
from tests.conftest import DEFAULT_CONFIG, REALISTIC_CONFIG, REPO


def test_default_config_loads_with_paper_values() -> None:
    cfg = load_config(DEFAULT_CONFIG)
    v = cfg.vehicle
    assert v.arm_length_m == 0.225
    assert v.rotor_inertia_kg_m2 == 3.357e-5
    assert v.yaw_torque_per_thrust_m == pytest.approx(1 / 72.17)
    assert (v.pwm.a2_us_per_n2, v.pwm.a1_us_per_n, v.pwm.a0_us) == (-13.0701, 227.6249, 1036.3)
    # RC 9..12: the channels config/ardupilot/quadctl-passthrough.parm passes to outputs 1..4
    assert [m.output_channel for m in v.motors] == [9, 10, 11, 12]
    assert cfg.loop.rate_hz == 250
    assert math.isclose(cfg.gains.tilt_max_rad, math.radians(45))


def _write(tmp_path: Path, mutate) -> Path:  # type: ignore[no-untyped-def]
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _set(path: str, value: object):  # type: ignore[no-untyped-def]
    keys = path.split(".")

    def mutate(data: dict) -> None:  # type: ignore[type-arg]
        node = data
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return mutate


def _delete(path: str):  # type: ignore[no-untyped-def]
    keys = path.split(".")

    def mutate(data: dict) -> None:  # type: ignore[type-arg]
        node = data
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]

    return mutate


BAD = [
    ("unknown key", _set("vehicle.mass_kgs", 1.3), r"vehicle\.mass_kgs: unknown key"),
    ("unknown section", _set("extras", {}), r"extras: unknown key"),
    ("missing key", _delete("vehicle.mass_kg"), r"vehicle\.mass_kg: missing required key"),
    ("missing section", _delete("gains"), r"gains: missing required key"),
    (
        "wrong type",
        _set("vehicle.mass_kg", "heavy"),
        r"vehicle\.mass_kg: expected a number, got string",
    ),
    (
        "bool is not a number",
        _set("loop.rate_hz", True),
        r"loop\.rate_hz: expected a number, got bool",
    ),
    ("NaN", _set("vehicle.mass_kg", float("nan")), r"vehicle\.mass_kg: must be finite"),
    ("infinity", _set("gains.k1", [1.0, float("inf"), 1.0]), r"gains\.k1\[1\]: must be finite"),
    ("negative mass", _set("vehicle.mass_kg", -1.0), r"vehicle\.mass_kg: must be > 0, got -1"),
    (
        "zero inertia",
        _set("vehicle.inertia_kg_m2", [0.01, 0.0, 0.02]),
        r"inertia_kg_m2\[1\]: must be > 0",
    ),
    ("non-PD gain", _set("gains.k3", [10.0, -1.0, 6.0]), r"gains\.k3\[1\]: must be > 0"),
    ("zero observer gain", _set("gains.l_att", [0.0, 1.0, 1.0]), r"gains\.l_att\[0\]: must be > 0"),
    ("vector of 2", _set("gains.k2", [1.0, 2.0]), r"gains\.k2: expected a list of 3 numbers"),
    (
        "negative switching gain",
        _set("gains.a_smc", [0.1, -0.1, 0.1]),
        r"gains\.a_smc\[1\]: must be >= 0",
    ),
    (
        "motor lag beyond reason",
        _set("vehicle.motor_time_constant_s", 2.0),
        r"vehicle\.motor_time_constant_s: ",
    ),
    (
        "disturbance filter too fast for loop",
        _set("gains.dist_filter_bw_rad_s", 300.0),
        r"gains\.dist_filter_bw_rad_s: 300 rad/s is too fast for a 250 Hz loop",
    ),
    (
        "negative disturbance filter",
        _set("gains.dist_filter_bw_rad_s", -1.0),
        r"gains\.dist_filter_bw_rad_s: ",
    ),
    (
        "velocity bias estimate as fast as the position law",
        _set("gains.velocity_bias_tau_s", 0.2),
        r"gains\.velocity_bias_tau_s: 0\.2 s would reshape the position law's dynamics",
    ),
    (
        "observer too fast for loop",
        _set("gains.l_pos", [300.0, 300.0, 300.0]),
        r"gains\.l_pos: 300/s is too fast for a 250 Hz loop",
    ),
    ("loop rate out of range", _set("loop.rate_hz", 2000), r"loop\.rate_hz: must be <= 1000"),
    (
        "heartbeat rate below the autopilot's own",
        _set("daemon.link.heartbeat_rate_hz", 0.5),
        r"daemon\.link\.heartbeat_rate_hz: must be >= 1",
    ),
    (
        "PWM polynomial not monotonic over the thrust range",
        _set("vehicle.pwm_poly_us", {"a2": -40.0, "a1": 227.6249, "a0": 1036.3}),
        r"vehicle\.pwm_poly_us: not monotonic over the thrust range: it peaks at 1360\.1 µs",
    ),
    (
        "PWM polynomial decreasing at zero",
        _set("vehicle.pwm_poly_us", {"a2": 1.0, "a1": -5.0, "a0": 1036.3}),
        r"vehicle\.pwm_poly_us\.a1: must be > 0",
    ),
    (
        "pwm_min spins motors",
        _set("vehicle.pwm_min_us", 1100),
        r"vehicle\.pwm_min_us: 1100 µs is above the zero-thrust",
    ),
    (
        "unknown frame",
        _set("vehicle.frame", "hexa"),
        r"vehicle\.frame: must be one of plus, x, custom, got 'hexa'",
    ),
    (
        "duplicate channels",
        _set("vehicle.output_channels", [1, 1, 3, 4]),
        r"vehicle\.output_channels: channels must be 4 distinct",
    ),
    (
        "motors without custom frame",
        _set("vehicle.motors", []),
        r"vehicle\.motors: only allowed with frame: custom",
    ),
    (
        "too heavy to hover",
        _set("vehicle.mass_kg", 5.0),
        r"vehicle\.mass_kg: weight 49\.05 N needs more than",
    ),
    ("tilt limit", _set("gains.tilt_max_deg", 80), r"gains\.tilt_max_deg: must be <= 60"),
    (
        "live port",
        _set("daemon.live.port", 0),
        r"daemon\.live\.port: must be in \[1, 65535\], got 0",
    ),
    (
        "live faster than the loop",
        _set("daemon.live.tick_rate_hz", 1000),
        r"daemon\.live\.tick_rate_hz: must be <= 250",
    ),
    (
        "live without its host",
        _delete("daemon.live.host"),
        r"daemon\.live\.host: missing required key",
    ),
]


@pytest.mark.parametrize(("name", "mutate", "message"), BAD, ids=[b[0] for b in BAD])
def test_broken_config_is_rejected_naming_file_key_and_reason(
    tmp_path, name, mutate, message
) -> None:  # type: ignore[no-untyped-def]
    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert text.startswith(f"{path}: "), text
    assert re.search(message, text), text


def test_custom_frame_needs_balanced_spins(tmp_path: Path) -> None:
    motors = [
        {"x_m": 0.2, "y_m": 0.0, "spin": "ccw"},
        {"x_m": 0.0, "y_m": -0.2, "spin": "ccw"},
        {"x_m": -0.2, "y_m": 0.0, "spin": "ccw"},
        {"x_m": 0.0, "y_m": 0.2, "spin": "cw"},
    ]
    path = _write(tmp_path, lambda d: d["vehicle"].update(frame="custom", motors=motors))
    with pytest.raises(ConfigError, match=r"vehicle\.motors: two motors must turn each way"):
        load_config(path)


def test_custom_frame_equal_to_preset_loads(tmp_path: Path) -> None:
    motors = [
        {"x_m": 0.225, "y_m": 0.0, "spin": "ccw"},
        {"x_m": 0.0, "y_m": -0.225, "spin": "cw"},
        {"x_m": -0.225, "y_m": 0.0, "spin": "ccw"},
        {"x_m": 0.0, "y_m": 0.225, "spin": "cw"},
    ]
    path = _write(tmp_path, lambda d: d["vehicle"].update(frame="custom", motors=motors))
    assert load_config(path).vehicle.motors == load_config(DEFAULT_CONFIG).vehicle.motors


def test_malformed_yaml_names_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("vehicle:\n  mass_kg: [1.3\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: line \d+, column \d+: malformed YAML"):
        load_config(path)


def test_duplicate_key_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(
        DEFAULT_CONFIG.read_text().replace("  mass_kg: 1.3", "  mass_kg: 1.3\n  mass_kg: 2.0")
    )
    with pytest.raises(ConfigError, match=r"dup\.yaml: line \d+.*duplicate key 'mass_kg'"):
        load_config(path)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.yaml: cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_a_config_with_a_base_is_its_base_with_its_own_keys_over_it() -> None:
    base, variant = load_config(DEFAULT_CONFIG), load_config(REALISTIC_CONFIG)
    # its own keys, inside mappings (gains keeps the base's k1, k3, ...)
    assert variant.gains.k2 == (8.0, 8.0, 12.0) and variant.gains.l_pos == (10.0, 10.0, 10.0)
    assert variant.gains.cmd_filter_bw_rad_s == 15.0 and variant.gains.dist_filter_bw_rad_s == 20.0
    assert variant.vehicle.motor_time_constant_s == 0.03
    assert (base.vehicle.frame, variant.vehicle.frame) == ("plus", "x")  # the paper's; a stock S500
    assert variant.gains.k1 == base.gains.k1 and variant.gains.k3 == base.gains.k3
    # everything else the base's: one physical fact, one file
    mine = ("motor_time_constant_s", "frame", "motors")
    assert replace(variant.vehicle, **{k: getattr(base.vehicle, k) for k in mine}) == base.vehicle
    assert variant.daemon == base.daemon and variant.sim == base.sim
    assert variant.source == f"{REALISTIC_CONFIG} (over {DEFAULT_CONFIG})"


def test_a_configs_document_loads_alone_as_the_same_config(tmp_path: Path) -> None:
    # What a flight log attaches (replay --rerun loads it from a temporary file, where a
    # relative base would not resolve): the merged mapping for a variant, the text otherwise.
    assert load_config(DEFAULT_CONFIG).document == DEFAULT_CONFIG.read_text()
    variant = load_config(REALISTIC_CONFIG)
    alone = tmp_path / "config.yaml"
    alone.write_text(variant.document)
    assert "base" not in yaml.safe_load(variant.document)
    reloaded = load_config(alone)
    assert (reloaded.vehicle, reloaded.gains, reloaded.loop, reloaded.sim, reloaded.daemon) == (
        variant.vehicle, variant.gains, variant.loop, variant.sim, variant.daemon
    )  # fmt: skip


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("base: nope.yaml\n", r"v\.yaml: base: nope\.yaml: no such file"),
        ("base: v.yaml\n", r"v\.yaml: base: v\.yaml is already in the chain"),
        ("base: [1]\n", r"v\.yaml: base: expected the name of another config file, got \[1\]"),
        (f"base: {DEFAULT_CONFIG}\ngains:\n  k2: [1, 2]\n",
         rf"v\.yaml \(over {re.escape(str(DEFAULT_CONFIG))}\): gains\.k2: expected a list of 3"),
        (f"base: {DEFAULT_CONFIG}\ngains:\n  k9: 1\n", r"v\.yaml \(over .*\): gains\.k9: unknown key"),
    ],
    ids=["missing", "itself", "not-a-name", "bad-value", "unknown-key"],
)  # fmt: skip
def test_a_bad_base_names_the_file_the_key_and_what_is_wrong(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "v.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_every_shipped_config_loads_and_only_the_papers_vehicle_is_a_placeholder() -> None:
    """Each file under config/ that is a vehicle config loads; vehicle.placeholder is
    optional, set by s500.yaml (and so every file over it), absent from the SITL vehicles."""
    configs = sorted((REPO / "config").glob("*.yaml")) + sorted(
        (REPO / "config" / "sitl").glob("*.yaml")
    )
    assert len(configs) >= 4
    for path in configs:
        loaded = load_config(path)
        assert bool(loaded.vehicle.placeholder) == (path.parent.name != "sitl"), path
