import numpy as np
import pytest
from cfswarm.policy.metrics import MetricsAccumulator
from cfswarm.policy.reward import (
    RewardParams,
    StepOutcome,
    assigned_distances,
    score_step,
    target_reward,
)

R = RewardParams()


def factor(d):
    return 0.1 + 0.9 * np.exp(-d / 0.4)


def test_assignment_is_optimal_not_greedy():
    targets = np.array([[0.0, 0.0], [1.0, 0.0]])
    agents = np.array([[0.9, 0.0], [2.0, 0.0]])
    # greedy on the closest pair would take (t1, a0) = 0.1 and leave (t0, a1) = 2.0
    assert sorted(assigned_distances(targets, agents)) == pytest.approx([0.9, 1.0])


def test_more_agents_than_targets_uses_the_nearest_agent_only():
    targets = np.array([[0.0, 0.0]])
    agents = np.array([[0.5, 0.0], [0.0, 0.2], [-0.9, 0.0]])
    assert assigned_distances(targets, agents) == pytest.approx([0.2])


def test_fewer_agents_than_targets_leaves_the_others_unassigned():
    targets = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, -0.7]])
    agents = np.array([[0.35, 0.0]])
    assert assigned_distances(targets, agents) == pytest.approx([0.05])
    two = np.array([[0.35, 0.0], [0.0, -0.5]])
    assert sorted(assigned_distances(targets, two)) == pytest.approx([0.05, 0.2])


def test_target_reward_is_the_geometric_mean_over_assigned_pairs():
    assert target_reward(np.array([0.0]), R) == pytest.approx(1.0)
    assert target_reward(np.array([0.4]), R) == pytest.approx(0.1 + 0.9 / np.e)
    assert target_reward(np.array([0.0, 0.4]), R) == pytest.approx(np.sqrt(0.1 + 0.9 / np.e))
    assert target_reward(np.array([1e9]), R) == pytest.approx(0.1)


def test_team_reward_zeroed_by_any_collision_and_self_is_never_a_collision():
    targets = np.array([[[0.0, 0.0], [0.5, 0.5]]])
    obstacles = np.array([[[-0.8, -0.8]]])
    clear = score_step(np.array([[[0.0, 0.1], [0.5, 0.5]]]), targets, obstacles, R)
    assert clear.reward[0] == pytest.approx(np.sqrt(factor(0.1) * factor(0.0)))
    assert not clear.aa_overlaps.any() and not clear.ao_overlaps.any()
    bump = score_step(np.array([[[0.0, 0.0], [0.0, 0.0999]]]), targets, obstacles, R)
    assert bump.reward[0] == 0.0 and bump.aa_overlaps[0].tolist() == [True, True]
    assert bump.r_target[0] > 0.0
    touch = score_step(np.array([[[-0.8, -0.66], [0.5, 0.5]]]), targets, obstacles, R)
    assert touch.reward[0] == 0.0 and touch.ao_overlaps[0].tolist() == [True, False]
    edge = score_step(np.array([[[-0.8, -0.65], [0.5, 0.5]]]), targets, obstacles, R)
    assert edge.reward[0] > 0.0  # 0.15 apart is not an overlap: MPE's test is dist < r_a + r_b


def test_metrics_on_a_hand_made_two_episode_run():
    acc = MetricsAccumulator()
    f = np.zeros((2, 3), dtype=bool)
    one = np.array([[True, False, False], [False, False, False]])
    pair = np.array([[False, False, False], [True, True, False]])
    acc.add(StepOutcome(np.array([0.5, 0.0]), np.array([0.5, 0.6]), np.array([0.4, 0.3]), f, one))
    acc.add(StepOutcome(np.array([0.0, 0.0]), np.array([0.7, 0.8]), np.array([0.3, 0.2]), pair, one))
    acc.add(StepOutcome(np.array([1.0, 0.3]), np.array([1.0, 0.3]), np.array([0.0, 0.9]), f, f))
    acc.add(StepOutcome(np.array([0.5, 0.1]), np.array([0.5, 0.1]), np.array([0.2, 0.6]), f, f))
    m = acc.result()
    assert m.r_avg.tolist() == pytest.approx([0.5, 0.1])
    assert m.d_final.tolist() == pytest.approx([0.2, 0.6])
    assert m.cr_aa.tolist() == pytest.approx([0.0, 0.25])
    assert m.cr_ao.tolist() == pytest.approx([0.5, 0.0])
    assert m.cr_aa_per_agent.tolist() == pytest.approx([0.0, 2 / 12])
    assert m.cr_ao_per_agent.tolist() == pytest.approx([2 / 12, 0.0])
    assert m.mean("r_avg") == pytest.approx(0.3)
    assert m.standard_error("r_avg") == pytest.approx(np.std([0.5, 0.1], ddof=1) / np.sqrt(2))
    assert m.first(1).episodes == 1
