"""What a ground station on the autopilot's other link sees of a flight (its attitude, its
own position estimate, its heartbeat), recorded as it comes, and a fault flight judged from
that alone: never from the daemon's log, which a killed daemon does not finish.

The tier's fault flights (``session.Session.fault_flight``) record a ``Track`` and save it
in the report; ``judge`` turns it into the numbers the tests bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
# The vehicle is on the ground once its estimate is this close to the height it rested at.
TOUCHDOWN_HEIGHT_M = 0.10
# The touchdown speed: the fastest descent from this long before the touchdown to a little
# after it (the estimate's last samples before the ground stops it).
TOUCHDOWN_WINDOW_S = (0.3, 0.2)
# The take-off point: the estimate over this long before the first armed heartbeat. The
# daemon takes the estimate as its arm completes; on ArduCopter SITL the estimate moves
# about 1 cm in the second around the arm, so a sample from before the arm command is not
# where the trajectory is.
ARM_WINDOW_S = 0.25


@dataclass
class Track:
    att: list[tuple[float, float, float]] = field(default_factory=list)  # t, roll, pitch (rad)
    pos: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    # t, north, east, down (m), down speed (m/s): LOCAL_POSITION_NED
    hb: list[tuple[float, bool, int]] = field(default_factory=list)  # t, armed, custom mode

    def record(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.att.append((now, float(msg.roll), float(msg.pitch)))
        elif kind == "LOCAL_POSITION_NED":
            self.pos.append((now, float(msg.x), float(msg.y), float(msg.z), float(msg.vz)))
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.hb.append((now, bool(msg.base_mode & ARMED), int(msg.custom_mode)))

    def armed_at(self, t: float) -> bool | None:
        before = [armed for ts, armed, _ in self.hb if ts <= t]
        return before[-1] if before else None

    def as_json(self) -> dict[str, Any]:
        return {"att": self.att, "pos": self.pos, "hb": self.hb}


def judge(track: dict[str, Any], t_fault: float, ground_down_m: float) -> dict[str, Any]:
    """The fault flight's numbers: the largest tilt after the fault (deg), touchdown (s after
    the fault) and its speed (m/s), the largest horizontal distance from where the fault
    found the vehicle (m), the disarm (s after touchdown), whether it armed again after that,
    and the modes the heartbeat showed after the fault. ``ground_down_m``: the estimate's
    down coordinate where the vehicle rested before the take-off."""
    att = [a for a in track["att"] if a[0] >= t_fault]
    pos = [p for p in track["pos"] if p[0] >= t_fault]
    hb = [h for h in track["hb"] if h[0] >= t_fault]
    tilts = [math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))
             for _, r, p in att]  # fmt: skip
    out: dict[str, Any] = {
        "tilt_max_deg": max(tilts, default=None),
        "modes": sorted({m for _, _, m in hb}),
        "touchdown_s": None,
        "touchdown_speed_m_s": None,
        "horizontal_max_m": None,
        "disarm_after_touchdown_s": None,
        "armed_again": None,
    }
    if not pos:
        return out
    t0, n0, e0 = pos[0][0], pos[0][1], pos[0][2]
    landed = next(
        (p for p in pos if ground_down_m - p[3] <= TOUCHDOWN_HEIGHT_M and p[0] > t0), None
    )
    disarm = next((h for h in hb if not h[1]), None)
    end = disarm[0] if disarm is not None else pos[-1][0]
    out["horizontal_max_m"] = max(math.hypot(p[1] - n0, p[2] - e0) for p in pos if p[0] <= end)
    if landed is not None:
        t_td = landed[0]
        lo, hi = t_td - TOUCHDOWN_WINDOW_S[0], t_td + TOUCHDOWN_WINDOW_S[1]
        out["touchdown_s"] = t_td - t_fault
        out["touchdown_speed_m_s"] = max(p[4] for p in pos if lo <= p[0] <= hi)
        if disarm is not None:
            out["disarm_after_touchdown_s"] = disarm[0] - t_td
    if disarm is not None:
        out["armed_again"] = any(h[1] for h in hb if h[0] > disarm[0])
    return out


def at_arm_ned_m(track: dict[str, Any]) -> tuple[float, float, float] | None:
    """The estimate's (north, east, down) as the vehicle armed: the take-off point that
    quadctl's trajectories are relative to. None without an armed heartbeat."""
    arm = next((t for t, armed, _ in track["hb"] if armed), None)
    near = [p[1:4] for p in track["pos"] if arm is not None and arm - ARM_WINDOW_S <= p[0] <= arm]
    if not near:
        return None
    n, e, d = (sum(c) / len(near) for c in zip(*near, strict=True))
    return n, e, d


def path_rms_m(
    track: dict[str, Any],
    base_ned_m: tuple[float, float, float],
    t0: float,
    span_s: float,
    center_up_m: tuple[float, float, float] = (0.0, 0.0, 1.0),
    radius_m: float = 0.5,
) -> float | None:
    """RMS distance of the estimate from a horizontal circle (its path, not the reference
    in time: a lag along the circle does not count), over ``span_s`` from ``t0``.
    ``center_up_m`` is (east, north, up) from ``base_ned_m``, the point the trajectory is
    relative to (quadctl's take-off point: ``at_arm_ned_m``); None without samples
    there."""
    n0, e0, d0 = base_ned_m
    cx, cy, cz = center_up_m
    sq = []
    for t, n, e, d, _ in track["pos"]:
        if t0 <= t <= t0 + span_s:
            x, y, z = e - e0 - cx, n - n0 - cy, (d0 - d) - cz
            sq.append((math.hypot(x, y) - radius_m) ** 2 + z * z)
    return math.sqrt(sum(sq) / len(sq)) if sq else None
