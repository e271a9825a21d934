"""The onboard state estimator of every virtual Crazyflie, batched over the swarm.

Like the firmware's Kalman filter, it dead-reckons on the IMU (the true acceleration plus a slowly
wandering accelerometer bias) and is corrected only by external positions (extpos/extpose). Without
them the estimate drifts away from the truth, quadratically in time, so a lost mocap makes the
controller fly a vehicle whose position it no longer knows, as on the real drone.

Each axis is a two-state (position, velocity) Kalman filter. Its position variance is what the log's
`kalman.varP*` report: under a 100 Hz mocap it settles to a steady value (cflib's `reset_estimator`
then finishes) and without one it keeps growing.

A non-finite external position poisons the whole estimate and the bounds check does not catch it; only
`kalman.resetEstimation` (or a reboot) clears it (docs/virtual-firmware.md §2).
"""

from __future__ import annotations

import math

import numpy as np

# Acceleration noise density of the filter, (m/s^2)^2 / Hz.
ACC_PROCESS_NOISE = 0.5
MAX_VARIANCE = 100.0
# F stdDevInitialPosition_xy = 100, _z = 1, stdDevInitialVelocity = 0.01.
INITIAL_POSITION_VARIANCE = np.array([1e4, 1e4, 1.0])
INITIAL_VELOCITY_VARIANCE = 1e-4
# True accelerometer bias: spread at boot (m/s^2) and random walk (m/s^2 per sqrt(s)).
ACC_BIAS_AT_BOOT = 0.02
ACC_BIAS_WALK = 0.005
YAW_BIAS_WALK_DEG = 0.2


class SwarmEstimator:
    """Position/velocity/yaw estimates of N vehicles."""

    def __init__(self, count: int, rng: np.random.Generator):
        self.rng = rng
        self.position = np.zeros((count, 3))
        self.velocity = np.zeros((count, 3))
        # Per axis covariance [[P00, P01], [P01, P11]].
        self.p00 = np.tile(INITIAL_POSITION_VARIANCE, (count, 1))
        self.p01 = np.zeros((count, 3))
        self.p11 = np.full((count, 3), INITIAL_VELOCITY_VARIANCE)
        self.acc_bias = np.zeros((count, 3))
        self.yaw_bias_deg = np.zeros(count)
        # Each vehicle's kalman.maxPos and kalman.maxVel (its own parameters, set by it; 0 or less: no bound).
        self.max_position = np.zeros(count)
        self.max_velocity = np.zeros(count)

    @property
    def var_p(self) -> np.ndarray:
        return self.p00

    def reset(self, index: int, position, rng_bias: bool = True) -> None:
        """kalman.resetEstimation or boot: back to the initial position, knowing little."""
        self.position[index] = position
        self.velocity[index] = 0.0
        self.p00[index] = INITIAL_POSITION_VARIANCE
        self.p01[index] = 0.0
        self.p11[index] = INITIAL_VELOCITY_VARIANCE
        if rng_bias:
            self.acc_bias[index] = self.rng.normal(0.0, ACC_BIAS_AT_BOOT, 3)
        self.yaw_bias_deg[index] = 0.0

    def predict(self, true_acceleration: np.ndarray, at_rest: np.ndarray, dt: float) -> None:
        """IMU dead reckoning for the whole swarm; a vehicle resting on the ground knows it is still."""
        self.acc_bias += self.rng.normal(0.0, ACC_BIAS_WALK * np.sqrt(dt), self.acc_bias.shape)
        self.velocity += (true_acceleration + self.acc_bias) * dt
        self.velocity[at_rest] = 0.0
        self.position += self.velocity * dt
        q = ACC_PROCESS_NOISE
        self.p00 += 2 * dt * self.p01 + dt * dt * self.p11 + q * dt**3 / 3
        self.p01 += dt * self.p11 + q * dt * dt / 2
        self.p11 += q * dt
        # F bounds the covariance (MAX_COVARIANCE); keep the cross term consistent with the bounds.
        np.minimum(self.p00, MAX_VARIANCE, out=self.p00)
        np.minimum(self.p11, MAX_VARIANCE, out=self.p11)
        bound = np.sqrt(self.p00 * self.p11)
        np.clip(self.p01, -bound, bound, out=self.p01)
        self.yaw_bias_deg += self.rng.normal(0.0, YAW_BIAS_WALK_DEG * np.sqrt(dt), self.yaw_bias_deg.shape)

    def out_of_bounds(self) -> np.ndarray:
        """Per vehicle, whether F kalmanSupervisorIsStateWithinBounds fails: comparisons that a NaN passes, as on the
        firmware. For the whole swarm at once: once per physics step."""

        def beyond(state: np.ndarray, bound: np.ndarray) -> np.ndarray:
            return (bound > 0) & (np.abs(state) > bound[:, None]).any(axis=1)

        return beyond(self.position, self.max_position) | beyond(self.velocity, self.max_velocity)

    def measure_position(self, index: int, position, std_dev: float) -> None:
        """One external position, a Kalman update on each axis (plain floats: three axes are too few
        for numpy to pay off, and this runs for every mocap packet)."""
        if not all(math.isfinite(float(v)) for v in position):
            self.poison(index)
            return
        r = max(float(std_dev), 1e-4) ** 2
        rows = (
            self.position[index].tolist(),
            self.velocity[index].tolist(),
            self.p00[index].tolist(),
            self.p01[index].tolist(),
            self.p11[index].tolist(),
        )
        for axis, (pos, vel, p00, p01, p11) in enumerate(zip(*rows)):
            s = p00 + r
            k0, k1 = p00 / s, p01 / s
            innovation = float(position[axis]) - pos
            rows[0][axis] = pos + k0 * innovation
            rows[1][axis] = vel + k1 * innovation
            rows[2][axis] = (1 - k0) * p00
            rows[3][axis] = (1 - k0) * p01
            rows[4][axis] = p11 - k1 * p01
        self.position[index], self.velocity[index], self.p00[index], self.p01[index], self.p11[index] = rows

    def measure_yaw(self, index: int, measured_yaw_deg: float, true_yaw_deg: float) -> None:
        """extpose's orientation pins the yaw estimate to the measurement."""
        if not math.isfinite(measured_yaw_deg):
            self.poison(index)
            return
        self.yaw_bias_deg[index] = wrap_deg(measured_yaw_deg - true_yaw_deg)

    def poison(self, index: int) -> None:
        """A NaN innovation: F's scalar update adds K * NaN to every state (0 * NaN is NaN too), while
        the covariance, which never sees the innovation, stays finite (docs/virtual-firmware.md §2)."""
        self.position[index] = math.nan
        self.velocity[index] = math.nan
        self.yaw_bias_deg[index] = math.nan


def wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0
