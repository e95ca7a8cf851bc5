"""The set values of the ellipsoid backend (``setreps_backends.ellipsoid``): ``Ellipsoid(q, Q)``
and ``Parallelotope(c, G)``, immutable, with their exact operations (affine map, support,
membership, volume, interval hull, projection, sampling; docs/operators.md#ellipsoid).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from math import gamma, pi
from typing import Union

import numpy as np

from setreps.arrays import finite_array
from setreps.backend import LinearEncoding
from setreps.tolerances import needs_recentering
from setreps.errors import InputError

from .ellipsoid_kernels import box_radius
from .ellipsoid_ops import (
    ROUNDING_SHRINK,
    VERTEX_MAX_DIM,
    inscribed_radius_bound,
    log_abs_det_lower,
    lower_factor,
    orthant_signs,
    triangular_inverse,
)


#: Relative asymmetry |Q - Q^T| tolerated in a user-given shape matrix (it is symmetrized).
SYMMETRY_TOL = 1e-10
#: Vertices of the polygon inscribed in a projected ellipse (inscribed: inside the set).
POLYGON_VERTICES = 128


def checked_array(value: object, name: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``setreps.arrays.finite_array`` (a read-only float64 copy, finite, of the given shape,
    one-dimensional of any length for None; its errors otherwise), with one test for the
    arrays the backend computes itself: a float64 ndarray of that shape whose entries are all
    finite is copied without the separate checks."""
    if (isinstance(value, np.ndarray) and value.dtype == np.float64
            and (value.ndim == 1 if shape is None else value.shape == shape) and np.isfinite(value).all()):
        arr = value.copy()
        arr.setflags(write=False)
        return arr
    return finite_array(value, name, (None,) if shape is None else shape)


@lru_cache(maxsize=None)
def strict_upper(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The indices (rows, columns) of the entries above the diagonal of an n x n matrix."""
    return np.triu_indices(n, 1)


def shrunk(F: np.ndarray) -> np.ndarray:
    """F scaled by 1 - ROUNDING_SHRINK: the set q + F B2 shrunk by more than the rounding of
    the factor computed, so that it stays inside the exact result (inner)."""
    return (1.0 - ROUNDING_SHRINK) * F


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """E(q, Q) = {x : (x - q)^T Q^{-1} (x - q) <= 1} = q + L B2 with Q = L L^T
    (docs/operators.md#ellipsoid).

    ``Q`` must be symmetric positive definite. ``Ellipsoid.from_factor(q, G)`` builds
    q + G B2 from any invertible square factor G without forming G G^T (better for thin sets).
    """

    q: np.ndarray
    Q: np.ndarray
    L: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q = finite_array(self.q, "ellipsoid center", (None,))
        n = q.size
        Q = finite_array(self.Q, "ellipsoid shape matrix", (n, n))
        if np.abs(Q - Q.T).max(initial=0.0) > SYMMETRY_TOL * max(np.abs(Q).max(initial=0.0), 1e-300):
            raise InputError("ellipsoid shape matrix is not symmetric")
        try:
            L = np.linalg.cholesky(0.5 * (Q + Q.T))
        except np.linalg.LinAlgError:
            raise InputError("ellipsoid shape matrix is not positive definite (the set must be "
                             "full-dimensional)") from None
        if lower_factor(L) is None:
            raise InputError("ellipsoid shape matrix is numerically singular")
        L.setflags(write=False)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "L", L)
        object.__setattr__(self, "Q", self._shape())

    def _shape(self) -> np.ndarray:
        Q = self.L @ self.L.T
        Q.setflags(write=False)
        return Q

    def __getattr__(self, name: str) -> np.ndarray:
        """Q = L L^T of a set built from its factor (``from_factor``, ``from_lower``), formed
        when first asked for: the backend's operators work on L alone."""
        if name != "Q" or "L" not in self.__dict__:
            raise AttributeError(name)
        Q = self._shape()
        object.__setattr__(self, "Q", Q)
        return Q

    @classmethod
    def _of(cls, q: np.ndarray, L: np.ndarray) -> "Ellipsoid":
        """q + L B2 from a checked read-only centre and a read-only lower-triangular factor."""
        self = object.__new__(cls)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "L", L)
        return self

    @classmethod
    def from_factor(cls, q: np.ndarray, G: np.ndarray) -> "Ellipsoid":
        """q + G B2 = E(q, G G^T) for an invertible square G (its Cholesky factor by QR)."""
        q = checked_array(q, "ellipsoid center")
        G = checked_array(G, "ellipsoid factor", (q.size, q.size))
        L = lower_factor(G)
        if L is None:
            raise InputError("ellipsoid factor is rank deficient (the set must be full-dimensional)")
        L.setflags(write=False)
        return cls._of(q, L)

    @classmethod
    def from_lower(cls, q: np.ndarray, L: np.ndarray) -> "Ellipsoid":
        """q + L B2 for L already lower triangular with a positive diagonal (a positive
        multiple of another ellipsoid's factor): no factorization."""
        q = checked_array(q, "ellipsoid center")
        L = checked_array(L, "ellipsoid factor", (q.size, q.size))
        if not (np.all(L.diagonal() > 0.0) and not L[strict_upper(q.size)].any()):
            raise InputError("Ellipsoid.from_lower needs a lower triangular factor with a positive diagonal")
        return cls._of(q, L)

    @property
    def dim(self) -> int:
        return self.q.size

    @cached_property
    def Linv(self) -> np.ndarray:
        return triangular_inverse(self.L)

    @property
    def log_det_factor(self) -> float:
        """log det L = log vol(E) - log vol(B2)."""
        return log_abs_det_lower(self.L)

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "Ellipsoid":
        """M E(q, Q) + t = E(M q + t, M Q M^T) (exact for invertible M)."""
        return Ellipsoid.from_factor(M @ self.q + t, M @ self.L)

    def recentered(self, x: np.ndarray) -> "Ellipsoid | None":
        """An inner ellipsoid of E centred at x: x + (1 - sigma) L B2 with
        sigma = ||L^{-1}(x - q)|| (rounded up), or None if sigma >= 1.

        For ||z|| <= 1 - sigma, x + L z = q + L (L^{-1}(x - q) + z) with the bracket in B2.
        ``intersect_box`` recentres each step at x~_k, so the rounding offset of the centre
        (amplified by A_k^{-1} at every step) never compounds along the chain."""
        x = np.asarray(x, float)
        d = x - self.q
        if not needs_recentering(d, self.q):
            return self
        sigma = float(self.gauge(x)) * (1.0 + ROUNDING_SHRINK) + np.finfo(float).eps
        if sigma >= 1.0:
            return None
        return Ellipsoid.from_factor(x.copy(), (1.0 - sigma) * self.L)

    def support(self, directions: np.ndarray) -> np.ndarray | float:
        """h_E(l) = l^T q + ||L^T l|| (batched over rows of ``directions``)."""
        d = np.asarray(directions, float)
        return d @ self.q + np.linalg.norm(d @ self.L, axis=-1)

    def gauge(self, x: np.ndarray) -> np.ndarray | float:
        """||L^{-1}(x - q)||: <= 1 exactly on E (batched over rows)."""
        z = (np.asarray(x, float) - self.q) @ self.Linv.T
        return np.linalg.norm(z, axis=-1)

    def hull_radius(self) -> np.ndarray:
        """Half-widths of the interval hull: sqrt(Q_ii) = ||L_i||."""
        return np.sqrt((self.L**2).sum(axis=1))

    def volume(self) -> float:
        n = self.dim
        return float(pi ** (n / 2) / gamma(n / 2 + 1) * np.exp(self.log_det_factor))

    def inscribed_radius(self, x: np.ndarray) -> float:
        """The largest rho with x + rho [-1, 1]^n inside E: exact up to VERTEX_MAX_DIM, a
        certified lower bound above it (0 if x is not interior).

        The box is inside E iff its vertices are; for the vertex direction b = L^{-1} sigma and
        a = L^{-1}(x - q), ||a + rho b|| <= 1 holds exactly for rho in [0, rho_sigma] with
        rho_sigma the positive root of ||b||^2 rho^2 + 2 (a.b) rho + ||a||^2 - 1 = 0. About
        the centre (a = 0) this is 1 / max over the 2^(n-1) sign patterns of ||L^{-1} sigma||.
        Up to VERTEX_MAX_DIM the minimum over the 2^n (2^(n-1) about the centre) patterns is
        the compiled ``ellipsoid_kernels.box_radius``; above it, the O(n^3) lower bound
        ``ellipsoid_ops.inscribed_radius_bound`` (docs/operators.md#ellipsoid-dimension)."""
        a = self.Linv @ (np.asarray(x, float) - self.q)
        if float(a @ a) >= 1.0:
            return 0.0
        if self.dim > VERTEX_MAX_DIM:
            return inscribed_radius_bound(self.Linv, a)
        return float(box_radius(self.Linv, a, orthant_signs(self.dim, half=not np.any(a))))

    def polygon(self, dims: tuple[int, int]) -> np.ndarray:
        """A polygon inscribed in the projection of E on ``dims`` (counter-clockwise).

        The projection is the ellipse E(q_P, P Q P^T) (exact); its POLYGON_VERTICES boundary
        points are joined, so the polygon lies inside the projected set."""
        idx = list(dims)
        F = np.linalg.cholesky(self.Q[np.ix_(idx, idx)])
        theta = np.linspace(0.0, 2.0 * pi, POLYGON_VERTICES, endpoint=False)
        return self.q[idx] + np.column_stack([np.cos(theta), np.sin(theta)]) @ F.T

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half boundary points q + L d/||d||, half uniform interior points."""
        n = self.dim
        d = rng.normal(size=(count, n))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        k_bd = count // 2
        radius = np.r_[np.ones(k_bd), rng.uniform(size=count - k_bd) ** (1.0 / n)]
        return self.q + (d * radius[:, None]) @ self.L.T


@dataclass(frozen=True, eq=False)
class Parallelotope:
    """P = c + G B_inf^n with G (n, n) invertible: a zonotope with n generators."""

    c: np.ndarray
    G: np.ndarray

    def __post_init__(self) -> None:
        c = finite_array(self.c, "parallelotope center", (None,))
        G = finite_array(self.G, "parallelotope generators", (c.size, c.size))
        if lower_factor(G) is None:
            raise InputError("parallelotope generators are rank deficient")
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "G", G)

    @property
    def dim(self) -> int:
        return self.c.size

    @cached_property
    def Ginv(self) -> np.ndarray:
        return np.linalg.inv(self.G)

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "Parallelotope":
        return Parallelotope(M @ self.c + t, M @ self.G)

    def gauge(self, x: np.ndarray) -> np.ndarray | float:
        """||G^{-1}(x - c)||_inf (batched over rows)."""
        return np.abs((np.asarray(x, float) - self.c) @ self.Ginv.T).max(axis=-1)

    def inscribed_radius(self, x: np.ndarray) -> float:
        """The largest rho with x + rho [-1, 1]^n inside P (exact): row i of G^{-1} needs
        |a_i| + rho ||(G^{-1})_i||_1 <= 1, a = G^{-1}(x - c)."""
        a = np.abs(self.Ginv @ (np.asarray(x, float) - self.c))
        if a.max() >= 1.0:
            return 0.0
        return float(((1.0 - a) / np.abs(self.Ginv).sum(axis=1)).min())

    def volume(self) -> float:
        return float(2.0**self.dim * abs(np.linalg.det(self.G)))

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half vertices (random sign patterns), half uniform points."""
        k_ext = count // 2
        lam = np.vstack([rng.choice((-1.0, 1.0), size=(k_ext, self.dim)),
                         rng.uniform(-1.0, 1.0, size=(count - k_ext, self.dim))])
        return self.c + lam @ self.G.T

    def encoding(self) -> LinearEncoding:
        """{x : -s <= G^{-1}(x - c) <= s} (for the controller LP of setreps.tracking_lp)."""
        n = self.dim
        H = np.vstack([self.Ginv, -self.Ginv])
        return LinearEncoding(Ex=np.zeros((0, n)), El=np.zeros((0, 0)), e=np.zeros(0), Px=H,
                              Pl=np.zeros((2 * n, 0)), p0=H @ self.c, p1=np.ones(2 * n))


EllipsoidSet = Union[Ellipsoid, Parallelotope]
