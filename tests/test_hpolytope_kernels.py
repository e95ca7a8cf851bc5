"""The compiled kernels of the H-polytope backend against the NumPy expressions they replace
(bit for bit where the operations are the same) and the defining properties of their results."""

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


def _farthest_reference(Z, mind, mirror, paired, spacing, budget):
    """The vertex cap's greedy rule in NumPy (argmax, first of equal maxima; norms)."""
    taken = np.zeros(len(Z), bool)
    groups = []
    while not taken.all():
        j = int(np.argmax(np.where(taken, -np.inf, mind)))
        if mind[j] < spacing:
            break
        group = [j]
        if paired[j] and mirror[j] != j and not taken[mirror[j]]:
            group.append(int(mirror[j]))
        taken[group] = True
        groups.append(group)
        budget -= len(group)
        if budget < 0:
            break
        for q in group:
            mind = np.minimum(mind, np.linalg.norm(Z - Z[q], axis=1))
    return groups


@pytest.mark.parametrize("seed", range(16))
def test_farthest_first_is_the_greedy_rule(seed):
    """Symmetric point sets (every point with its mirror) and asymmetric ones, budgets from
    none to all, a spacing that stops the loop early or never."""
    rng = np.random.default_rng(seed)
    n = 2 + seed % 3
    Z = rng.normal(size=(50, n))
    if seed % 2:
        Z = np.vstack([Z, -Z])
    dist_m, mirror = cKDTree(Z).query(-Z)
    mind = cKDTree(0.3 * rng.normal(size=(2 ** n, n))).query(Z)[0]
    paired = dist_m <= 1e-7
    spacing = (0.0, 0.5)[seed % 4 >= 2]
    budget = int(rng.integers(0, len(Z) + 5))
    order, ends = kernels.farthest_first(Z, mind.copy(), mirror.astype(np.int64), paired, spacing, budget)
    got = [order[a:b].tolist() for a, b in zip(np.r_[0, ends[:-1]], ends)]
    assert got == _farthest_reference(Z, mind, mirror, paired, spacing, budget)


@pytest.mark.parametrize("seed", range(12))
def test_pair_radius_is_the_smallest_fourier_motzkin_bound(seed):
    """Against the vectorized bound over every pair of rows and generator, with antiparallel
    row pairs (d = 0) among them, which both skip; given the pairs, or every pair (empty
    pair lists)."""
    rng = np.random.default_rng(seed)
    n, m = 2 + seed % 2, 1 + seed % 3
    R = rng.normal(size=(30, n))
    R = np.vstack([R, -R[:5]])  # antiparallel pairs
    r = rng.uniform(1.0, 2.0, size=len(R))
    G = 0.3 * rng.normal(size=(n, m))
    x = 0.1 * rng.normal(size=n)
    i, j = np.triu_indices(len(R), 1)
    got = kernels.pair_radius(R, r, G, x, i, j, 1e-12)
    every = kernels.pair_radius(R, r, G, x, np.zeros(0, np.int64), np.zeros(0, np.int64), 1e-12)
    best = np.inf
    for g in G.T:
        b = R @ g
        apart = b[i] * b[j] < 0
        wi, wj = np.abs(b[j][apart]), np.abs(b[i][apart])
        D = wi[:, None] * R[i[apart]] + wj[:, None] * R[j[apart]]
        norm = np.abs(D).sum(axis=1)
        ok = norm > 1e-12 * (wi * np.abs(R[i[apart]]).sum(axis=1) + wj * np.abs(R[j[apart]]).sum(axis=1))
        h = (wi * r[i[apart]] + wj * r[j[apart]])[ok]
        vals = (h + np.abs(D[ok] @ G).sum(axis=1) - D[ok] @ x) / norm[ok]
        best = min(best, float(vals.min(initial=np.inf)))
    assert got == pytest.approx(best, rel=1e-12, abs=0.0)
    assert every == pytest.approx(best, rel=1e-12, abs=0.0), "empty pair lists: every pair"
