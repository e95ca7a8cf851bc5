"""The compiled kernels of the H-polytope vertex enumeration against the NumPy expressions
they replace (bit for bit) and the defining properties of their results."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from setreps_backends.hpolytope import kernels


def _unique_reference(Z: np.ndarray, tol: float) -> np.ndarray:
    """The greedy rule by a k-d tree's pairs: j is dropped if a kept i < j is within tol."""
    drop = np.zeros(len(Z), bool)
    for i, j in sorted(cKDTree(Z).query_pairs(tol, p=np.inf)):
        if not drop[i]:
            drop[j] = True
    return np.flatnonzero(~drop)


def _clustered(rng: np.random.Generator, n: int, tol: float) -> np.ndarray:
    """Points with near-duplicates (within tol, just beyond it, and chains of them)."""
    Z = rng.normal(size=(60, n))
    near = Z[rng.integers(0, 60, 40)] + rng.uniform(-1.0, 1.0, size=(40, n)) * tol
    beyond = Z[rng.integers(0, 60, 10)] + 1.5 * tol
    chain = Z[:5] + 0.9 * tol * np.arange(1, 4)[:, None, None]
    out = np.vstack([Z, near, beyond, chain.reshape(-1, n)])
    return out[rng.permutation(len(out))]


@pytest.mark.parametrize("seed", range(20))
def test_unique_points_is_the_greedy_rule_and_leaves_no_kept_pair_within_tol(seed):
    rng = np.random.default_rng(seed)
    tol = 1e-10 * 10.0 ** int(rng.integers(0, 8))
    Z = _clustered(rng, 2 + seed % 3, tol)
    kept = kernels.unique_points(Z, tol)
    np.testing.assert_array_equal(kept, _unique_reference(Z, tol))
    K = Z[kept]
    gaps = np.abs(K[:, None, :] - K[None, :, :]).max(axis=2)
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() > tol
    dropped = np.setdiff1d(np.arange(len(Z)), kept)
    if dropped.size:  # every dropped point is within tol of a kept earlier one
        d = np.abs(Z[dropped][:, None, :] - K[None, :, :]).max(axis=2)
        assert np.all(((d <= tol) & (kept[None, :] < dropped[:, None])).any(axis=1))


@pytest.mark.parametrize("seed", range(10))
def test_pull_inside_and_needs_refining_are_the_numpy_expressions_bit_for_bit(seed):
    rng = np.random.default_rng(50 + seed)
    n, F, m = 3, 40, 70
    A = rng.normal(size=(F, n))
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    b = rng.uniform(0.5, 1.5, size=F)
    Z = rng.normal(size=(m, n))
    AZ = A @ Z.T
    AZ[:, :10] = b[:, None] + rng.choice([0.0, 1e-13, -1e-13, 1e-8, 1e-6], size=(F, 10))
    out, slack = kernels.pull_inside(Z, AZ, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(AZ > 0, b[:, None] / AZ, np.inf)
    theta = np.minimum(1.0, ratio.min(axis=0))
    np.testing.assert_array_equal(out, Z * theta[:, None])
    np.testing.assert_array_equal(slack, b[:, None] - AZ * theta)
    assert np.all(out[10:] @ A.T <= b * (1 + 1e-12))  # where AZ = A Z^T: the points are in {z : A z <= b}
    s = np.abs(b[:, None] - AZ)
    want = np.where(s <= 1e-7, s, 0.0).max(axis=0) > 1e-12
    np.testing.assert_array_equal(kernels.needs_refining(AZ, b, 1e-7, 1e-12), want)
