"""The simulated vehicle without the radio: dynamics, limits, ground, battery, estimator drift."""

from __future__ import annotations

import numpy as np
import pytest

from cfswarm.deploy.virtual.estimator import SwarmEstimator
from cfswarm.deploy.virtual.physics import SwarmPhysics

DT = 1.0 / 250.0


def _fly(physics: SwarmPhysics, estimator: SwarmEstimator, seconds: float, measure: bool, hold=(0.0, 0.0, 1.0)):
    tg = physics.targets
    tg.motors_on[:] = True
    tg.position[:] = hold
    tg.position_mask[:] = 1.0
    tg.yaw_absolute[:] = True
    errors = []
    for step in range(int(seconds / DT)):
        yaw = physics.yaw_deg + estimator.yaw_bias_deg
        physics.step(estimator.position, estimator.velocity, yaw, DT)
        estimator.predict(physics.acceleration, physics.on_ground & ~tg.motors_on, DT)
        if measure and step % 2 == 0:  # 125 Hz mocap
            for i in range(len(physics.position)):
                estimator.measure_position(i, physics.position[i], 0.01)
        errors.append(np.linalg.norm(estimator.position - physics.position, axis=1).max())
    return errors


def _vehicles(count=4, seed=7):
    physics = SwarmPhysics(np.zeros((count, 3)))
    physics.set_rate(DT)
    estimator = SwarmEstimator(count, np.random.default_rng(seed))
    for i in range(count):
        estimator.reset(i, physics.position[i])
    return physics, estimator


def test_with_mocap_the_estimate_tracks_the_truth_and_the_variance_settles():
    physics, estimator = _vehicles()
    errors = _fly(physics, estimator, 6.0, measure=True)
    assert max(errors[-500:]) < 0.01
    assert np.allclose(physics.position[:, 2], 1.0, atol=0.02)
    settled = estimator.var_p.copy()
    _fly(physics, estimator, 1.0, measure=True)
    assert np.abs(estimator.var_p - settled).max() < 1e-3  # what cflib's reset_estimator waits for
    assert settled.max() < 1e-3


def test_without_mocap_the_estimate_drifts_and_the_vehicle_with_it():
    physics, estimator = _vehicles()
    _fly(physics, estimator, 3.0, measure=True)
    variance_before = estimator.var_p.max()
    errors = _fly(physics, estimator, 10.0, measure=False)
    assert errors[-1] > 0.2  # the controller holds the estimate; the truth wanders off
    assert np.linalg.norm(physics.position - (0.0, 0.0, 1.0), axis=1).max() > 0.2
    assert estimator.var_p.max() > 100 * variance_before


def test_ground_contact_landed_state_and_crash_speed():
    physics, estimator = _vehicles(count=2)
    assert physics.on_ground.all()
    _fly(physics, estimator, 3.0, measure=True)
    assert not physics.on_ground.any()
    physics.targets.motors_on[:] = False
    impacts = []
    for _ in range(int(2.0 / DT)):
        physics.step(estimator.position, estimator.velocity, physics.yaw_deg, DT)
        impacts.append(physics.impact_speed.max())
    assert physics.on_ground.all() and np.allclose(physics.position[:, 2], 0.0)
    assert max(impacts) == pytest.approx(np.sqrt(2 * 9.81 * 1.0), rel=0.15)  # free fall from 1 m, some drag


def test_thrust_and_tilt_limits():
    physics, estimator = _vehicles(count=1)
    _fly(physics, estimator, 1.5, measure=True, hold=(10.0, 0.0, 10.0))  # a far setpoint
    thrust = np.linalg.norm(physics.thrust[0])
    assert thrust <= physics.limits.max_thrust_n + 1e-9
    assert abs(physics.roll_rad[0]) <= physics.limits.max_tilt_rad + 1e-6
    assert abs(physics.pitch_rad[0]) <= physics.limits.max_tilt_rad + 1e-6
    assert np.hypot(*physics.velocity[0, :2]) < 1.3  # the velocity limit (1 m/s) with some overshoot


def test_battery_sags_under_load_and_drains_over_minutes():
    physics, estimator = _vehicles(count=1)
    at_rest = float(physics.voltage[0])
    _fly(physics, estimator, 60.0, measure=True)
    hovering = float(physics.voltage[0])
    assert at_rest - hovering > 0.25  # sag + a minute of drain
    assert 0.8 < physics.state_of_charge[0] < 0.9  # ~7 minutes of hover from full
    physics.targets.motors_on[:] = False
    for _ in range(int(2.0 / DT)):
        physics.step(estimator.position, estimator.velocity, physics.yaw_deg, DT)
    assert float(physics.voltage[0]) > hovering + 0.2  # the sag recovers at rest
    assert float(physics.voltage[0]) < at_rest - 0.02  # the drain does not
