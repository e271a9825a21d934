import numpy as np
import pytest
from cfswarm.consensus import GPConfig, GPTeam, MapGrid, SignalField
from cfswarm.policy.baselines import (
    ClassicalSearchTrackPolicy,
    HoverPolicy,
    RandomPolicy,
)
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.evaluate import run_episodes
from cfswarm.policy.interface import Policy
from cfswarm.policy.observation import ObservationSpec, build_observation
from cfswarm.policy.physics import PhysicsParams, physics_step
from cfswarm.policy.scenario import Scenario
from cfswarm.policy.shield import action_for

SPEC = ObservationSpec(image_size=32)


def maps_after_a_pass(target, sigma=0.1, y_path=0.0):
    """GP maps of one agent that flew x = -0.5 .. 0.5 at y = y_path past a target."""
    team = GPTeam(1, (), config=GPConfig(noise_var=sigma**2))
    field = SignalField(np.array([target]))
    rng = np.random.default_rng(0)
    for x in np.linspace(-0.5, 0.5, 100):
        p = np.array([[x, y_path]])
        team.fuse(p, field.value(p) + sigma * rng.standard_normal(1))
    mean, std = team.maps(MapGrid(32, 32))
    return mean[0], std[0]


def test_every_baseline_is_a_policy():
    for policy in (HoverPolicy(), RandomPolicy(), ClassicalSearchTrackPolicy()):
        assert isinstance(policy, Policy)


@pytest.mark.parametrize("offset", [0.2, 0.3])
def test_evidence_map_locates_a_target_passed_at_a_distance(offset):
    mean, std = maps_after_a_pass([0.05, offset])
    axis = SPEC.pixel_centres()
    llr = ClassicalSearchTrackPolicy().log_likelihood_ratio(mean[None, None], std[None, None], axis)[0, 0]
    r, c = np.unravel_index(np.argmax(llr), llr.shape)
    # one straight pass cannot tell a target from its mirror image across the path
    assert abs(axis[c] - 0.05) < 0.1 and abs(abs(axis[r]) - offset) < 0.1
    assert llr.max() > ClassicalSearchTrackPolicy().params.detect_llr


def test_evidence_map_rules_out_what_was_covered_and_not_what_was_not():
    mean, std = maps_after_a_pass([5.0, 5.0])  # no target in the workspace
    axis = SPEC.pixel_centres()
    llr = ClassicalSearchTrackPolicy().log_likelihood_ratio(mean[None, None], std[None, None], axis)[0, 0]
    assert llr.max() < ClassicalSearchTrackPolicy().params.detect_llr
    on_path = llr[16, 16]
    far_corner = llr[31, 31]
    assert on_path < -5.0 and abs(far_corner) < 0.5


def _observation(positions, mean=None):
    n = len(positions)
    mean = np.zeros((n, 32, 32)) if mean is None else mean
    return build_observation(
        mean,
        np.ones_like(mean),
        np.array(positions, float),
        np.zeros((n, 2)),
        ~np.eye(n, dtype=bool),
        np.zeros((0, 2)),
        SPEC,
    )


def test_an_agents_action_depends_on_its_own_maps_only():
    """A distributed agent plans with its own maps in every row (docs/distribution.md §5); the station's replay plans
    every agent at once, with NaN maps for one missing from the step: agent 0 must get the same action both ways."""
    mean, std = maps_after_a_pass([5.0, 5.0])  # the path is ruled out: the explore value shifts those pixels down
    positions, adjacency = np.array([[0.0, -0.3], [0.2, 0.3]]), ~np.eye(2, dtype=bool)

    def act(means, stds):
        obs = build_observation(means, stds, positions, np.zeros((2, 2)), adjacency, np.zeros((0, 2)), SPEC)
        return ClassicalSearchTrackPolicy().act(obs)

    alone = act(np.stack([mean, mean]), np.stack([std, std]))
    with_a_missing_neighbour = act(np.stack([mean, np.full_like(mean, np.nan)]), np.stack([std, np.nan * std]))
    assert np.all(np.isfinite(alone)) and np.abs(alone[0]).max() > 0.01
    assert np.array_equal(with_a_missing_neighbour[0], alone[0]), (with_a_missing_neighbour, alone)


def test_hungarian_sends_each_agent_to_a_different_candidate():
    gx, gy = np.meshgrid(SPEC.pixel_centres(), SPEC.pixel_centres())

    def bump(x: float, y: float) -> np.ndarray:
        return np.exp(-0.5 * ((gx - x) ** 2 + (gy - y) ** 2) / 0.06)

    mean = bump(-0.5, 0.0) + bump(0.5, 0.0)
    positions = [[-0.1, 0.0], [0.1, 0.0]]  # both closer to the middle than to any candidate
    actions = ClassicalSearchTrackPolicy().act(_observation(positions, np.stack([mean, mean])))
    assert actions[0, 0] < -0.5 and actions[1, 0] > 0.5


def test_controller_keeps_clear_of_obstacles_and_neighbours_on_a_collision_course():
    gx, gy = np.meshgrid(SPEC.pixel_centres(), SPEC.pixel_centres())
    peak = np.exp(-0.5 * ((gx - 0.6) ** 2 + gy**2) / 0.06)  # a target straight behind the obstacle
    obstacles = np.array([[0.0, 0.0]])
    policy = ClassicalSearchTrackPolicy()
    physics = PhysicsParams()
    pos, vel = np.array([[[-0.6, 0.0]]]), np.zeros((1, 1, 2))
    closest = np.inf
    for _ in range(150):
        obs = build_observation(
            peak[None], np.ones((1, 32, 32)), pos[0], vel[0], np.zeros((1, 1), bool), obstacles, SPEC
        )
        pos, vel = physics_step(pos, vel, policy.act(obs)[None], obstacles[None], physics)
        closest = min(closest, np.linalg.norm(pos[0, 0] - obstacles[0]))
    assert closest > 0.15 + 0.01  # never touches (collision below 0.15)
    assert np.linalg.norm(pos[0, 0] - [0.6, 0.0]) < 0.1  # and slides around it to the target
    # two agents swapping places head-on pass each other without touching
    pos, vel = np.array([[[-0.4, 0.0], [0.4, 0.0]]]), np.zeros((1, 2, 2))
    goals = pos[:, ::-1].copy()
    closest = np.inf
    for _ in range(150):
        action = policy.steer(pos, vel, goals, np.array([[[False, True], [True, False]]]), np.zeros((1, 0, 2)))
        pos, vel = physics_step(pos, vel, action, np.zeros((1, 0, 2)), physics)
        closest = min(closest, np.linalg.norm(pos[0, 0] - pos[0, 1]))
    assert closest > 0.1
    np.testing.assert_allclose(pos, goals, atol=0.05)


def test_deadbeat_inversion_reaches_the_desired_velocity_in_one_step():
    policy = ClassicalSearchTrackPolicy()
    velocity = np.array([[0.04, -0.02]])
    desired = np.array([[0.05, 0.0]])
    action = action_for(desired, velocity, policy.physics)
    _, new_velocity = physics_step(
        np.zeros((1, 1, 2)), velocity[None], action[None], np.zeros((1, 0, 2)), PhysicsParams()
    )
    np.testing.assert_allclose(new_velocity[0], desired, atol=1e-12)


@pytest.mark.slow
def test_classical_beats_hover_and_random_on_a_short_paired_run():
    config = EnvConfig(scenario=Scenario.parse("A3T3O2"), episode_length=60)
    hover = run_episodes(HoverPolicy(), config, 8, seed=123)
    random = run_episodes(RandomPolicy(), config, 8, seed=123)
    classical = run_episodes(ClassicalSearchTrackPolicy(), config, 8, seed=123)
    assert classical.mean("r_avg") > hover.mean("r_avg") + 0.03
    assert classical.mean("r_avg") > random.mean("r_avg") + 0.03
    assert classical.mean("cr_aa") == 0.0 and classical.mean("cr_ao") == 0.0
