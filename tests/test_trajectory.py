"""Trajectories: analytic derivatives against central differences; eq. 84 values; sequencing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadctl.core.trajectory import (
    Circle,
    Hover,
    Lemniscate,
    Quintic,
    Segment,
    TrajectorySequence,
    brake,
    landing,
    paper_circle,
    takeoff,
)

SHAPES = {
    "hover": Hover((1.0, 2.0, 3.0), yaw_rad=0.5),
    "paper circle": paper_circle(),
    "circle": Circle((1.0, -1.0, 2.0), 1.5, 12.0, phase_rad=0.3),
    "lemniscate": Lemniscate((0.0, 0.0, 1.5), 1.0, 20.0),
    "segment": Segment((0.0, 0.0, 0.0), (2.0, -1.0, 3.0), 4.0, 0.0, 1.0),
    "quintic join": Quintic(
        (0.0, 0.0, 1.0), (0.0, 0.5, 1.0), (0.3, -0.1, 0.0), (0.0, -0.2, 0.1), 4.0, 0.0, 0.5
    ),
    "brake": brake(Circle((0.0, 0.0, 1.0), 1.0, 10.0).sample(1.0), decel_m_s2=0.15),
}


@pytest.mark.parametrize("name", SHAPES)
def test_derivatives_match_finite_differences(name: str) -> None:
    traj = SHAPES[name]
    h = 1e-5
    for t in np.linspace(0.1, 3.9, 17):
        a, b, c = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        vel = (np.array(c.pos_m) - np.array(a.pos_m)) / (2 * h)
        acc = (np.array(c.vel_m_s) - np.array(a.vel_m_s)) / (2 * h)
        # Central differences are O(h²) ≈ 1e-10 accurate; 1e-6 leaves room for round-off / h.
        assert b.vel_m_s == pytest.approx(vel, abs=1e-6)
        assert b.acc_m_s2 == pytest.approx(acc, abs=1e-6)
        assert b.yaw_rate_rad_s == pytest.approx((c.yaw_rad - a.yaw_rad) / (2 * h), abs=1e-6)
        assert b.yaw_acc_rad_s2 == pytest.approx(
            (c.yaw_rate_rad_s - a.yaw_rate_rad_s) / (2 * h), abs=1e-6
        )


def test_paper_circle_is_eq84() -> None:
    traj = paper_circle()
    for t in (0.0, 7.0, 10.0, 33.3):
        ref = traj.sample(t)
        assert ref.pos_m == pytest.approx(
            (0.5 * math.sin(2 * math.pi * t / 40), 0.5 * math.cos(2 * math.pi * t / 40), 1.0),
            abs=1e-15,
        )
        assert ref.yaw_rad == 0.0


def test_segment_starts_and_ends_at_rest() -> None:
    seg = takeoff((0.5, 0.5, 0.0), 1.0, 3.0)
    for t in (0.0, 3.0):
        ref = seg.sample(t)
        assert ref.vel_m_s == pytest.approx((0, 0, 0), abs=1e-15)
        assert ref.acc_m_s2 == pytest.approx((0, 0, 0), abs=1e-15)
    assert seg.sample(3.0).pos_m == pytest.approx((0.5, 0.5, 1.0))
    assert seg.sample(10.0).pos_m == pytest.approx((0.5, 0.5, 1.0))  # holds the end


def test_sequence_joins_parts_in_time() -> None:
    up = takeoff((0.0, 0.5, 0.0), 1.0, 2.0)
    down = landing((0.0, 0.5, 1.0), 0.0, 2.0)
    seq = TrajectorySequence([up, Hover((0.0, 0.5, 1.0), duration_s=1.0), down])
    assert seq.duration_s == 5.0
    assert seq.sample(1.0).pos_m == up.sample(1.0).pos_m
    assert seq.sample(2.5).pos_m == (0.0, 0.5, 1.0)
    assert seq.sample(4.0).pos_m == down.sample(1.0).pos_m
    assert seq.sample(9.0).pos_m == pytest.approx((0.0, 0.5, 0.0))


def test_sequence_rejects_endless_middle_part() -> None:
    with pytest.raises(ValueError, match="only the last part"):
        TrajectorySequence([paper_circle(), Hover((0.0, 0.0, 1.0))])


def test_quintic_join_meets_the_trajectory_without_a_step() -> None:
    circle = paper_circle()
    start = circle.sample(0.0)
    join = Quintic((0.0, 0.0, 1.0), start.pos_m, start.vel_m_s, start.acc_m_s2, 3.0)
    end = join.sample(3.0)
    assert end.pos_m == pytest.approx(start.pos_m, abs=1e-12)
    assert end.vel_m_s == pytest.approx(start.vel_m_s, abs=1e-12)
    assert end.acc_m_s2 == pytest.approx(start.acc_m_s2, abs=1e-12)
    assert join.sample(0.0).vel_m_s == pytest.approx((0, 0, 0), abs=1e-15)


def test_brake_starts_at_the_moving_state_and_ends_at_rest() -> None:
    moving = paper_circle().sample(12.0)
    b = brake(moving)
    first, last = b.sample(0.0), b.sample(b.duration_s)
    assert first.pos_m == pytest.approx(moving.pos_m, abs=1e-12)
    assert first.vel_m_s == pytest.approx(moving.vel_m_s, abs=1e-12)
    assert first.acc_m_s2 == pytest.approx(moving.acc_m_s2, abs=1e-12)
    assert last.vel_m_s == pytest.approx((0, 0, 0), abs=1e-12)
    assert last.acc_m_s2 == pytest.approx((0, 0, 0), abs=1e-12)
