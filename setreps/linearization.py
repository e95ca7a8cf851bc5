"""Linearization along the nominal trajectory (eq. (7)) and its error box (eq. (8), Lemma 5).

A_k = D_x f(x~_k, u~_k), B_k = D_u f(x~_k, u~_k), c_k = f(x~_k, u~_k) - A_k x~_k - B_k u~_k.
For boxes T_x = x~_k + [[-r_x, r_x]], T_u = u~_k + [[-r_u, r_u]],
W(T_x, T_u) = W + [[-e, e]] with e_i = 1/2 [r_x; r_u]^T H_bar_i [r_x; r_u] (Lemma 5), where
H_bar_i bounds |Hess[F_i]| entrywise over T_x x T_u by interval arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import SingularJacobianError
from .spec import ReachAvoidSpec
from .system import System
from .trajectory import NominalTrajectory

#: A_k with a condition number above this is treated as singular (Assumption 1).
MAX_CONDITION = 1e12
_EPS = np.finfo(float).eps


@dataclass(frozen=True, eq=False)
class Linearization:
    """A_k, B_k, c_k (eq. (7)) for k = 0..N-1, with A_k^{-1}, and the error box of Lemma 5."""

    system: System
    traj: NominalTrajectory
    w: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    A_inv: np.ndarray
    #: per k: rigorous bounds on the rounding of the stored eq. (7) data (see ``linearize``)
    rounding_const: np.ndarray
    rounding_A: np.ndarray
    rounding_B: np.ndarray

    @cached_property
    def _preimage_terms(self) -> tuple[np.ndarray, np.ndarray]:
        u = self.traj.u
        t = -np.einsum("kij,kj->ki", self.A_inv, self.c + np.einsum("kij,kj->ki", self.B, u))
        return t, self.A_inv @ self.B

    def preimage(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_k^{-1}, t_k, A_k^{-1} B_k) of eq. (13): A_k^{-1}(Phi + Psi) = A_k^{-1} Phi + t_k +
        A_k^{-1} B_k [[-r_u, r_u]] with t_k = -A_k^{-1}(c_k + B_k u~_k) (computed once for all k)."""
        t, a_inv_b = self._preimage_terms
        return self.A_inv[k], t[k], a_inv_b[k]

    def error_radius(self, k: int | np.ndarray, rx: np.ndarray, ru: np.ndarray) -> np.ndarray:
        """e(T_x, T_u) of eq. (8), batched over K candidate boxes: rx (K, n), ru (K, m) -> (K, n).

        ``k`` is one step for all boxes, or one step per box (an int array of shape (K,)), so
        candidates of several steps go through one interval evaluation. The quadratic form
        is rounded upward (a sum of non-negative terms, inflated by its error bound).
        """
        rx = np.atleast_2d(rx)
        ru = np.atleast_2d(ru)
        ks = np.broadcast_to(np.asarray(k, dtype=np.intp), (rx.shape[0],))
        z = np.concatenate([self.traj.x[ks], self.traj.u[ks]], axis=1)
        r = np.concatenate([rx, ru], axis=1)
        # the corners rounded outward: H_bar must bound the Hessian on all of z + [[-r, r]]
        hbar = self.system.hessian_bounds(np.nextafter(z - r, -np.inf), np.nextafter(z + r, np.inf))
        e = 0.5 * np.einsum("kp,kipq,kq->ki", r, hbar, r)
        # the float A_k, B_k, c_k are not the exact eq. (7) values: add their rounding bounds
        e = (e + self.rounding_const[ks] + np.einsum("kij,kj->ki", self.rounding_A[ks], rx)
             + np.einsum("kij,kj->ki", self.rounding_B[ks], ru))
        d = r.shape[1]
        return np.nextafter(e * (1.0 + 2.0 * (d * d + 4) * _EPS), np.inf)

    def disturbance_radius(self, k: int | np.ndarray, rx: np.ndarray, ru: np.ndarray) -> np.ndarray:
        """Radius w_bar = w + e(T_x, T_u) of W(T_x, T_u) (eq. (8)), batched like
        ``error_radius``."""
        e = self.error_radius(k, rx, ru)
        total = self.w + e
        # a sum with an exact zero is exact: round up only where both terms are non-zero
        return np.where((self.w != 0) & (e != 0), np.nextafter(total, np.inf), total)


def linearize(system: System, traj: NominalTrajectory, spec: ReachAvoidSpec) -> Linearization:
    """The linearization of eq. (7) along the whole trajectory; Assumption 1 is checked at every
    nominal point."""
    x, u = traj.x[:-1], traj.u
    A, B = system.jacobians(x, u)
    c = system.f(x, u) - np.einsum("kij,kj->ki", A, x) - np.einsum("kij,kj->ki", B, u)
    cond = np.linalg.cond(A)
    bad = np.flatnonzero(~np.isfinite(cond) | (cond > MAX_CONDITION))
    if bad.size:
        k = int(bad[0])
        raise SingularJacobianError(
            f"Assumption 1: A_{k} = D_x f(x~_{k}, u~_{k}) is singular (condition number {cond[k]:.3g})",
            step=k)
    A_inv = np.linalg.inv(A)
    rounding_const, rounding_A, rounding_B = _rounding_bounds(system, x, u, A, B, c)
    for arr in (A, B, c, A_inv):
        arr.setflags(write=False)
    return Linearization(system, traj, np.asarray(spec.w, float), A, B, c, A_inv,
                         rounding_const, rounding_A, rounding_B)


def _rounding_bounds(system: System, x: np.ndarray, u: np.ndarray, A: np.ndarray, B: np.ndarray,
                     c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounds that make Lemma 5 hold for the stored float A_k, B_k, c_k.

    With the exact values f*, A*, B* at (x~, u~) and the Taylor remainder R (|R| <= e):
    f(x, u) - (A x + B u + c) = [f* - (A x~ + B u~ + c)] + (A* - A)(x - x~) + (B* - B)(u - u~) + R.
    Interval evaluation at the nominal points encloses f*, A*, B*; the float evaluation of
    A x~ + B u~ + c errs by at most gamma_{n+m+1} times its absolute terms. Returns the
    constant term (N, n) and the entrywise bounds on |A* - A| (N, n, n), |B* - B| (N, n, m).
    """
    f_iv, A_iv, B_iv = system.value_enclosures(x, u)
    lin = np.einsum("kij,kj->ki", A, x) + np.einsum("kij,kj->ki", B, u) + c
    mags = np.einsum("kij,kj->ki", np.abs(A), np.abs(x)) + np.einsum("kij,kj->ki", np.abs(B), np.abs(u)) + np.abs(c)
    terms = x.shape[1] + u.shape[1] + 1
    const = np.maximum(np.abs(f_iv.hi - lin), np.abs(lin - f_iv.lo)) + 2 * terms * _EPS * mags
    dA = np.maximum(np.abs(A_iv.hi - A), np.abs(A - A_iv.lo))
    dB = np.maximum(np.abs(B_iv.hi - B), np.abs(B - B_iv.lo))
    return np.nextafter(const, np.inf), dA, dB
