"""Rigid point-mass dynamics and the onboard position/velocity controller, batched over the swarm.

Every vehicle is a Crazyflie 2.1: 32 g with battery, about 2 g of lift per gram (0.6 N at full
thrust), linear drag, and a thrust vector that follows the controller's demand with the lag of the
attitude loop and the motors. The controller flies on the *estimated* state, never the truth, so an
estimator that drifts takes the vehicle with it.

The commander layer writes one row of `ControlTargets` per vehicle before each step; the step itself
is vectorised over all vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81


@dataclass(frozen=True)
class AirframeLimits:
    """Crazyflie 2.1 figures (Bitcraze datasheet; F platform_defaults)."""

    mass_kg: float = 0.032
    max_thrust_n: float = 0.60
    drag_n_per_mps: float = 0.012
    max_tilt_rad: float = np.radians(25.0)
    attitude_lag_s: float = 0.06
    yaw_lag_s: float = 0.12
    max_yaw_rate_dps: float = 200.0
    # Cascaded PID gains of the position and velocity loops (F posCtlPid / velCtlPid, order of).
    position_gain: float = 2.0
    velocity_gain: float = 5.0
    max_velocity_mps: float = 1.0
    max_vertical_velocity_mps: float = 1.0
    yaw_gain: float = 3.0
    # Touching the ground faster than this tumbles the vehicle.
    crash_speed_mps: float = 1.5


@dataclass(frozen=True)
class BatteryModel:
    """A 250 mAh 1S LiPo: open-circuit voltage over the state of charge, internal resistance, load."""

    capacity_ah: float = 0.250
    internal_ohm: float = 0.15
    idle_current_a: float = 0.1
    hover_current_a: float = 2.1
    soc_points: tuple[float, ...] = (0.0, 0.05, 0.2, 0.5, 0.8, 1.0)
    ocv_points: tuple[float, ...] = (3.0, 3.45, 3.65, 3.78, 3.95, 4.15)


class ControlTargets:
    """What each vehicle's commander asks of its controller this step (one row per vehicle)."""

    def __init__(self, count: int):
        self.motors_on = np.zeros(count, dtype=bool)
        self.position = np.zeros((count, 3))
        self.position_mask = np.zeros((count, 3))  # 1 where an axis holds a position
        self.velocity = np.zeros((count, 3))
        self.acceleration = np.zeros((count, 3))
        self.tilt_mode = np.zeros(count, dtype=bool)  # horizontal axes flown by roll/pitch angles
        self.tilt_rad = np.zeros((count, 2))  # roll, pitch (positive pitch accelerates forward)
        self.thrust_mode = np.zeros(count, dtype=bool)  # vertical axis flown by raw thrust
        self.thrust_fraction = np.zeros(count)
        self.yaw_absolute = np.zeros(count, dtype=bool)
        self.yaw_deg = np.zeros(count)
        self.yaw_rate_dps = np.zeros(count)


class SwarmPhysics:
    """True state of N vehicles and one fixed-step integrator for all of them."""

    def __init__(
        self,
        start_positions: np.ndarray,
        limits: AirframeLimits = AirframeLimits(),
        battery: BatteryModel = BatteryModel(),
    ):
        count = len(start_positions)
        self.limits = limits
        self.battery = battery
        self.ground_z = start_positions[:, 2].copy()
        self.position = start_positions.astype(float).copy()
        self.velocity = np.zeros((count, 3))
        self.acceleration = np.zeros((count, 3))  # what the IMU feels, minus gravity
        self.thrust = np.zeros((count, 3))  # actual thrust vector, N, world frame
        self.yaw_deg = np.zeros(count)
        self.yaw_rate_dps = np.zeros(count)
        self.on_ground = np.ones(count, dtype=bool)
        self.thrust_over_idle = np.zeros(count, dtype=bool)  # the controller drives a motor (F's isFlyingCheck input)
        self.impact_speed = np.zeros(count)  # of the last touchdown in this step, 0 if none
        self.motor_failed = np.zeros(count, dtype=bool)
        self.state_of_charge = np.ones(count)
        self.extra_sag_v = np.zeros(count)
        self.current_a = np.full(count, battery.idle_current_a)
        self.targets = ControlTargets(count)
        self._zeros = np.zeros(count)
        self._tan_max_tilt = float(np.tan(limits.max_tilt_rad))
        self.set_rate(1.0 / 250.0)
        self._update_attitude()
        self._update_battery()

    # derived quantities, refreshed by every step -------------------------------------------
    def _update_attitude(self) -> None:
        """Body roll and pitch (right-handed, ZYX) implied by the thrust vector's direction."""
        yaw = np.radians(self.yaw_deg)
        cos_y, sin_y = np.cos(yaw), np.sin(yaw)
        fx, fy, fz = self.thrust[:, 0], self.thrust[:, 1], np.maximum(self.thrust[:, 2], 1e-9)
        forward = cos_y * fx + sin_y * fy
        left = cos_y * fy - sin_y * fx
        self.roll_rad = np.arctan2(-left, fz)
        self.pitch_rad = np.arctan2(forward, fz)

    def quaternions(self) -> np.ndarray:
        """(x, y, z, w) of every vehicle."""
        return euler_to_quaternion(self.roll_rad, self.pitch_rad, np.radians(self.yaw_deg))

    def _update_battery(self) -> None:
        ocv = np.interp(self.state_of_charge, self.battery.soc_points, self.battery.ocv_points)
        self.voltage = ocv - self.current_a * self.battery.internal_ohm - self.extra_sag_v

    # the step ------------------------------------------------------------------------------
    def step(self, est_position: np.ndarray, est_velocity: np.ndarray, est_yaw_deg: np.ndarray, dt: float) -> None:
        if dt != self._rate_dt:  # a longer step of a loop catching up (deploy/virtual/swarm.py)
            self.set_rate(dt)
        lim, tg = self.limits, self.targets
        mass_g = lim.mass_kg * GRAVITY

        # Cascaded position -> velocity -> acceleration loop on the estimate. Like F's position PID, the
        # position loop's output is limited (xyVelMax, zVelMax); the planner's feed-forward is added on top.
        correction = lim.position_gain * tg.position_mask * (tg.position - est_position)
        horizontal = np.hypot(correction[:, 0], correction[:, 1])
        correction[:, :2] *= np.minimum(1.0, lim.max_velocity_mps / np.maximum(horizontal, 1e-9))[:, None]
        np.clip(correction[:, 2], -lim.max_vertical_velocity_mps, lim.max_vertical_velocity_mps, out=correction[:, 2])
        velocity_cmd = tg.velocity + correction
        demand = lim.mass_kg * (lim.velocity_gain * (velocity_cmd - est_velocity) + tg.acceleration)
        demand[:, 2] += mass_g

        if tg.tilt_mode.any():
            # Attitude modes: horizontal acceleration straight from roll/pitch, rotated by the true yaw.
            yaw = np.radians(self.yaw_deg)
            cos_y, sin_y = np.cos(yaw), np.sin(yaw)
            forward = mass_g * np.tan(tg.tilt_rad[:, 1])
            left = -mass_g * np.tan(tg.tilt_rad[:, 0])
            demand[:, 0] = np.where(tg.tilt_mode, cos_y * forward - sin_y * left, demand[:, 0])
            demand[:, 1] = np.where(tg.tilt_mode, sin_y * forward + cos_y * left, demand[:, 1])
        np.maximum(demand[:, 2], 0.0, out=demand[:, 2])
        if tg.thrust_mode.any():
            tilt_cos = np.cos(np.minimum(np.hypot(tg.tilt_rad[:, 0], tg.tilt_rad[:, 1]), lim.max_tilt_rad))
            raw = tg.thrust_fraction * lim.max_thrust_n * tilt_cos
            demand[:, 2] = np.where(tg.thrust_mode, raw, demand[:, 2])
        # F's constrain() is fminf(max, fmaxf(min, x)), so a NaN leaves it as the lower bound: a NaN thrust is
        # 0, on which the controller zeroes every output (motors idle), and a NaN roll and pitch are their most
        # negative limits, full tilt towards body +x and +y (docs/virtual-firmware.md §3).
        no_thrust = ~np.isfinite(demand[:, 2])
        full_tilt = ~np.isfinite(demand[:, :2]).all(axis=1) & ~no_thrust
        if no_thrust.any() or full_tilt.any():
            demand[no_thrust] = 0.0
            yaw = np.radians(self.yaw_deg[full_tilt])
            push = mass_g * self._tan_max_tilt
            demand[full_tilt, 0] = push * (np.cos(yaw) - np.sin(yaw))
            demand[full_tilt, 1] = push * (np.sin(yaw) + np.cos(yaw))
        # The controller cannot tilt further than its limit nor push harder than the motors.
        horizontal = np.hypot(demand[:, 0], demand[:, 1])
        demand[:, :2] *= np.minimum(1.0, demand[:, 2] * self._tan_max_tilt / np.maximum(horizontal, 1e-12))[:, None]
        norm = np.sqrt(np.einsum("ij,ij->i", demand, demand))
        # What the firmware's motor ratios say, before a failed motor's physics: any thrust at all is above the idle
        # thrust of 0 (a Crazyflie 2.x that arms itself; docs/lab-path.md §11).
        self.thrust_over_idle = tg.motors_on & (norm > 0.0)
        running = tg.motors_on & ~self.motor_failed
        demand *= (np.minimum(1.0, lim.max_thrust_n / np.maximum(norm, 1e-12)) * running)[:, None]
        self.thrust += (demand - self.thrust) * self._attitude_blend

        # Yaw: absolute targets through a P loop on the estimated yaw, rates as given.
        yaw_err = (tg.yaw_deg - est_yaw_deg + 180.0) % 360.0 - 180.0
        rate_cmd = np.where(tg.yaw_absolute, lim.yaw_gain * yaw_err, tg.yaw_rate_dps)
        # A NaN yaw output reaches the motors as a zero torque (F saturateSignedInt16): the rate is held.
        rate_cmd = np.where(np.isfinite(rate_cmd), rate_cmd, self.yaw_rate_dps)
        rate_cmd = np.clip(rate_cmd, -lim.max_yaw_rate_dps, lim.max_yaw_rate_dps) * running
        self.yaw_rate_dps += (rate_cmd - self.yaw_rate_dps) * self._yaw_blend

        # Dynamics, into new arrays that replace the old ones at the end: other threads read the true
        # state at any moment and must never see a half-finished step (e.g. a vehicle below the floor).
        acc = self.thrust * (1.0 / lim.mass_kg) - self.velocity * (lim.drag_n_per_mps / lim.mass_kg)
        acc[:, 2] -= GRAVITY
        velocity = self.velocity + acc * dt
        position = self.position + velocity * dt

        # Ground contact: touching down stops the vehicle; a fast one tumbles.
        below = position[:, 2] <= self.ground_z
        if below.any():
            self.impact_speed = np.where(below & (velocity[:, 2] < 0), -velocity[:, 2], 0.0)
            position[below, 2] = self.ground_z[below]
            velocity[below, 2] = np.maximum(velocity[below, 2], 0.0)
            resting = below & (self.thrust[:, 2] <= mass_g)
            velocity[resting] = 0.0
            self.yaw_rate_dps[resting & ~running] = 0.0
        else:
            self.impact_speed = self._zeros
            resting = below
        # What the accelerometer feels, the ground's push included.
        self.acceleration = (velocity - self.velocity) * (1.0 / dt)
        self.on_ground = resting
        self.yaw_deg = (self.yaw_deg + self.yaw_rate_dps * dt + 180.0) % 360.0 - 180.0
        self.velocity = velocity
        self.position = position

        # Battery: current grows with thrust (power ~ thrust^1.5), the charge runs down.
        bat = self.battery
        load = np.sqrt(np.einsum("ij,ij->i", self.thrust, self.thrust)) / mass_g
        self.current_a = bat.idle_current_a + bat.hover_current_a * load**1.5
        self.state_of_charge = np.maximum(self.state_of_charge - self.current_a * dt / (bat.capacity_ah * 3600), 0.0)
        self._update_attitude()
        self._update_battery()

    def set_rate(self, dt: float) -> None:
        """Precompute the per-step blend factors of the first-order lags for a step of dt."""
        self._rate_dt = dt
        self._attitude_blend = 1.0 - np.exp(-dt / self.limits.attitude_lag_s)
        self._yaw_blend = 1.0 - np.exp(-dt / self.limits.yaw_lag_s)


def euler_to_quaternion(roll, pitch, yaw) -> np.ndarray:
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )
