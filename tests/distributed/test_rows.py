"""A distributed agent observes and acts on its own row only (docs/distribution.md §8): the observation builder and
every policy a flight runs give a row the same bits whatever the other rows of the batch, so its row alone is the
in-process pipeline's row. Compared as bytes, as `replay --verify` compares them (-0.0 differs from 0.0)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cfswarm.policy.baselines import ClassicalSearchTrackPolicy, HoverPolicy, RandomPolicy
from cfswarm.policy.observation import Observation, ObservationSpec, build_observation
from cfswarm.policy.physics import PhysicsParams

SPEC = ObservationSpec()
MODELS = Path(__file__).resolve().parents[2] / "policy" / "models"


def team_inputs(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Maps with peaks (tracking) and flat regions (exploring), agents some of them close (the margins act), a
    comm-range graph with a few one-way links, two obstacles."""
    rng = np.random.default_rng(seed)
    axis = SPEC.pixel_centres()
    positions = rng.uniform(-0.9, 0.9, (n, 2))
    positions[1::4] = positions[::4][: len(positions[1::4])] + rng.normal(0.0, 0.06, (len(positions[1::4]), 2))
    targets = rng.uniform(-0.8, 0.8, (n, 2, 2))
    d2 = (axis[None, None, None, :] - targets[..., 0, None, None]) ** 2 + (
        axis[None, None, :, None] - targets[..., 1, None, None]
    ) ** 2
    mean = rng.uniform(0.5, 1.4, (n, 2, 1, 1)) * np.exp(-0.5 * d2 / 0.06)
    mean = mean.sum(axis=1) + rng.normal(0.0, 0.05, (n, 32, 32))
    std = np.clip(rng.uniform(0.0, 1.0, (n, 1, 1)) + rng.normal(0.0, 0.3, (n, 32, 32)), 0.0, 1.0)
    distance = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    adjacency = (distance < 0.8) | (rng.uniform(size=(n, n)) < 0.05)
    velocities = rng.normal(0.0, 0.3, (n, 2))
    obstacles = rng.uniform(-0.8, 0.8, (2, 2))
    return mean, std, positions, velocities, adjacency, obstacles


def row_selections(n: int, seed: int) -> list[tuple[int, ...]]:
    rng = np.random.default_rng(seed)
    picked = tuple(int(i) for i in np.sort(rng.choice(n, size=max(1, n // 3), replace=False)))
    return [(0,), (n - 1,), picked]


def observe(inputs: tuple[np.ndarray, ...], rows: tuple[int, ...] | None) -> Observation:
    mean, std, positions, velocities, adjacency, obstacles = inputs
    if rows is None:
        return build_observation(mean, std, positions, velocities, adjacency, obstacles, SPEC)
    r = list(rows)
    return build_observation(mean[r], std[r], positions, velocities[r], adjacency[r], obstacles, SPEC, rows=rows)


@pytest.mark.parametrize("n", [3, 12, 49])
def test_the_observation_and_the_classical_controller_give_a_row_its_bits_whatever_the_batch(n):
    inputs = team_inputs(n, seed=n)
    policy = ClassicalSearchTrackPolicy.for_environment(0.1, PhysicsParams())
    whole = observe(inputs, None)
    actions = policy.act(whole)
    assert np.all(np.isfinite(actions)) and np.any(actions != 0.0)
    for rows in row_selections(n, seed=n + 1):
        part = observe(inputs, rows)
        r = list(rows)
        assert part.n_agents == len(rows) and part.team_size == n
        assert part.images.tobytes() == whole.images[r].tobytes()
        assert part.neighbours.tobytes() == whole.neighbours[r].tobytes()
        assert policy.act(part).tobytes() == actions[r].tobytes(), rows


def test_some_agents_track_and_the_margins_act_in_these_inputs():
    """The inputs above exercise the assignment and the neighbour margins, not only the explore goals and the
    plain approach (else the row test would check less than it says)."""
    inputs = team_inputs(49, seed=49)
    policy = ClassicalSearchTrackPolicy.for_environment(0.1, PhysicsParams())
    observation = observe(inputs, None)
    planned = []
    steer = policy.steer

    def recording(positions, velocities, goals, neighbours, obstacles, team=None):
        planned.append((positions, velocities, goals, neighbours, obstacles))
        return steer(positions, velocities, goals, neighbours, obstacles, team)

    policy.steer = recording  # type: ignore[method-assign]
    actions = policy.act(observation)
    positions, velocities, goals, neighbours, obstacles = planned[0]
    axis = SPEC.pixel_centres()
    llr = policy.log_likelihood_ratio(observation.gp_mean[None], observation.gp_std[None], axis)
    explore = policy._explore_goals(llr, positions, np.arange(49), neighbours, axis)
    assert np.any(goals != explore)  # some goal is a target candidate
    alone = steer(positions, velocities, goals, np.zeros_like(neighbours), obstacles)[0]
    assert np.any(alone != actions)  # some neighbour's margin changed an action


def test_a_goal_offset_and_the_baselines_give_a_row_its_bits_whatever_the_batch():
    n = 12
    inputs = team_inputs(n, seed=5)
    offset = np.random.default_rng(6).uniform(-0.2, 0.2, (n, 2))
    classical = ClassicalSearchTrackPolicy.for_environment(0.1, PhysicsParams())
    whole = observe(inputs, None)
    moved = classical.act(whole, goal_offset=offset)
    for rows in row_selections(n, seed=7):
        r = list(rows)
        assert classical.act(observe(inputs, rows), goal_offset=offset[r]).tobytes() == moved[r].tobytes()
        assert HoverPolicy().act(observe(inputs, rows)).shape == (len(rows), 2)
        station, agent = RandomPolicy(), RandomPolicy()
        station.reset(3)
        agent.reset(3)  # every copy is reset with the flight's policy seed: it draws what the station draws
        assert agent.act(observe(inputs, rows)).tobytes() == station.act(whole)[r].tobytes()


def test_rows_that_are_not_the_teams_are_refused():
    mean, std, positions, velocities, adjacency, obstacles = team_inputs(3, seed=0)
    with pytest.raises(ValueError, match="rows"):
        build_observation(mean[:1], std[:1], positions, velocities[:1], adjacency[:1], obstacles, SPEC, rows=(3,))
    with pytest.raises(ValueError, match="do not fit"):
        build_observation(mean[:1], std[:1], positions, velocities[:1], adjacency, obstacles, SPEC, rows=(0,))


@pytest.mark.parametrize("stem", ["maddpg_a3t3o2", "residual_a3t3o2"])
def test_an_exported_actor_flown_row_by_row_gives_each_row_its_bits_alone(stem):
    """A flight runs the actor one agent at a time (`row_by_row`), so an agent's own row alone is the station's
    row; a residual actor's base is the classical controller, row-independent itself."""
    pytest.importorskip("torch")
    from cfswarm.policy.runtime import load_policy

    policy = load_policy(MODELS / stem, sensor_sigma_n=0.1, row_by_row=True)
    n = 10
    inputs = team_inputs(n, seed=11)
    actions = policy.act(observe(inputs, None))
    assert actions.shape == (n, 2) and np.all(np.isfinite(actions))
    for rows in [(0,), (4,), (n - 1,), (1, 5, 8)]:
        assert policy.act(observe(inputs, rows)).tobytes() == actions[list(rows)].tobytes(), rows


def test_a_distributed_flight_and_its_replay_run_the_actor_row_by_row_an_in_process_one_the_batch(tmp_path):
    """make_policy reads the mode from the flight's config, which the log records: a distributed flight's replay
    runs the actor row by row as its agents did, an in-process flight keeps the batch it flew with."""
    pytest.importorskip("torch")
    from cfswarm.deploy.config import default_dry_run_config_path, loads_config
    from cfswarm.deploy.station.runner import make_policy

    text = (
        default_dry_run_config_path().read_text().replace('policy = "classical"', f'policy = "{MODELS}/maddpg_a3t3o2"')
    )
    assert f"{MODELS}/maddpg_a3t3o2" in text
    distributed = text + '\n[distribution]\nmode = "zenoh"\nkey_file = "flight.key"\n'
    assert make_policy(loads_config(distributed, base_dir=tmp_path), 0)[0].row_by_row
    assert not make_policy(loads_config(text, base_dir=tmp_path), 0)[0].row_by_row


def test_a_waypoint_agent_advances_its_own_route_as_the_station_does():
    """A waypoint mission's agent keeps its own progress: over steps in which agents reach waypoints, each agent's
    copy gives its row the bits of the station's batch."""
    from cfswarm.deploy.station.missions import WaypointPolicy

    n = 4
    controller = ClassicalSearchTrackPolicy.for_environment(0.1, PhysicsParams())
    routes = [np.array([[0.1 * i, 0.2], [-0.5, 0.5 - 0.1 * i], [0.6, -0.6]]) for i in range(n)]
    station = WaypointPolicy(routes, 0.15, controller)
    agents = [WaypointPolicy(routes, 0.15, controller) for _ in range(n)]
    rng = np.random.default_rng(2)
    advanced = 0
    for step in range(6):
        inputs = list(team_inputs(n, seed=step))
        inputs[2] = np.array([route[min(step // 2, 2)] for route in routes]) + rng.normal(0.0, 0.02, (n, 2))
        actions = station.act(observe(tuple(inputs), None))
        for i, agent in enumerate(agents):
            assert agent.act(observe(tuple(inputs), (i,))).tobytes() == actions[i : i + 1].tobytes(), (step, i)
        advanced = sum(station.next)
    assert advanced > 0 and [a.next[i] for i, a in enumerate(agents)] == station.next
