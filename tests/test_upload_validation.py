"""Upload validation: each bad trajectory is refused with a specific message, and the
trajectory accepted before stays in place."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from quadctl.daemon import FlightDaemon
from quadctl.trajectory_file import load_trajectory_file
from tests.conftest import DEFAULT_CONFIG, REPO
from tests.rig import rig

GOOD = {
    "trajectory": {
        "type": "circle",
        "center_m": [0, 0, 1],
        "radius_m": 0.5,
        "period_s": 40,
        "duration_s": 40,
    }
}


def _circle(**over: Any) -> dict[str, Any]:
    return {"trajectory": {**GOOD["trajectory"], **over}}


def _wp(points: list[dict[str, Any]]) -> dict[str, Any]:
    return {"trajectory": {"type": "waypoints", "points": points}}


BAD: list[tuple[str, Any, str]] = [
    ("NaN", _circle(radius_m=float("nan")), "trajectory.radius_m: must be finite"),
    ("infinite centre", _circle(center_m=[0, float("inf"), 1]), r"center_m[1]: must be finite"),
    (
        "decreasing time",
        _wp(
            [
                {"t_s": 0, "pos_m": [0, 0, 1]},
                {"t_s": 5, "pos_m": [1, 0, 1]},
                {"t_s": 3, "pos_m": [0, 0, 1]},
            ]
        ),
        "points[2].t_s: times must increase: 3 s after 5 s",
    ),
    (
        "outside the fence",
        _circle(radius_m=5.0, period_s=100),
        "leaves the geofence at t = 0.00 s: y = 5.00 m",
    ),
    ("too fast", _circle(period_s=1.0), "too fast at t = 0.00 s: 3.14 m/s > limit 2 m/s"),
    (
        "needs too much tilt",
        _wp([{"t_s": 0, "pos_m": [0, 0, 1]}, {"t_s": 0.8, "pos_m": [1.2, 0, 1]}]),
        "of tilt, more than 32°",
    ),
    ("malformed YAML", "trajectory: {type: circle, radius_m: [", "malformed YAML"),
    (
        "wrong type",
        _circle(radius_m="big"),
        "trajectory.radius_m: expected a number, got string 'big'",
    ),
    (
        "unknown shape",
        _circle(type="spiral"),
        "trajectory.type: must be one of circle, lemniscate, hover, waypoints",
    ),
    ("unknown key", _circle(radius=0.5), "trajectory.radius: unknown key"),
    (
        "missing key",
        {"trajectory": {"type": "circle"}},
        "trajectory.center_m: missing required key",
    ),
    ("not a mapping", [1, 2, 3], "<top>: expected a mapping, got list"),
    ("endless", _circle(duration_s=1e9), "trajectory.duration_s: must be <= 3600"),
]


@pytest.fixture()
def daemon() -> FlightDaemon:
    from quadctl.config import load_config

    return FlightDaemon(
        load_config(DEFAULT_CONFIG), socket_path="/nonexistent/unused.sock", socket_group=None
    )


def _upload(d: FlightDaemon, payload: Any, source: str) -> dict[str, Any]:
    return asyncio.run(d.handle_request({"cmd": "upload", "trajectory": payload, "source": source}))


@pytest.mark.parametrize(("name", "payload", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_upload_is_refused_and_the_accepted_one_stays(
    daemon: FlightDaemon, name: str, payload: Any, message: str
) -> None:
    assert _upload(daemon, GOOD, "good.yaml")["ok"]
    reply = _upload(daemon, payload, "bad.yaml")
    assert reply["ok"] is False
    assert reply["error"].startswith("bad.yaml: "), reply
    assert message in reply["error"], reply
    assert daemon.uploaded_source == "good.yaml"
    assert daemon.uploaded is not None and daemon.uploaded.duration_s == 40


def test_shipped_trajectory_files_are_valid(daemon: FlightDaemon) -> None:
    from quadctl.trajectory_file import validate

    for path in sorted((REPO / "config" / "trajectories").glob("*.yaml")):
        validate(load_trajectory_file(path), daemon.limits, str(path))


def test_start_before_upload_and_arm_in_wrong_state_are_refused(daemon: FlightDaemon) -> None:
    reply = asyncio.run(daemon.handle_request({"cmd": "start"}))
    assert reply == {
        "ok": False,
        "error": "start needs state hold (after take-off), not disconnected",
    }
    reply = asyncio.run(daemon.handle_request({"cmd": "arm"}))
    assert reply["ok"] is False and reply["error"].startswith("cannot arm in state disconnected")
    assert asyncio.run(daemon.handle_request({"cmd": "fly"}))["error"] == "unknown command 'fly'"


def test_upload_over_the_socket_is_validated(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        r.wait_state({"ready"}, 20)
        assert r.upload(GOOD, "good")["ok"]
        reply = r.upload(_circle(period_s=1.0), "fast")
        assert reply == {
            "ok": False,
            "error": "fast: too fast at t = 0.00 s: 3.14 m/s > limit 2 m/s",
        }
        assert r.call("status")["trajectory"]["source"] == "good"
