"""What the candidates of one step of Algorithm 1 share in the H-polytope backend: the
Kolmanovsky-Gilbert difference of Lambda_{k+1} and the largest size of a candidate so far
(``PolytopeStepDifference``), and the outer bound of a candidate's size by which Algorithm
1's rejection is decided without the Minkowski sum (``outer_size``)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from setreps.backend import CallableDifference
from setreps.boxes import Box

from .value import HPolytope


class PolytopeStepDifference(CallableDifference[HPolytope]):
    """``HPolytopeBackend.difference``'s StepDifference: the difference and its batched
    ``empty``, plus the state ``HPolytopeBackend.candidate`` keeps across the candidates of
    the step: ``best``, the largest size of a candidate set it returned from the full
    eq. (13) (-inf before the first)."""

    __slots__ = ("best",)

    def __init__(self, call: Callable[..., HPolytope | None], empty: Callable[[np.ndarray], np.ndarray]) -> None:
        super().__init__(call, empty)
        self.best = -np.inf


def outer_size(image: HPolytope, generators: np.ndarray, box: Box, x: np.ndarray) -> float:
    """An upper bound of the inscribed max-norm ball radius about x of
    R = (image + <0, G>) intersect box (eq. (13), image = A_k^{-1} Phi + t).

    Every row H_i y <= h_i of the image holds on the sum with the offset raised by the
    support of the zonotope, h_i + ||H_i G||_1, so R lies in O = {H y <= h + |H G| 1} and the
    box; x + rho [-1, 1]^n inside O and the box needs rho <= (h_i + ||H_i G||_1 - H_i x) / ||H_i||_1
    for each row and rho <= the distance from x to each face of the box. The bound is the
    smallest of these (the exact radius when it is attained on a shifted row or the box)."""
    H = image.H
    rows = (image.h + np.abs(H @ generators).sum(axis=1) - H @ x) / np.abs(H).sum(axis=1)
    return float(min(rows.min(), (box.hi - x).min(), (x - box.lo).min()))
