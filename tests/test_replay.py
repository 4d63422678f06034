"""Replay on logs of real flights in this suite (one complete, one cut by SIGKILL): the summary
matches numbers computed independently from the raw MCAP, and --rerun reproduces the
logged motor commands exactly."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from quadctl.recorder import read_log
from quadctl.recorder.channels import foxglove_log
from quadctl.recorder.layout import TICK_LAYOUT
from quadctl.recorder.reader import platform_id
from quadctl.tools.replay import RERUN_TOLERANCE_US
from quadctl.tools.summary import summarize
from tests.conftest import DEFAULT_CONFIG

TRACKING = 5  # State.TRACKING's index in the log


@pytest.fixture(scope="module")
def flights(circle_flights: dict[str, Path]) -> dict[str, Path]:
    return circle_flights


def _raw_ticks(path: Path) -> list[Any]:
    """/tick straight from the file with the mcap library and its stock ROS 2 decoder
    (mcap-ros2-support), not our reader: one decoded message a tick."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [dec for _, _, _, dec in reader.iter_decoded_messages(topics=["/tick"])]


def test_summary_matches_an_independent_computation(flights: dict[str, Path]) -> None:
    path = flights["complete"]
    s = summarize(read_log(path), skip_tracking_s=2.0)
    ticks = _raw_ticks(path)
    lat = np.array([tk.timing.lateness_s for tk in ticks]) * 1e3
    t = np.array([tk.timing.t_s for tk in ticks])
    assert s.ticks == len(ticks)
    assert s.duration_s == pytest.approx(t[-1] - t[0], abs=1e-12)
    assert s.lateness_p99_ms == pytest.approx(np.percentile(lat, 99), abs=1e-12)
    assert s.overruns == ticks[-1].timing.overruns
    # tracking RMS from the state and the reference, the same ticks chosen by hand
    state = np.array([tk.timing.state for tk in ticks])
    idx = np.flatnonzero(state == TRACKING)
    sel = idx[t[idx] >= t[idx[0]] + 2.0]
    err = np.array([ticks[i].reference.pos_m for i in sel]) - np.array(
        [ticks[i].state.pos_m for i in sel]
    )
    assert s.rms_err_m == pytest.approx(float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), rel=1e-12)
    # the flight itself: 1.54 cm in three runs beside two busy loops; bound 1.5 times that
    assert s.rms_err_m < 0.023


def test_rerun_with_the_flights_config_is_bit_for_bit(flights: dict[str, Path]) -> None:
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["complete"]), "--rerun"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("rerun"))
    n = int(line.split(": ")[1].split()[0])
    assert n > 2000 and f"{n} identical" in line and line.endswith("bit for bit")


NO_FMA = "glibc.cpu.hwcaps=-FMA"  # glibc's maths as on a CPU without FMA (recorder._libm)


def test_a_rerun_on_a_cpu_without_fma_differs_in_the_last_bits_and_holds_the_tolerance(
    flights: dict[str, Path],
) -> None:
    """Another CPU, reproduced on this one: glibc told to run its non-FMA maths. The re-run
    knows it is another platform, differs (the proof the reproduction took effect) and
    holds within RERUN_TOLERANCE_US; measured 1.7e-11 us, the bound 6e4 times that."""
    here = platform_id()
    if not here.startswith("x86_64;") or "; glibc " not in here or " fma;" not in here:
        pytest.skip(f"needs glibc's FMA maths on x86-64 to turn off; this is {here}")
    env = {**os.environ, "GLIBC_TUNABLES": NO_FMA}
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["complete"]), "--rerun"],
                         capture_output=True, text=True, timeout=120, env=env)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    assert "no-fma" in res.stdout and f"must hold within {RERUN_TOLERANCE_US:g} us" in res.stdout
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("rerun"))
    ticks, identical = int(line.split(": ")[1].split()[0]), int(line.split(", ")[1].split()[0])
    diff_us = float(line.split("max |ΔPWM| ")[1].split()[0])
    assert identical < ticks and 0.0 < diff_us <= RERUN_TOLERANCE_US, line


def test_rerun_with_other_gains_shows_the_difference(flights: dict[str, Path]) -> None:
    cfg = yaml.safe_load(DEFAULT_CONFIG.read_text())
    cfg["gains"]["k2"] = [6.0, 6.0, 6.0]
    other = flights["tmp"] / "other.yaml"
    other.write_text(yaml.safe_dump(cfg))
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["complete"]), "--rerun",
                          "--config", str(other)], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "other gains vs flown: ΔPWM RMS" in res.stdout
    assert "bit for bit" not in res.stdout


def test_cut_log_replays_and_exports(flights: dict[str, Path]) -> None:
    out = flights["tmp"] / "csv"
    png = flights["tmp"] / "cut.png"
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(flights["cut"]), "--csv", str(out),
                          "--plot", str(png), "--rerun"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    assert "cut short (read by streaming)" in res.stdout
    assert "bit for bit" in res.stdout  # what survived the cut still re-runs exactly
    log = read_log(flights["cut"])
    with (out / "motors.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0][:3] == ["log_time_ns", "thrust_n_0", "thrust_n_1"]
    assert len(rows) - 1 == len(log.messages["/motors"])
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert {p.name for p in out.iterdir()} >= {
        "state.csv",
        "reference.csv",
        "events.csv",
        "timing.csv",
    }


def test_replay_of_a_missing_file_exits_6(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(tmp_path / "no.mcap")],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 6 and "no.mcap: No such file or directory" in res.stderr


def _reject(constant: str) -> float:
    raise ValueError(f"not JSON: {constant}")


def test_every_message_of_a_flight_decodes_with_stock_decoders(flights: dict[str, Path]) -> None:
    """Every message of a real flight's MCAP decodes with the stock decoder of its encoding,
    as Foxglove would: JSON (its schemas too) with a strict parser, which takes no NaN or
    Infinity (a viewer's JSON.parse rejects them); CDR with mcap-ros2-support. A value the
    tick did not have is NaN in the CDR tick, NaN again through read_log."""
    path = flights["complete"]
    nan_refs = 0
    encodings: dict[str, str] = {}
    ros2 = DecoderFactory()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for stored in summary.schemas.values():
            if stored.encoding == "jsonschema":
                json.loads(stored.data, parse_constant=_reject)
            else:
                assert stored.encoding == "ros2msg", stored
        for schema, channel, message in reader.iter_messages():
            encodings[channel.topic] = channel.message_encoding
            if channel.message_encoding == "json":
                json.loads(message.data, parse_constant=_reject)
                continue
            decode = ros2.decoder_for(channel.message_encoding, schema)
            assert decode is not None, channel
            if np.isnan(decode(message.data).reference.pos_m[0]):
                nan_refs += 1
    assert encodings == {"/tick": "cdr", "/tf": "json", "/log": "json", "/events": "json",
                         "/link": "json"}  # fmt: skip
    assert nan_refs > 0  # the idle ticks after the arm and after touchdown have no reference
    log = read_log(path)
    uncontrolled = [
        ref for ref, m in zip(log.topic("/reference"), log.topic("/motors"), strict=True)
        if not m["controlled"]
    ]  # fmt: skip
    assert len(uncontrolled) == nan_refs
    assert all(np.isnan(ref["pos_m"]).all() for ref in uncontrolled)


OLD_LOG = Path(__file__).parent / "data" / "flight-0.5.mcap"  # 1.7 s of a 0.5 circle flight


def test_a_log_of_an_earlier_version_still_replays_and_reruns_within_the_tolerance(
    tmp_path: Path,
) -> None:
    """0.5 logged one JSON channel per part, and not the platform it flew on; it reads,
    re-runs to within RERUN_TOLERANCE_US (bit for bit only on a machine like the one that
    flew: on this AMD EPYC 14 of 375 ticks are identical, the rest within 5e-12 us),
    exports, and ``--repair`` writes it anew in this version's format with every float64
    value kept exactly and every float32 one to its precision."""
    fixed = tmp_path / "fixed.mcap"
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(OLD_LOG), "--rerun",
                          "--csv", str(tmp_path / "csv"), "--repair", str(fixed)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("rerun"))
    assert int(line.split(": ")[1].split()[0]) > 300, line
    max_diff_us = float(line.split("max |ΔPWM| ")[1].split()[0])
    assert max_diff_us <= RERUN_TOLERANCE_US, line
    if not line.endswith("bit for bit"):
        assert "an unrecorded platform" in res.stdout and "must hold within 1e-06 us" in res.stdout
    assert (tmp_path / "csv" / "state.csv").exists()
    old, new = read_log(OLD_LOG), read_log(fixed)
    for topic, fields in TICK_LAYOUT:
        assert len(new.messages[topic]) == len(old.messages[topic]) == 425
        for (t_old, a), (t_new, b) in zip(old.messages[topic], new.messages[topic], strict=True):
            assert t_old == t_new
            for name, _, kind in fields:
                x = np.asarray(a[name], dtype=float)
                want = x.astype(np.float32).astype(float) if kind == "float32" else x
                np.testing.assert_array_equal(np.asarray(b[name], dtype=float), want, err_msg=name)
    assert [e for _, e in new.messages["/events"]] == [e for _, e in old.messages["/events"]]
    res = subprocess.run([sys.executable, "-m", "quadctl.cli", "replay", str(fixed), "--rerun"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    # The repaired file keeps the flight's metadata (no platform): the same verdict as above.
    assert res.returncode == 0, res.stdout + res.stderr
    again = next(ln for ln in res.stdout.splitlines() if ln.startswith("rerun"))
    assert float(again.split("max |ΔPWM| ")[1].split()[0]) == max_diff_us, again


def test_the_3d_panel_frames_follow_the_vehicle_and_the_reference(flights: dict[str, Path]) -> None:
    """/tf carries foxglove.FrameTransform world → base_link at the tick's position and
    attitude (the quaternion's rotation matrix is R = Rz(ψ) Ry(θ) Rx(φ) of the logged
    Euler angles, to 1e-12), and world → reference at the reference, at 50 Hz."""
    log = read_log(flights["complete"])
    ticks = {t: (s, r) for (t, s), (_, r) in zip(log.messages["/state"], log.messages["/reference"],
                                                strict=True)}  # fmt: skip
    tfs = log.messages["/tf"]
    body = [(t, tf) for t, tf in tfs if tf["child_frame_id"] == "base_link"]
    ref = [(t, tf) for t, tf in tfs if tf["child_frame_id"] == "reference"]
    duration_s = (log.messages["/state"][-1][0] - log.messages["/state"][0][0]) / 1e9
    assert len(body) == pytest.approx(50 * duration_s, rel=0.05)
    assert len(ref) > 0.5 * len(body)  # the reference exists while controlled
    for t, tf in body:
        state = ticks[t][0]
        assert tf["parent_frame_id"] == "world"
        assert tf["timestamp"]["sec"] * 10**9 + tf["timestamp"]["nsec"] == t
        tr = tf["translation"]
        assert [tr["x"], tr["y"], tr["z"]] == state["pos_m"]
        q = tf["rotation"]
        x, y, z, w = q["x"], q["y"], q["z"], q["w"]
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        phi, theta, psi = state["euler_rad"]
        rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        ry = np.array(
            [[np.cos(theta), 0, np.sin(theta)], [0, 1, 0], [-np.sin(theta), 0, np.cos(theta)]]
        )
        rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
        np.testing.assert_allclose(rot, rz @ ry @ rx, atol=1e-12)
    for t, tf in ref:
        tr = tf["translation"]
        assert [tr["x"], tr["y"], tr["z"]] == ticks[t][1]["pos_m"]


@pytest.mark.parametrize(
    ("event", "level"),
    [
        ({"kind": "failsafe", "reason": "telemetry stale", "action": "land"}, 3),
        ({"kind": "command", "cmd": "arm", "ok": False, "error": "autopilot refused"}, 4),
        ({"kind": "log", "message": "ERROR writing: ENOSPC"}, 4),
        ({"kind": "transition", "from": "ready", "to": "armed", "reason": "armed"}, 2),
        ({"kind": "command", "cmd": "arm", "ok": True, "error": None}, 2),
        ({"kind": "motors", "message": "motor commands chattering …", "chattering": True}, 3),
        ({"kind": "motors", "message": "motor commands settled …", "chattering": False}, 2),
    ],
)
def test_each_kind_of_event_has_its_log_panel_level(event: dict[str, Any], level: int) -> None:
    """foxglove.Log levels: a failsafe and chattering motors are warnings, an error an error,
    the rest info (the
    shared flights have no failsafe and no error line, so this is where those are seen)."""
    assert foxglove_log({**event, "t_s": 1.0}, 0)["level"] == level


def test_every_event_is_a_line_of_the_log_panel(flights: dict[str, Path]) -> None:
    """/log holds each /events record as foxglove.Log, at its time, failsafes as warnings."""
    log = read_log(flights["complete"])
    events, lines = log.messages["/events"], log.messages["/log"]
    assert len(lines) == len(events) > 5
    for (t, event), (t_line, line) in zip(events, lines, strict=True):
        assert t_line == t and line["timestamp"]["sec"] * 10**9 + line["timestamp"]["nsec"] == t
        assert line["message"].startswith(f"{event['kind']}: ") and line["name"] == "quadctl"
        # foxglove.Log levels: 4 error (an event with an error), 3 warning (a failsafe), 2 info
        error = bool(event.get("error")) or str(event.get("message", "")).startswith("ERROR")
        assert line["level"] == (4 if error else 3 if event["kind"] == "failsafe" else 2), event
    assert any(line["message"].startswith("transition: ") for _, line in lines)


LAYOUT = Path(__file__).parent.parent / "config" / "foxglove" / "quadctl-flight.json"


def _resolve(msg: Any, path: str) -> Any:
    """A Foxglove message path's field part (``.a.b[2]``) on a decoded message."""
    for part in path.strip(".").split("."):
        name, _, index = part.partition("[")
        msg = getattr(msg, name)
        if index:
            msg = msg[int(index.rstrip("]"))]
    return msg


def test_the_foxglove_layout_plots_fields_that_a_flight_has(flights: dict[str, Path]) -> None:
    """The shipped layout is strict JSON; every plotted path names a topic of a real
    flight's log and a numeric field of its decoded message (by the stock ROS 2 decoder);
    the 3D panel follows a frame /tf carries and the Log panel reads /log."""
    layout = json.loads(LAYOUT.read_text(), parse_constant=_reject)
    panels = layout["configById"]
    paths = [p["value"] for cfg in panels.values() for p in cfg.get("paths", [])]
    assert len(paths) >= 20
    with flights["complete"].open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        tick = next(dec for _, _, _, dec in reader.iter_decoded_messages(topics=["/tick"]))
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic == "/tick", path
        assert isinstance(_resolve(tick, fields), float | int), path
    (scene,) = [cfg for key, cfg in panels.items() if key.startswith("3D!")]
    assert scene["followTf"] == "base_link"
    (events,) = [cfg for key, cfg in panels.items() if key.startswith("RosOut!")]
    assert events["topicToRender"] == "/log"
    ids = set(panels)

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(ids)


def test_a_tick_beyond_float32_or_uint32_still_encodes_and_decodes() -> None:
    """A diverging estimate beyond float32's range is logged as ±inf, not an error in the
    tick; a tick counter past 2**32 (50 days at 1 kHz) fits; the stock decoder agrees."""
    from mcap.records import Schema

    from quadctl.recorder.layout import (
        TICK_SCHEMA_NAME,
        TickDecoder,
        encode_tick,
        join_tick,
        split_tick,
        tick_schema_text,
    )

    values = join_tick({})  # NaN floats, zero counters and flags
    tick = split_tick(values)
    tick["/timing"]["tick"] = 2**40
    tick["/observer"]["dist_att_rad_s2"] = [1e39, -1e39, 1.5]
    tick["/state"]["pos_m"] = [1e39, 2.0, 3.0]  # float64: kept as it is
    data = encode_tick(join_tick(tick))
    ours = TickDecoder(tick_schema_text())(data)
    assert ours["/timing"]["tick"] == 2**40
    assert ours["/observer"]["dist_att_rad_s2"] == [np.inf, -np.inf, 1.5]
    assert ours["/state"]["pos_m"] == [1e39, 2.0, 3.0]
    schema = Schema(id=1, name=TICK_SCHEMA_NAME, encoding="ros2msg",
                    data=tick_schema_text().encode())  # fmt: skip
    decode = DecoderFactory().decoder_for("cdr", schema)
    assert decode is not None
    stock = decode(data)
    assert stock.timing.tick == 2**40 and list(stock.observer.dist_att_rad_s2[:2]) == [
        np.inf,
        -np.inf,
    ]
    assert np.isnan(stock.reference.pos_m[0])


def test_each_field_of_the_tick_record_lands_where_the_stock_decoder_reads_it() -> None:
    """The record is declared once (recorder.TickRecord's groups): packing it and reading the
    message back with the stock ROS 2 decoder gives every field its own value, by name."""
    from mcap.records import Schema

    from quadctl.recorder.layout import (
        F4,
        TICK_GROUPS,
        TICK_LAYOUT,
        TICK_SCHEMA_NAME,
        TickRecord,
        tick_schema_text,
    )

    # a distinct value per field: integers (exact in float32) and flags
    counter = iter(range(1, 1000))

    def value(width: int, kind: str) -> Any:
        if kind == "bool":
            return True
        if width == 1:
            return next(counter)
        return tuple(float(next(counter)) for _ in range(width))

    groups = [
        group(*(value(width, kind) for _, width, kind in fields))
        for (_, group), (_, fields) in zip(TICK_GROUPS, TICK_LAYOUT, strict=True)
    ]
    record = TickRecord(*groups)
    schema = Schema(id=1, name=TICK_SCHEMA_NAME, encoding="ros2msg",
                    data=tick_schema_text().encode())  # fmt: skip
    decode = DecoderFactory().decoder_for("cdr", schema)
    assert decode is not None
    stock = decode(record.pack())
    for (topic, fields), group in zip(TICK_LAYOUT, groups, strict=True):
        message = getattr(stock, topic.strip("/"))
        for (name, width, kind), expected in zip(fields, group, strict=True):
            got = getattr(message, name)
            got = tuple(got) if width > 1 else got
            assert got == expected, (topic, name, kind == F4)
