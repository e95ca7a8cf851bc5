"""Box backend: the smallest complete example of the backend contract.

Lambda_k is a hyper-rectangle x~_k + [[-r, r]]. One step of eq. (13):

- difference by [[-w_bar, w_bar]]: exact (radius r - w_bar; empty where some w_bar_i > r_i, which
  the batched ``empty`` of the ``StepDifference`` tests for many candidates at once);
- A_k^{-1}(.): exact, but the image of a box is a parallelotope, so ``affine_map`` returns an
  ``AffineBox`` (M, t, box) that stands for {M x + t : x in box};
- Minkowski sum of that parallelotope and the input zonotope: INNER, the box
  c + [[-rho, rho]] with rho = t a, a the interval-hull radius of the sum and
  t = 1 / max_j (|Z^+| a)_j, Z = [M diag(r), G_u]: then diag(rho) = Z (Z^+ diag(rho)) with
  ||Z^+ diag(rho)||_inf <= 1, the containment certificate of Lemma 6's proof;
- intersection with a co-centred box: INNER, the largest box about x~_k inside both (the
  elementwise minimum of the radii, less the centre offset left by rounding: exact when the
  centres agree);
- no reduction (a box has fixed complexity).

It is also what a plugin author copies: see ``docs/plugins.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from setreps.backend import CallableDifference, LinearEncoding, SetBackend, StepDifference, Tag
from setreps.boxes import Box
from setreps.errors import ContractError, ShapeError
from setreps.tolerances import CENTER_TOL



@dataclass(frozen=True, eq=False)
class AffineBox:
    """{M x + t : x in box}: the exact image of a box under an invertible affine map."""

    M: np.ndarray
    t: np.ndarray
    box: Box

    @property
    def center(self) -> np.ndarray:
        return self.M @ self.box.center + self.t

    @property
    def generators(self) -> np.ndarray:
        return self.M * self.box.radius


def _as_zonotope(s: Box | AffineBox) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(s, Box):
        return s.center, np.diag(s.radius)
    return s.center, s.generators


class BoxBackend(SetBackend[Box]):
    """Hyper-rectangles (see the module docstring for each operator's guarantee)."""

    name = "box"
    description = "axis-aligned boxes: exact difference and intersection, inner box of box + zonotope"
    exact_inscribed = True
    tags = {
        "from_box": Tag.EXACT,
        "difference": Tag.EXACT,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.INNER,
        "intersect_box": Tag.INNER,  # exact when the centres agree exactly
        "reduce": Tag.EXACT,
    }
    options = {}

    def from_box(self, box: Box) -> Box:
        return box

    def difference(self, minuend: Box) -> StepDifference[Box]:
        c, r = minuend.center, minuend.radius

        def exact(w_bar: np.ndarray, final: bool = False) -> Box | None:
            rr = r - w_bar
            return None if (rr < 0).any() else Box(c - rr, c + rr)

        # numpy's stubs type any(axis=1) as a scalar or an array; it is an array here
        return CallableDifference(exact, empty=lambda w_bars: (np.asarray(w_bars) > r).any(axis=1))  # type: ignore[arg-type,return-value]

    def affine_map(self, s: Box | AffineBox, M: np.ndarray, t: np.ndarray) -> AffineBox:
        if isinstance(s, AffineBox):
            return AffineBox(M @ s.M, M @ s.t + t, s.box)
        return AffineBox(np.asarray(M, float), np.asarray(t, float), s)

    def minkowski_sum(self, s: Box | AffineBox, center: np.ndarray, generators: np.ndarray) -> Box:
        c, G = _as_zonotope(s)
        Z = np.hstack([G, generators])
        hull = np.abs(Z).sum(axis=1)
        rho = hull / float((np.abs(np.linalg.pinv(Z)) @ hull).max())
        return Box(c + center - rho, c + center + rho)

    def intersect_box(self, s: Box, box: Box, *, final: bool = False) -> Box | None:
        offset = np.abs(s.center - box.center)
        if offset.max() > CENTER_TOL * (1.0 + np.abs(s.center).max()):
            raise ContractError(f"box intersection expects co-centred boxes; centres differ by {offset.max():.3g}")
        # about box.center (x~_k): the box's own radius, and s's radius less the offset (inner),
        # so the rounding offset of one step never compounds along the chain
        r = np.minimum(s.radius - offset, box.radius)
        c = box.center
        return None if (r < 0).any() else Box(c - r, c + r)

    def reduce(self, s: Box) -> Box:
        return s

    def size(self, s: Box) -> float:
        return float(s.radius.min())

    def contains(self, s: Box | AffineBox, x: np.ndarray, tol: float = 1e-9) -> bool:
        if isinstance(s, AffineBox):
            x = np.linalg.solve(s.M, np.asarray(x, float) - s.t)
            s = s.box
        # on the gauge: x in the box scaled by 1 + tol about its centre
        return bool(np.all(np.abs(np.asarray(x, float) - s.center) <= (1.0 + tol) * s.radius))

    def interval_hull(self, s: Box | AffineBox) -> Box:
        c, G = _as_zonotope(s)
        r = np.abs(G).sum(axis=1)
        return Box(c - r, c + r)

    def inscribed_radius(self, s: Box, x: np.ndarray) -> float:
        return float(max(0.0, np.min(s.radius - np.abs(np.asarray(x, float) - s.center))))

    def complexity(self, s: Box) -> dict[str, int]:
        return {"parameters": 2 * s.dim}

    def project(self, s: Box | AffineBox, dims: tuple[int, int]) -> np.ndarray:
        from setreps.geometry import zonotope_polygon

        c, G = _as_zonotope(s)
        idx = list(dims)
        return zonotope_polygon(c[idx], G[idx])

    def sample(self, s: Box | AffineBox, rng: np.random.Generator, count: int) -> np.ndarray:
        box = s.box if isinstance(s, AffineBox) else s
        k = count // 2
        pts = np.vstack([box.center + box.radius * rng.choice((-1.0, 1.0), size=(k, box.dim)),
                         box.sample(rng, count - k)])
        return pts if isinstance(s, Box) else pts @ s.M.T + s.t

    def volume(self, s: Box) -> float:
        return float(np.prod(2.0 * s.radius))

    def center(self, s: Box) -> np.ndarray:
        return s.center

    def support(self, s: Box | AffineBox, direction: np.ndarray) -> float:
        c, G = _as_zonotope(s)
        d = np.asarray(direction, float)
        return float(d @ c + np.abs(G.T @ d).sum())

    def to_arrays(self, s: Box) -> dict[str, np.ndarray]:
        return {"lo": s.lo, "hi": s.hi}

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> Box:
        try:
            return Box(arrays["lo"], arrays["hi"])
        except KeyError as exc:
            raise ShapeError(f"box arrays need 'lo' and 'hi', missing {exc}") from None

    def linear_encoding(self, s: Box) -> LinearEncoding:
        n = s.dim
        eye = np.eye(n)
        return LinearEncoding(Ex=np.zeros((0, n)), El=np.zeros((0, 0)), e=np.zeros(0),
                              Px=np.vstack([eye, -eye]), Pl=np.zeros((2 * n, 0)),
                              p0=np.r_[s.center, -s.center], p1=np.r_[s.radius, s.radius])
