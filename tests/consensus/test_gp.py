import numpy as np
import pytest

from cfswarm.consensus import (
    GPConfig,
    GPSums,
    MapGrid,
    accumulate,
    grid_projector,
    kl_basis,
    merge_states,
    mix,
    posterior,
    predict_points,
)


def _random_sums(rng, shape, samples):
    basis = kl_basis()
    sums = GPSums.zeros(shape, basis.dim)
    points = rng.uniform(-1, 1, shape + (samples, 2))
    accumulate(sums, basis.features(points), rng.normal(0.3, 0.5, shape + (samples,)))
    return sums


def test_sums_posterior_equals_the_papers_eq_12_and_13(rng):
    """Under synchrony A = w alpha, and c = sigma^2 / N equals the paper's sigma^2 / (wN) on alpha."""
    basis, n_agents, w, noise_var = kl_basis(), 3, 25, 0.01
    sums = _random_sums(rng, (n_agents,), w)
    post = posterior(basis, sums.matrix, sums.vector, n_agents, noise_var)
    query = rng.uniform(-1, 1, (30, 2))
    mean, std = predict_points(basis, post, query, "paper")
    phi = basis.features(query)
    for i in range(n_agents):
        alpha, beta = sums.matrix[i] / w, sums.vector[i] / w
        reg = alpha + noise_var / (w * n_agents) * np.diag(1.0 / basis.eigenvalues)
        np.testing.assert_allclose(mean[i], phi @ np.linalg.solve(reg, beta), rtol=1e-9, atol=1e-11)
        eq13 = 1.0 - np.einsum("pe,pe->p", phi, np.linalg.solve(reg, alpha @ np.diag(basis.eigenvalues) @ phi.T).T)
        np.testing.assert_allclose(std[i] ** 2, eq13, rtol=1e-9, atol=1e-11)


def test_grid_projection_equals_pointwise_prediction(rng):
    basis, grid = kl_basis(), MapGrid(24, 40)
    sums = _random_sums(rng, (2, 3), 15)
    post = posterior(basis, sums.matrix, sums.vector, 3, 0.01)
    for mode in ("paper", "model"):
        mean, std = grid_projector(basis, grid).maps(post, mode)
        mean_p, std_p = predict_points(basis, post, grid.points, mode)
        assert mean.shape == (2, 3, 24, 40)
        np.testing.assert_allclose(mean, grid.image(mean_p), atol=1e-12)
        np.testing.assert_allclose(std, grid.image(std_p), atol=1e-12)


def test_no_data_gives_the_prior():
    basis, grid = kl_basis(), MapGrid(8, 8)
    empty = GPSums.zeros((), basis.dim)
    post = posterior(basis, empty.matrix, empty.vector, 3, 0.01)
    mean, std = grid_projector(basis, grid).maps(post, "paper")
    assert np.all(mean == 0.0)
    np.testing.assert_allclose(std, 1.0, atol=1e-12)
    _, std_model = grid_projector(basis, grid).maps(post, "model")
    np.testing.assert_allclose(std_model, grid.image(np.sqrt(basis.prior_variance(grid.points))), atol=1e-12)


def test_mix_with_doubly_stochastic_weights_keeps_the_sum(rng):
    sums = _random_sums(rng, (4,), 5)
    weights = np.full((4, 4), 0.25)
    matrix, vector = mix(weights, sums.matrix, sums.vector)
    np.testing.assert_allclose(matrix.sum(0), sums.matrix.sum(0), rtol=1e-13)
    np.testing.assert_allclose(matrix, np.broadcast_to(sums.matrix.mean(0), matrix.shape), rtol=1e-13)
    np.testing.assert_allclose(vector.sum(0), sums.vector.sum(0), rtol=1e-13, atol=1e-14)


def test_merge_states_is_the_same_bits_for_one_receiver_as_in_any_batch(rng):
    """An agent's node merges its accepted neighbours alone (B = 1, no padding); the station merges every agent
    at once with zero weights for the states it did not hear: the bits must agree (docs/distribution.md §4)."""
    n = 9
    states = _random_sums(rng, (n,), 6)
    # entry (0, 5) is -0.0 in every state but agent 0's (+0.0): an agent that does not hear agent 0 sums only
    # -0.0 terms there alone, and a zero-weight +0.0 term from agent 0 in the batch
    states.matrix[1:, 0, 5] = states.matrix[1:, 5, 0] = -0.0
    links = np.triu(rng.random((n, n)) < 0.6, k=1)
    links = links | links.T
    links[0, 1:4] = links[1:4, 0] = False
    weights = np.where(links, rng.uniform(0.01, 1.0 / n, (n, n)), 0.0)
    batch_matrix, batch_vector = merge_states(states.matrix, states.vector, weights)
    for b in range(n):
        heard = np.flatnonzero(links[b])
        alone = merge_states(
            states.matrix[b : b + 1],
            states.vector[b : b + 1],
            weights[b : b + 1, heard],
            (states.matrix[heard], states.vector[heard]),
        )
        assert alone[0][0].tobytes() == batch_matrix[b].tobytes()
        assert alone[1][0].tobytes() == batch_vector[b].tobytes()
        self_weight = 1.0 - weights[b].sum()
        expected = self_weight * states.matrix[b] + np.tensordot(weights[b, heard], states.matrix[heard], axes=1)
        np.testing.assert_allclose(batch_matrix[b], expected, rtol=1e-12, atol=1e-14)
    assert np.array_equal(batch_matrix, np.swapaxes(batch_matrix, -1, -2))
    isolated = np.flatnonzero(~links.any(axis=1))
    assert batch_matrix[isolated].tobytes() == (states.matrix[isolated] + 0.0).tobytes()
    # a receiver in a batch of 3 computes what it computes in the batch of 9
    three = merge_states(states.matrix[:3], states.vector[:3], weights[:3], (states.matrix, states.vector))
    assert three[0].tobytes() == batch_matrix[:3].tobytes() and three[1].tobytes() == batch_vector[:3].tobytes()


def test_accumulate_honours_the_mask(rng):
    basis = kl_basis()
    sums = GPSums.zeros((3,), basis.dim)
    phi = basis.features(rng.uniform(-1, 1, (3, 1, 2)))
    accumulate(sums, phi, np.ones((3, 1)), np.array([[True], [False], [True]]))
    assert sums.samples.tolist() == [1, 0, 1]
    assert np.all(sums.matrix[1] == 0) and np.all(sums.vector[1] == 0)
    np.testing.assert_allclose(sums.matrix[0], np.outer(phi[0, 0], phi[0, 0]))


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="noise_var"):
        GPConfig(noise_var=0.0)
    with pytest.raises(ValueError, match="var_mode"):
        GPConfig(var_mode="exact")
