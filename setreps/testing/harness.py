"""The plumbing of the conformance kit: the random ``_Case`` every check runs on (inputs in the
shape the recursion produces, the primitive comparisons), the ``CheckReport`` of what ran, the
tolerances, and the oracles shared by the checks (``_encoding``, ``_support_point``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..backend import LinearEncoding, SetBackend
from ..boxes import Box
from ..errors import ContractError

#: Relative tolerance of the membership and support comparisons: ``contains(s, x, tol=TOL)``,
#: and support values compared up to TOL (1 + |value|). Enlargements below it are invisible.
TOL = 1e-7
#: A boundary point stepped by this factor (relative to its distance from the centre) outward
#: must be refused by ``contains``, inward accepted.
OUTSIDE_STEP = 1e-5
#: Gauges within this of 1 are not compared between ``contains`` and the membership LP.
BOUNDARY_BAND = 1e-6
#: x + rho (1 + INSCRIBED_STEP) [-1, 1]^n must stick out of the set when rho is claimed exact.
INSCRIBED_STEP = 1e-4
#: Uniform points of the interval hull in the Monte Carlo check of ``volume``.
VOLUME_POINTS = 300
#: Allowed deviation of the Monte Carlo volume fraction, in standard deviations (plus 2 points).
VOLUME_SIGMAS = 5.0


@dataclass
class CheckReport:
    backend: str
    checks: dict[str, int] = field(default_factory=dict)

    def count(self, name: str) -> None:
        self.checks[name] = self.checks.get(name, 0) + 1


class _Case:
    """One random case: a dimension, a generator and the backend under test."""

    def __init__(self, backend: SetBackend, n: int, seed: int, report: CheckReport) -> None:
        self.be = backend
        self.n = n
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.report = report

    def fail(self, check: str, what: str) -> AssertionError:
        return AssertionError(f"check_backend({self.be.name!r}): {check} failed in R^{self.n} "
                              f"(case seed {self.seed}): {what}")

    def directions(self, count: int = 24) -> np.ndarray:
        d = self.rng.normal(size=(count, self.n))
        return np.vstack([np.eye(self.n), -np.eye(self.n), d / np.linalg.norm(d, axis=1, keepdims=True)])

    def tol(self, scale: float) -> float:
        return TOL * (1.0 + abs(scale))

    # -- random inputs in the shape the recursion produces -------------------------------------
    def box(self, center: np.ndarray | None = None, scale: float = 1.0) -> Box:
        c = self.rng.normal(size=self.n) if center is None else center
        r = scale * self.rng.uniform(0.3, 1.5, size=self.n)
        return Box(c - r, c + r)

    def invertible(self) -> np.ndarray:
        while True:
            M = np.eye(self.n) + 0.5 * self.rng.normal(size=(self.n, self.n))
            if np.linalg.cond(M) < 50:
                return M

    def typical_set(self) -> Any:
        """A set built like Lambda_k: a box, mapped, plus an input zonotope, intersected with a
        co-centred box, reduced (one or two rounds)."""
        be = self.be
        s = be.from_box(self.box())
        for _ in range(int(self.rng.integers(1, 3))):
            s = be.affine_map(s, self.invertible(), self.rng.normal(size=self.n))
            s = be.minkowski_sum(s, np.zeros(self.n), 0.3 * self.rng.normal(size=(self.n, 2)))
            c = be.center(s)
            hull = be.interval_hull(s)
            r = np.maximum(hull.hi - c, c - hull.lo) * self.rng.uniform(0.6, 1.2, size=self.n)
            s2 = be.intersect_box(s, Box(c - r, c + r))
            if s2 is None:
                raise self.fail("intersect_box", "a co-centred box intersection came out empty")
            s = be.reduce(s2)
        return s

    # -- primitive comparisons -------------------------------------------------------------------
    def points_in(self, check: str, s: Any, pts: np.ndarray, label: str) -> None:
        for p in pts:
            if not self.be.contains(s, p, tol=TOL):
                raise self.fail(check, f"{label}: point {np.round(p, 6).tolist()} is not in the exact set")

    def support_le(self, check: str, inner: Callable[[np.ndarray], float],
                   outer: Callable[[np.ndarray], float], label: str, equal: bool = False) -> None:
        for d in self.directions():
            a, b = inner(d), outer(d)
            if a > b + self.tol(b):
                raise self.fail(check, f"{label}: support {a:.9g} > {b:.9g} in direction {np.round(d, 4).tolist()}")
            if equal and abs(a - b) > 1e-6 * (1 + abs(b)):
                raise self.fail(check, f"{label}: declared exact, but support {a:.9g} != {b:.9g}")
        self.report.count(check)


def _box_support(box: Box, d: np.ndarray) -> float:
    return float(d @ box.center + np.abs(d) @ box.radius)


def _encoding(be: SetBackend, s: Any) -> LinearEncoding | None:
    """The backend's linear encoding of s, or None where it has none (non-polyhedral sets)."""
    try:
        return be.linear_encoding(s)
    except ContractError:
        return None


def _support_point(be: SetBackend, s: Any, enc: LinearEncoding | None, l: np.ndarray) -> np.ndarray:
    """A point of s maximising l^T x: the support LP on the encoding, else the gradient of the
    support function by central differences (exact for a polytope at a generic l, O(h^2) for a
    smooth set)."""
    from ..geometry import support_point

    if enc is not None:
        return support_point(enc, l)
    h = 1e-6 * np.linalg.norm(l)
    eye = np.eye(l.size)
    return np.array([(be.support(s, l + h * e) - be.support(s, l - h * e)) / (2 * h) for e in eye])
