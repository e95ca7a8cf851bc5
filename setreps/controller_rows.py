"""The rows every controller LP of eq. (15) shares: the target in its own coordinates, and
the max-norm objective.

Both controller LPs (``setreps.tracking_lp`` for a polyhedral target, ``CZStepSolver`` of
``setreps_backends.constrained_zonotope`` for a CZ) are written in the target's coordinates
x = c + diag(d) z (``TargetFrame``: c its centre, d its interval-hull radius). The sets of a
long horizon can be 1e-6 thin in some coordinate; in these coordinates HiGHS's absolute
feasibility tolerance (1e-7) is relative to the set's size, not to 1. Every constraint row is
then divided by its max-norm (``normalize_rows``), and the next state's rows are written in the
same coordinates (``setreps.next_state_lp``).

The objectives "inf" (min ||u||_inf, the paper's) and "tracking" (min ||u - u~_k||_inf) are
min t over the 2m rows -t <= u_i - ref_i <= t (``inf_norm_rows``, ref from
``reference_input``); the ellipsoid controller (``setreps_backends.ellipsoid_ops``), an SOCP
without an LP, minimises the same ||u - ref||_inf with the same reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .tolerances import MIN_SCALE


class ScaledRows(NamedTuple):
    """Rows ``matrix`` v (- ``extra`` s) against ``rhs``, each divided by its max-norm
    ``width`` (the row's largest |entry| over ``matrix`` and ``extra``; 1 for a zero row)."""

    matrix: np.ndarray
    rhs: np.ndarray
    extra: np.ndarray | None
    width: np.ndarray


def normalize_rows(M: np.ndarray, rhs: np.ndarray, extra: np.ndarray | None = None) -> ScaledRows:
    """Divide each row of [M | extra] and its right-hand side by the row's max-norm."""
    width = np.abs(M).max(axis=1) if M.size else np.zeros(len(rhs))
    if extra is not None:
        width = np.maximum(width, np.abs(extra))
    width = np.where(width > 0, width, 1.0)
    return ScaledRows(M / width[:, None], rhs / width, None if extra is None else extra / width, width)


@dataclass(frozen=True, eq=False)
class TargetFrame:
    """The target's coordinates x = c + diag(d) z: ``c`` its centre, ``d`` its interval-hull
    radius floored at MIN_SCALE times the largest (``of``), so every d_i > 0."""

    c: np.ndarray
    d: np.ndarray

    @classmethod
    def of(cls, center: np.ndarray, radius: np.ndarray) -> "TargetFrame":
        """The frame of a target with centre ``center`` and interval-hull radius ``radius``."""
        radius = np.asarray(radius, float)
        d = np.maximum(radius, MIN_SCALE * max(float(np.max(radius)), MIN_SCALE))
        # own writable C-contiguous copies: the compiled dynamics rows take them as they are
        return cls(np.array(center, dtype=float), np.array(d, dtype=float))

    def generators(self, G: np.ndarray) -> np.ndarray:
        """diag(d)^{-1} G: the map lam -> G lam into x, in z (a CZ target's n rows)."""
        return G / self.d[:, None]

    def rows(self, Rx: np.ndarray, Rl: np.ndarray, rhs: np.ndarray, extra: np.ndarray | None = None) -> ScaledRows:
        """The rows Rx x + Rl lam (- extra s) against rhs, in the variables (z, lam):
        [Rx diag(d), Rl] (z, lam) against rhs - Rx c, normalized (``normalize_rows``)."""
        return normalize_rows(np.hstack([Rx * self.d, Rl]), rhs - Rx @ self.c, extra)


def reference_input(objective: str, u_nominal: np.ndarray, m: int) -> np.ndarray:
    """ref of the max-norm objective ||u - ref||_inf: u~_k for "tracking", 0 otherwise."""
    return np.asarray(u_nominal, float) if objective == "tracking" else np.zeros(m)


def inf_norm_rows(ref: np.ndarray, t: int, ncols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, lower, upper) of the 2m rows u_i - t <= ref_i, -u_i - t <= -ref_i (so that
    t >= ||u - ref||_inf) over ``ncols`` columns, u the first m = ref.size columns and t the
    column ``t``; min t is the objective."""
    m = ref.size
    A = np.zeros((2 * m, ncols))
    lower = np.full(2 * m, -np.inf)
    upper = np.empty(2 * m)
    for i in range(m):
        A[2 * i, i], A[2 * i, t], upper[2 * i] = 1.0, -1.0, ref[i]
        A[2 * i + 1, i], A[2 * i + 1, t], upper[2 * i + 1] = -1.0, -1.0, -ref[i]
    return A, lower, upper
