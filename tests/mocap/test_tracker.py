"""Tracker: velocity, staleness, outlier rejection and re-acquisition, orientation trust, health."""

from __future__ import annotations

import math

import pytest

from cfswarm.mocap.frame import BodyPose, MocapFrame
from cfswarm.mocap.tracker import Tracker, TrackerLimits

MS = 1_000_000


def _frame(t_ms: float, **bodies: BodyPose) -> MocapFrame:
    return MocapFrame(int(t_ms * MS), bodies)


def _at(x: float, y: float = 0.0, z: float = 1.0, tracked: bool = True, q=(0.0, 0.0, 0.0, 1.0)) -> BodyPose:
    return BodyPose((x, y, z), q, tracked)


def test_velocity_follows_a_constant_speed():
    tracker = Tracker({"a": "cf1"})
    for k in range(50):
        assert tracker.update(_frame(10 * k, cf1=_at(0.01 * k, -0.005 * k))) == ["a"]  # 1 m/s, -0.5 m/s
    track = tracker.track("a", 490 * MS)
    assert track.velocity == pytest.approx((1.0, -0.5, 0.0), abs=1e-6)
    assert track.position == pytest.approx((0.49, -0.245, 1.0))
    assert track.tracked and track.age_ms == 0.0


def test_untracked_and_absent_bodies_go_stale():
    tracker = Tracker({"a": "cf1", "b": "cf2"}, TrackerLimits(stale_after_ms=50))
    tracker.update(_frame(0, cf1=_at(0.0), cf2=_at(1.0)))
    for t in (10, 20, 30, 40, 50, 60):
        assert tracker.update(_frame(t, cf1=_at(0.0), cf2=_at(1.0, tracked=False))) == ["a"]
    assert tracker.track("b", 60 * MS).tracked is False
    assert tracker.track("b", 60 * MS).age_ms == 60.0
    assert tracker.track("b", 60 * MS).untracked_frames == 6
    assert tracker.track("a", 60 * MS).tracked
    assert tracker.track("a", 200 * MS).tracked is False  # the mocap stopped


def test_a_jump_no_crazyflie_can_make_is_rejected_and_counted():
    tracker = Tracker({"a": "cf1"}, TrackerLimits(max_speed_m_s=5.0, reacquire_frames=5))
    tracker.update(_frame(0, cf1=_at(0.0)))
    tracker.update(_frame(10, cf1=_at(0.04)))  # 4 m/s: possible
    assert tracker.update(_frame(20, cf1=_at(1.0))) == []  # 96 m/s: a reflection
    assert tracker.update(_frame(30, cf1=_at(0.06))) == ["a"]
    track = tracker.track("a", 30 * MS)
    assert track.rejected == 1 and track.position[0] == 0.06


def test_consistent_outliers_are_reacquired_as_the_real_body():
    tracker = Tracker({"a": "cf1"}, TrackerLimits(reacquire_frames=5))
    tracker.update(_frame(0, cf1=_at(0.0)))
    results = [tracker.update(_frame(10 * k, cf1=_at(2.0))) for k in range(1, 6)]
    assert results == [[], [], [], [], ["a"]]
    assert tracker.track("a", 50 * MS).position[0] == 2.0
    assert tracker.track("a", 50 * MS).rejected == 4


def test_nan_positions_and_bad_quaternions():
    tracker = Tracker({"a": "cf1"})
    assert tracker.update(_frame(0, cf1=_at(math.nan))) == []
    tracker.update(_frame(10, cf1=_at(0.0, q=(0.0, 0.0, 0.0, 2.0))))
    assert tracker.track("a", 10 * MS).quaternion is None  # position only: extpos, not extpose
    tracker.update(_frame(20, cf1=_at(0.0, q=(0.0, 0.0, 0.7071068, 0.7071068))))
    assert tracker.track("a", 20 * MS).quaternion == pytest.approx((0.0, 0.0, 0.70710678, 0.70710678))


def test_health_reports_rate_and_jitter():
    tracker = Tracker({"a": "cf1"})
    for k in range(101):
        jitter_ms = 0.5 if k % 2 else -0.5
        tracker.update(_frame(10 * k + jitter_ms, cf1=_at(0.0)))
    health = tracker.health(1000 * MS)
    assert health.rate_hz == pytest.approx(100.0, rel=0.01)
    assert health.jitter_ms_std == pytest.approx(1.0, rel=0.05)
    assert health.jitter_ms_p99 == pytest.approx(1.0, rel=0.05)
    assert health.frames == 101


def test_one_body_for_two_agents_is_refused():
    with pytest.raises(ValueError, match="more than one agent"):
        Tracker({"a": "cf1", "b": "cf1"})
