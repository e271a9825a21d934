"""Baseline policies behind the Policy interface: hover, random, and a classical search-and-track
controller on the same GP maps the learned actor sees.

The classical controller runs per agent on that agent's own information only (its GP maps, its
position and velocity, the positions its neighbours broadcast, the known obstacles), so it can fly
decentralised exactly like the actor. Each step, agent i:
1. turns its GP maps into an evidence map: a matched filter for the known target signal on the
   GP-mean pixels it can trust (near data), giving for every pixel p the log-likelihood ratio of
   "a target at p" against "none" (positive: signal seen, negative: a target would have been seen
   and was not, zero: nothing known);
2. takes as target candidates the evidence peaks above `detect_llr` (they find targets from
   afar) and the GP-mean peaks above `mean_peak` (once data surround a target its mean peaks on
   it), and solves the Hungarian assignment of itself and its neighbours to them (cost = distance);
   if it gets one, that candidate is its goal (tracking);
3. otherwise it explores: its goal is where, if it stopped there, it would expect the most reward
   over the targets that may still be in its own Voronoi cell among its neighbours (a coverage-
   control step: explorers spread out, and head for the probability mass not yet ruled out);
4. flies to the goal with a deadbeat velocity controller that inverts the MPE dynamics, after
   projecting the desired velocity so that it never closes in on a neighbour or an obstacle
   faster than the remaining safety margin allows.
Tuning is documented in BENCHMARKS.md (training seeds differ from the evaluation seeds).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
from cfswarm.policy.observation import Observation
from cfswarm.policy.physics import PhysicsParams
from cfswarm.policy.shield import ShieldParams, action_for, keep_margins
from scipy.fft import fft, ifft, irfft, rfft, rfft2
from scipy.ndimage import maximum_filter
from scipy.optimize import linear_sum_assignment


class HoverPolicy:
    """Zero force: an agent coasts to a stop and stays (the do-nothing bar)."""

    name = "hover"

    def reset(self, seed: int | None = None) -> None:
        """Stateless."""

    def act(self, observation: Observation) -> np.ndarray:
        return np.zeros(observation.velocities.shape)


class RandomPolicy:
    """Uniform actions in [-1, 1]^2, from a generator reseeded at every reset."""

    name = "random"

    def __init__(self, seed: int = 0):
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: Observation) -> np.ndarray:
        """The team's draws, of which the observed rows' (a distributed agent draws what the station draws)."""
        draws: np.ndarray = self._rng.uniform(-1.0, 1.0, observation.positions.shape)
        return draws[..., observation.row_indices, :]


@dataclass(frozen=True)
class ClassicalParams:
    noise_std: float = 0.1  # sigma_n of the sensor: how far a GP mean value can be trusted
    mean_noise_floor: float = 0.05  # GP-mean error that stays at any noise level (KL truncation, prior)
    trusted_confidence: float = 0.7  # GP-mean pixels with 1 - std^2 below this are not evidence
    evidence_scale: float = 0.05  # pixels are correlated: scales the per-pixel log-likelihood sum
    detect_llr: float = 4.0  # log-likelihood ratio above which a local maximum is taken for a target
    peak_window: int = 3  # pixels of the local-maximum test
    mean_peak: float = 0.6  # a GP-mean local maximum this high is a target candidate too, and ...
    merge_radius: float = 0.3  # ... replaces matched-filter candidates this close to it
    explore_cap: float = 3.0  # cap of exp(LLR) in the explore value (partial evidence attracts)
    goal_possible: float = 0.5  # explore goals only where exp(LLR) is at least this (not ruled out)
    explore_length: float = 0.7  # distance scale of the expected-reward kernel (the reward's d_char)
    arrive_gain: float = 0.5  # fraction of the goal distance covered in one step near the goal
    signal_width_sq: float = 0.06  # the target signal model h(d) = exp(-0.5 d^2 / width_sq), A = 1
    signal_amplitude: float = 1.0
    shield: ShieldParams = ShieldParams()  # the margins its velocities keep (policy/shield.py)


GOAL_FEATURES = 3  # what an actor reads of the controller's plan (GoalPlan.features)


@dataclass(frozen=True)
class GoalPlan:
    """The controller's decision of one step for the observed rows of T teams: where each agent flies and whether
    that is a target it tracks (a candidate the assignment gave it) rather than its explore goal."""

    goals: np.ndarray  # (T, R, 2) policy frame
    tracking: np.ndarray  # (T, R) bool
    positions: np.ndarray  # (T, R, 2) the rows' own positions
    batch_shape: tuple[int, ...]

    def features(self) -> np.ndarray:
        """(..., R, GOAL_FEATURES) float32: the goal relative to the agent (workspace units) and 1.0 when tracking,
        what a goal-seeing residual actor reads (docs/policy.md §5.3). A row's features are its own plan's."""
        relative = self.goals - self.positions
        features = np.concatenate([relative, self.tracking[..., None].astype(relative.dtype)], axis=-1)
        return features.astype(np.float32).reshape(self.batch_shape + self.goals.shape[-2:-1] + (GOAL_FEATURES,))


class ClassicalSearchTrackPolicy:
    """Evidence-map target assignment + exploration + margin-keeping deadbeat control (module doc)."""

    name = "classical"

    def __init__(self, params: ClassicalParams | None = None, physics: PhysicsParams | None = None):
        self.params = params or ClassicalParams()
        self.physics = physics or PhysicsParams()

    @classmethod
    def for_environment(
        cls, noise_std: float, physics: PhysicsParams, params: ClassicalParams | None = None
    ) -> ClassicalSearchTrackPolicy:
        """The controller tuned for a sensor of `noise_std` and the given dynamics."""
        return cls(replace(params or ClassicalParams(), noise_std=noise_std), physics)

    def reset(self, seed: int | None = None) -> None:
        """Stateless: every step re-plans from the current maps."""

    def act(self, observation: Observation, goal_offset: np.ndarray | None = None) -> np.ndarray:
        """Actions (..., N, 2). `goal_offset` (..., N, 2), in workspace units, moves each agent's goal before it is
        flown (a goal residual, policy/residual.py); the moved goal is kept in the workspace. None: the plan's own."""
        return self.fly(observation, self.plan(observation), goal_offset)

    def plan(self, observation: Observation) -> GoalPlan:
        """Every observed agent's goal: its target assignment, or its explore goal (steps 1-3 of the module doc)."""
        mean, std, positions, team, _, neighbours, _ = _flatten(observation)
        rows = observation.row_indices
        axis = observation.spec.pixel_centres()
        llr = self.log_likelihood_ratio(mean, std, axis)
        explore = self._explore_goals(llr, team, rows, neighbours, axis)
        p = self.params
        window = (1, 1, p.peak_window, p.peak_window)
        llr_peaks = (llr >= p.detect_llr) & (llr == maximum_filter(llr, size=window))
        mean_peaks = (mean >= p.mean_peak) & (mean == maximum_filter(mean, size=window))
        goals = np.stack(
            [self._team_goals(axis, *one, rows) for one in zip(llr_peaks, mean_peaks, explore, team, neighbours)]
        )  # (T, R, 2)
        return GoalPlan(goals, np.any(goals != explore, axis=-1), positions, observation.batch_shape)

    def fly(self, observation: Observation, plan: GoalPlan, goal_offset: np.ndarray | None = None) -> np.ndarray:
        """Actions (..., N, 2) that fly the plan's goals, each moved by `goal_offset` (see `act`), keeping the margins."""
        _, _, positions, team, velocities, neighbours, obstacles = _flatten(observation)
        goals = plan.goals
        if goal_offset is not None:
            half = observation.spec.half_size
            goals = np.clip(goals + np.reshape(goal_offset, goals.shape), -half, half)
        lead = observation.batch_shape
        return self.steer(positions, velocities, goals, neighbours, obstacles, team).reshape(
            lead + (observation.n_agents, 2)
        )

    # -- planning ----------------------------------------------------------------------------
    def log_likelihood_ratio(self, mean: np.ndarray, std: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """(..., H, W) maps -> log-likelihood ratio of "a target at p" against "none" for every pixel p.

        Only pixels near data are used: the E = 40 model extrapolates like a polynomial fit and can
        show a bump of 0.3 where nothing was measured (std ~0.6 there), so a pixel x counts with
        rho(x) = ramp of the confidence w = 1 - std^2 (paper-mode std: 1 where nothing was measured)
        from `trusted_confidence` (rho = 0) to 1.5x the distance to 1 (rho = 1). With the template
        h_p(x) = h(|x - p|), the correlation C = sum rho m h_p and the energy E = sum rho w h_p^2,
            LLR(p) = scale / s^2 * (A C - A^2 E / 2)   (a Gaussian matched filter).
        """
        p = self.params
        # the Gaussian template is separable: the 2-D correlation is G @ map @ G with the 1-D
        # kernel matrix G[r, r'] = exp(-(a_r - a_r')^2 / (2 width^2)), ~50x faster than an FFT
        gauss = np.exp(-0.5 * (axis[:, None] - axis[None, :]) ** 2 / p.signal_width_sq)
        gauss_sq = gauss * gauss
        weight = np.clip(1.0 - std * std, 0.0, 1.0)
        lo = p.trusted_confidence
        rho = np.clip((weight - lo) / (0.6 * (1.0 - lo)), 0.0, 1.0)
        correlation = gauss @ (rho * mean) @ gauss
        energy = gauss_sq @ (rho * weight) @ gauss_sq
        variance = p.noise_std**2 + p.mean_noise_floor**2
        a = p.signal_amplitude
        result: np.ndarray = p.evidence_scale / variance * (a * correlation - 0.5 * a * a * energy)
        return result

    def _candidates(self, axis: np.ndarray, llr_peaks: np.ndarray, mean_peaks: np.ndarray) -> dict[int, np.ndarray]:
        """Target candidates (K_i, 2) of each agent i of one team that has any, from its peaks (N, H, W): the
        matched filter finds targets from afar but leans towards the data; once the GP mean itself peaks high,
        that peak is the better estimate. Every agent's peaks are found at once; the merge compares an agent's
        weak candidates with its own strong ones only."""
        strong_owner, rows, cols = np.nonzero(mean_peaks)
        strong = np.stack([axis[cols], axis[rows]], axis=-1)
        weak_owner, rows, cols = np.nonzero(llr_peaks)
        weak = np.stack([axis[cols], axis[rows]], axis=-1)
        if len(strong) and len(weak):
            # the (weak, strong) pairs of one agent: each weak peak against its owner's run of strong ones (the
            # peaks come sorted by owner), not every weak peak against every agent's strong ones
            strong_counts = np.bincount(strong_owner, minlength=len(mean_peaks))
            strong_starts = np.cumsum(strong_counts) - strong_counts
            repeats = strong_counts[weak_owner]
            pair_weak = np.repeat(np.arange(len(weak)), repeats)
            pair_strong = np.repeat(strong_starts[weak_owner] - (np.cumsum(repeats) - repeats), repeats) + np.arange(
                len(pair_weak)
            )
            nearest = np.full(len(weak), np.inf)
            np.minimum.at(nearest, pair_weak, np.linalg.norm(weak[pair_weak] - strong[pair_strong], axis=-1))
            far = nearest > self.params.merge_radius
            weak_owner, weak = weak_owner[far], weak[far]
        return {
            int(i): np.concatenate([strong[strong_owner == i], weak[weak_owner == i]])
            for i in np.union1d(strong_owner, weak_owner)
        }

    def _team_goals(
        self,
        axis: np.ndarray,
        llr_peaks: np.ndarray,
        mean_peaks: np.ndarray,
        explore: np.ndarray,
        positions: np.ndarray,
        neighbours: np.ndarray,
        rows: np.ndarray,
    ) -> np.ndarray:
        """Goals (R, 2) of one team's observed `rows`; each agent plans on its own maps with itself and its
        neighbours (`positions` (N, 2) the team's): the candidate the Hungarian assignment of them all gives it, or
        its explore goal."""
        goals = np.array(explore, dtype=np.float64)
        for r, candidates in self._candidates(axis, llr_peaks, mean_peaks).items():
            team = np.concatenate([[rows[r]], np.flatnonzero(neighbours[r])])
            cost = np.linalg.norm(positions[team][:, None] - candidates[None], axis=-1)
            agent_rows, candidate_cols = linear_sum_assignment(cost)
            mine = candidate_cols[agent_rows == 0]
            if len(mine):
                goals[r] = candidates[mine[0]]
        return goals

    def _explore_goals(
        self, llr: np.ndarray, team: np.ndarray, rows: np.ndarray, neighbours: np.ndarray, axis: np.ndarray
    ) -> np.ndarray:
        """(T, R, 2) for the observed `rows` of the team at `team` (T, N, 2): where agent i expects the most reward
        if it stopped there, over the targets that may still be anywhere in its Voronoi cell: argmax_g sum_x P(x)
        exp(-|x - g| / d) over the cell, with P = exp(LLR) capped (1 where nothing is known, ~0 where ruled out)."""
        p = self.params
        pixel = axis[1] - axis[0]
        possible = np.exp(np.minimum(llr, np.log(p.explore_cap)))
        gx, gy = np.meshgrid(axis, axis)
        team_dist = np.hypot(gx - team[..., 0, None, None], gy - team[..., 1, None, None])  # (T, N, H, W)
        dist = team_dist[:, rows]  # (T, R, H, W)
        pairs = neighbours.shape + dist.shape[-2:]  # (T, R, N, H, W): [t, r, j] is agent j's distance to each pixel
        to_others = np.min(
            np.broadcast_to(team_dist[:, None], pairs),
            axis=2,
            initial=np.inf,
            where=np.broadcast_to(neighbours[..., None, None], pairs),
        )
        mine = possible * (dist <= to_others)
        value = expected_reward(mine, pixel, p.explore_length)
        # a goal where nothing can be left to find would stall the search in its own explored disc. Below the
        # agent's own best, not the batch's: a row's goal depends on its own maps only (a distributed agent plans
        # alone; another agent's NaN maps, missing from a step, must not reach it: docs/distribution.md §5)
        value = np.where(possible >= p.goal_possible, value, value - value.max(axis=(-2, -1), keepdims=True) - 1.0)
        flat = first_maximum(value.reshape(value.shape[:2] + (-1,)))
        rows, cols = np.unravel_index(flat, value.shape[-2:])
        return np.stack([axis[cols], axis[rows]], axis=-1)

    # -- control -----------------------------------------------------------------------------
    def steer(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        goals: np.ndarray,
        neighbours: np.ndarray,
        obstacles: np.ndarray,
        team: np.ndarray | None = None,
    ) -> np.ndarray:
        """Actions (T, R, 2) that fly every agent to its goal while keeping the safety margins; `team` (T, N, 2) is
        every agent's position, which `neighbours` (T, R, N) indexes (by default the R agents are the team)."""
        desired = self._desired_velocity(positions, velocities, goals, neighbours, obstacles, team)
        return action_for(desired, velocities, self.physics)

    def _desired_velocity(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        goals: np.ndarray,
        neighbours: np.ndarray,
        obstacles: np.ndarray,
        team: np.ndarray | None,
    ) -> np.ndarray:
        """(T, R, 2) velocities towards the goals, projected to keep the safety margins."""
        p, phys = self.params, self.physics
        offset = goals - positions
        distance = np.linalg.norm(offset, axis=-1, keepdims=True)
        speed = np.minimum(phys.max_speed, p.arrive_gain * distance / phys.dt)
        desired = offset / np.maximum(distance, 1e-9) * speed
        return keep_margins(desired, positions, neighbours, obstacles, p.shield, phys, team)


def first_maximum(values: np.ndarray, resolution: float = 2.0**-30) -> np.ndarray:
    """argmax over the last axis, with values closer than `resolution` of the row's largest magnitude taken as
    equal (the first wins). A symmetric Voronoi cell makes exact ties in the explore value, and an FFT's rounding
    (~1e-16) would otherwise pick among them: the choice would depend on the transform's size and library."""
    scale = np.maximum(np.abs(values).max(axis=-1, keepdims=True), np.finfo(np.float64).tiny)
    result: np.ndarray = np.round(values / (scale * resolution)).argmax(axis=-1)
    return result


def expected_reward(mass: np.ndarray, pixel: float, length: float) -> np.ndarray:
    """(..., S, S) probability mass -> value[g] = sum_x mass[x] exp(-|x - g| / length) at every pixel g.

    A circular convolution of period 2S reaches every offset -(S-1)..(S-1) between two pixels of the map without
    wrapping onto another, so it gives the linear convolution on the map with FFTs of 2S points a side (scipy's
    fftconvolve pads to the full 3S - 2, next fast length: 96 for S = 32, 2.25x the points of 64).

    The 2-D transforms run one axis at a time, as rfft2 and irfft2 do (the same 1-D transforms, so the same
    bits), skipping what is known: the forward row transforms only of the S rows that hold mass (the other S are
    padding, zero), the inverse row transforms only of the S rows kept."""
    size = mass.shape[-1]
    period = 2 * size
    rows = rfft(mass, n=period, axis=-1)
    spectrum = fft(rows, n=period, axis=-2)
    spectrum *= _kernel_spectrum(size, pixel, length)
    kept_rows = ifft(spectrum, axis=-2)[..., :size, :]
    value: np.ndarray = irfft(kept_rows, n=period, axis=-1)[..., :size]
    return value


@functools.lru_cache(maxsize=8)
def _kernel_spectrum(size: int, pixel: float, length: float) -> np.ndarray:
    """rfft2 of the explore kernel exp(-|offset| / length) on the period 2 * size (the same every step)."""
    period = 2 * size
    index = np.arange(period)
    offsets = np.where(index < size, index, index - period) * pixel  # period index -> signed offset
    spectrum: np.ndarray = rfft2(np.exp(-np.hypot(offsets[:, None], offsets[None, :]) / length))
    spectrum.flags.writeable = False
    return spectrum


def _flatten(observation: Observation) -> tuple[np.ndarray, ...]:
    """(..., R, ...) -> (T, R, ...) for the arrays the controller reads (T teams): the rows' maps, their own
    positions, the team's positions (T, N, 2), the rows' velocities and neighbours (T, R, N), the obstacles."""
    r, n = observation.n_agents, observation.team_size
    teams = int(np.prod(observation.batch_shape))
    size = observation.gp_mean.shape[-1]
    team = observation.positions.reshape(teams, n, 2)
    return (
        observation.gp_mean.reshape(teams, r, size, size),
        observation.gp_std.reshape(teams, r, size, size),
        team if observation.rows is None else team[:, observation.row_indices],
        team,
        observation.velocities.reshape(teams, r, 2),
        observation.neighbours.reshape(teams, r, n),
        observation.obstacles.reshape((teams,) + observation.obstacles.shape[-2:]),
    )


BASELINES = {"hover": HoverPolicy, "random": RandomPolicy, "classical": ClassicalSearchTrackPolicy}
