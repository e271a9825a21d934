"""Shared references for the consensus tests: an independent centralised E-dimensional GP."""

import numpy as np
import pytest

from cfswarm.consensus import kl_basis


def centralised_e_gp(points, y, query, noise_var=0.01, var_mode="paper"):
    """Paper eq. (8)-(9) written out directly on all samples (np.linalg.solve, not the library code).

    points: a sequence of (..., 2) arrays (e.g. one per step), y: the matching sequence of values."""
    basis = kl_basis()
    g = basis.features(np.concatenate([np.reshape(p, (-1, 2)) for p in points]))
    phi = basis.features(query)
    precision = g.T @ g + noise_var * np.diag(1.0 / basis.eigenvalues)
    coef = np.linalg.solve(precision, g.T @ np.concatenate([np.ravel(v) for v in y]))
    var = noise_var * np.einsum("pe,pe->p", phi, np.linalg.solve(precision, phi.T).T)
    if var_mode == "paper":
        var = var + np.maximum(1.0 - np.einsum("pe,pe,e->p", phi, phi, basis.eigenvalues), 0.0)
    return phi @ coef, np.sqrt(var)


@pytest.fixture
def reference_gp():
    return centralised_e_gp


@pytest.fixture
def rng():
    return np.random.default_rng(20220101)
