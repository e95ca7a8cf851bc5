"""``ConstrainedZonotopeBackend``: the operators of eq. (13) on constrained zonotopes (the
package docstring lists each operator's tag), its ``size`` and the controller hook."""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from setreps.arrays import finite_array
from setreps.backend import LinearEncoding, SetBackend, StepDifference, StepSolver, Tag
from setreps.boxes import Box
from setreps.errors import ContractError, ShapeError
from setreps.lp.model import DENSE_MAX_ROWS
from setreps.tolerances import CENTER_TOL

from .controller import CZStepSolver
from .difference import FACTOR_BASIS, VinodDifference, _own_hull
from .gamma import optimized_gamma
from .options import OPTIONS, auto_budgets, parse_methods
from .projection import project, sample
from .value import ConstrainedZonotope

#: ``intersect_box`` recentres its result at the box's centre once the offset exceeds this
#: (relative to 1 + |c|): below it, the recentring least squares is not worth its cost.
RECENTER_AT = 1e-12


def _checked(value: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float array (no copy if it is one) that has ``shape`` and is finite;
    otherwise ``finite_array`` raises its error."""
    arr = np.asarray(value, float)
    if arr.ndim == len(shape) and all(w is None or g == w for g, w in zip(arr.shape, shape)) \
            and np.isfinite(arr).all():
        return arr
    return finite_array(value, name, shape)


class ConstrainedZonotopeBackend(SetBackend[ConstrainedZonotope]):
    """Constrained zonotopes: closed-form inner difference, exact intersection, inner reduction.

    Options (declared, with what each accepts, in ``options.OPTIONS``):
    - ``size``: "hull_product" ([P] Section V-A) or "inscribed" (1/||[G; A]^+ [I; 0]||_inf).
    - ``size_offsets``: per-coordinate offsets added to the hull widths ("hull_product"),
      e.g. [0, 0, 3] for Dubins; None = zeros.
    - ``max_generators``, ``max_constraints``: reduction budgets: a number, "auto" (the
      default: ``auto_budgets`` of the dimension) or "none" (no reduction: the paper's variant,
      whose complexity grows every step without bound; None means the same).
    - ``reduction``: the inner methods, applied in order, e.g. "eliminate+merge" (see
      ``options.METHODS``).
    - ``remove_redundant``: exact redundancy removal in ``reduce`` (does not change the set).
    - ``headroom``: when the constraints exceed their budget they are cut to
      (1 - headroom) * max_constraints (the elimination LPs are then paid every few steps).
    - ``gamma``: "pinv" (the closed form [G; A]^+ [I; 0]) or "lp" (``optimized_gamma``: two LPs
      per step with 2 p n variables; for reduced sets).
    - ``recondition``: "select" (the default: each step that reduces keeps whichever of the
      two reductions below certifies the larger inscribed ball, ``reduce``), "none" (the sets
      as the operators leave them) or "project" (every reduced set's generators are replaced
      by G (I - A^+ A), the same set: ``conditioning.reconditioned``, so that a recursion
      through expansive A_k^{-1} does not grow them beyond the set).
    """

    name = "constrained_zonotope"
    description = ("constrained zonotopes <c, G, A, b>: closed-form inner difference (Yang et al. 2022), "
                   "exact box intersection, inner reduction")
    tags = {
        "from_box": Tag.EXACT,
        "difference": Tag.INNER,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.EXACT,
        # exact generalized intersection with the box shrunk by the centre offset (Lemma 2)
        "intersect_box": Tag.INNER,
        "reduce": Tag.INNER,
        # the composition's set, by LP models shared between the candidates of a step
        "candidate": Tag.EXACT,
    }
    options = OPTIONS

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.methods = parse_methods(self.params["reduction"])

    # -- recursion operators -------------------------------------------------------------------
    def from_box(self, box: Box) -> ConstrainedZonotope:
        return ConstrainedZonotope(box.center, np.diag(box.radius))

    def difference(self, minuend: ConstrainedZonotope) -> "VinodDifference":
        """S minus [[-w_bar, w_bar]] by ``VinodDifference`` (Gamma0 computed once here)."""
        gamma0 = minuend.lifted_pinv_rows()
        if gamma0 is not None and self.params["gamma"] == "lp":
            gamma0 = optimized_gamma(minuend, gamma0)
        return VinodDifference(minuend, gamma0)

    def affine_map(self, s: ConstrainedZonotope, M: np.ndarray, t: np.ndarray) -> ConstrainedZonotope:
        return s.affine_map(M, t)

    def minkowski_sum(self, s: ConstrainedZonotope, center: np.ndarray, generators: np.ndarray) -> ConstrainedZonotope:
        return s.minkowski_sum(center, generators)

    def intersect_box(self, s: ConstrainedZonotope, box: Box, *, final: bool = False) -> ConstrainedZonotope | None:
        """s intersected with the box, exactly, after shrinking the box to be centred at s.c
        (``_intersect``), with the hull LPs of a model built for s."""
        return self._intersect(s, box, _own_hull(s))

    def candidate(self, difference: StepDifference[ConstrainedZonotope], w_bar: np.ndarray, A_inv: np.ndarray,
                  t: np.ndarray, input_generators: np.ndarray, box: Box, *,
                  final: bool = False) -> tuple[ConstrainedZonotope, ConstrainedZonotope] | tuple[None, None]:
        """eq. (13) for one candidate, as the composition computes it (Phi = ``difference(w_bar)``,
        the exact affine map and sum, ``_intersect``), but with the hull LPs of the step's
        persistent models (``_StepContext``), which see only bound changes from one candidate
        to the next, and without the LPs that cannot change Algorithm 1's choice (below): the
        candidate set is {c' + A_k^{-1} G xi' + G_u0 v : A xi' = b, |xi'| <= d,
        |v| <= s_u}, with d the difference's column scaling and G_u = G_u0 diag(s_u) the input
        generators (G_u0 those of the step's first candidate). Where the step's models do not
        apply (another A_k^{-1}, input generators not a scaling of G_u0), a model built for the
        candidate set; for a difference not made by this backend, the default composition.

        Skipped LPs (size "hull_product"): the step's context keeps the largest size of the
        candidate sets returned so far, which is Algorithm 1's running maximum m when its
        candidates come in its order. Once the product of upper bounds of the candidate's hull
        widths (``_HullModels.radii``: the LP values found so far, a-priori bounds for the
        rest, each at least what its LP would return) is below m, its size, the product of
        the LP widths, would be below m too, and Algorithm 1 would reject it whatever the
        remaining LPs give. They are skipped: the set is still the exact candidate set (the
        faces not decided are all kept) and its size is that upper bound, below m, so
        Algorithm 1 rejects it as it would have (the rejected set is never used). Not for
        ``final``.

        Where the next step's hull models will be too big for the compiled path's cold start,
        the set keeps the statuses of its factors and rows in the basis that built it
        (``_HullModels.factor_basis``): Lambda_k's factors and rows extend Lambda_{k+1}'s, and
        HiGHS starts the next step's first LP from them (``_HullModels.seed``)."""
        if not isinstance(difference, VinodDifference) or difference.ctx is None:
            return super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)
        scaled = difference.scaled(w_bar)
        if scaled is None:
            return None, None
        phi, d = scaled
        n = phi.dim
        M = _checked(A_inv, "affine map matrix", (n, n))
        Gz = _checked(input_generators, "zonotope generators", (n, None))
        pre = phi._mapped_plus(M, _checked(t, "affine map offset", (n,)), Gz)
        ctx = difference.ctx
        solved: list = []  # (the shared models, r, reach) of the hull LPs, if they were used

        def hull(r: np.ndarray, need_hull: bool) -> tuple | None:
            shared = ctx.hull_models(M, Gz)
            if shared is None:
                return _own_hull(pre)(r, need_hull)
            models, scale = shared
            skip = (self._offsets(r.size), ctx.best_size) if ctx.best_size > -np.inf and not final else None
            out = models.radii(np.concatenate([d, scale]), r, need_hull, skip)
            if out is not None:
                solved.append((models, r, out[2]))
            return out

        rset = self._intersect(pre, box, hull)
        if rset is None:
            return None, None
        if solved and rset.num_constraints + n > DENSE_MAX_ROWS and phi.num_constraints == ctx.base.num_constraints:
            # the next step's first hull LP goes to HiGHS: its start, from the basis found here
            models, r, reach = solved[-1]
            basis = models.factor_basis(d > 0, np.flatnonzero(reach >= r))
            if basis is not None:
                rset._cache[FACTOR_BASIS] = basis
        if self.params["size"] == "hull_product":
            ctx.best_size = max(ctx.best_size, self.size(rset))
        return rset, phi

    def _intersect(self, s: ConstrainedZonotope, box: Box,
                   hull: Callable[[np.ndarray, bool], tuple | None]) -> ConstrainedZonotope | None:
        """s intersected with the box, exactly, after shrinking the box to be centred at s.c.

        The offset o = |s.c - center(box)| left by A_k^{-1} (about 1e-16) is removed by Lemma 2:
        s.c + [[-(r - o), r - o]] is inside the box. ``hull(r, need_hull)`` gives the hull of
        the result by LPs (``_HullModels.radii``: n by symmetry) with every face present; the
        faces it stays away from are redundant and are left out of the representation (exact).
        The faces it reaches are added by eq. (13) of Scott et al. 2016 (one factor and one
        equality each, right-hand side 0). The LP hull is kept for ``size``. Without the
        hull_product size only the coordinates that the outer bound |G| 1 does not show inside
        the box get an LP. Once the offset exceeds RECENTER_AT the result is recentred at the
        box's centre x~_k (``ConstrainedZonotope.recentered``, inner), so that the offset,
        amplified by A_k^{-1} at every step, never compounds along the chain."""
        center = box.center
        offset = np.abs(s.c - center)
        worst, scale = float(offset.max()), 1.0 + float(np.abs(s.c).max())
        if worst > CENTER_TOL * scale:
            raise ContractError(f"intersect_box needs a box centred at the set's centre; they differ by "
                                f"{worst:.3g}")
        r = box.radius - offset
        if (r <= 0).any():
            return None
        need_hull = self.params["size"] == "hull_product"
        bounds = hull(r, need_hull)
        if bounds is None:
            return None
        lo, hi, reach = bounds
        rows = np.flatnonzero(reach >= r)
        out = s.intersect_coordinates(rows, r[rows])
        if need_hull:
            out._cache["hull_estimate"] = (np.minimum(lo, 0.0), np.maximum(hi, 0.0))
        if worst > RECENTER_AT * scale:
            return out.recentered(center)
        return out

    def reduce(self, s: ConstrainedZonotope) -> ConstrainedZonotope:
        """OrderReduction of Theorem 8 (``cz_reduction.reduce_cz``, inner), then by the option
        ``recondition``: "project" reconditions the result (``conditioning.reconditioned``: the
        same set, or a subset within its rounding); "select", when a budget is exceeded,
        also reduces the reconditioned ``s`` and keeps, of the two reduced sets, the one with
        the larger certified inscribed ball about its centre (``ConstrainedZonotope.
        inscribed_radius``: the ball that the next step's difference can keep). Every result is
        a subset of ``s``."""
        from .conditioning import reconditioned

        out = self._reduced(s)
        mode = self.params["recondition"]
        if mode == "project":
            return reconditioned(out)
        if mode == "select" and self._due(s):
            rs = reconditioned(s)
            # s as it is (nothing to recondition): its reduction is ``out`` already
            other = reconditioned(out if rs is s else self._reduced(rs))
            if other.inscribed_radius() > out.inscribed_radius():
                return other
        return out

    def _due(self, s: ConstrainedZonotope) -> bool:
        """``s`` has more generators or constraints than the budgets allow (``budgets``), so an
        inner method of ``reduce_cz`` acts on it unless redundancy removal alone suffices."""
        max_generators, max_constraints = self.budgets(s.dim)
        return (max_generators is not None and s.num_generators > max_generators) or \
            (max_constraints is not None and s.num_constraints > max_constraints)

    def _reduced(self, s: ConstrainedZonotope) -> ConstrainedZonotope:
        """``reduce_cz`` with this backend's methods, budgets and options."""
        from ..cz_reduction import reduce_cz

        max_generators, max_constraints = self.budgets(s.dim)
        return reduce_cz(s, self.methods, max_generators, max_constraints,
                         remove_redundant=bool(self.params["remove_redundant"]),
                         headroom=float(self.params["headroom"]))

    def conditioning_note(self, s: ConstrainedZonotope, hull_radius: np.ndarray) -> str | None:
        """Set when G exceeds the set by more than NOTE_EXCESS (docs/operators.md#cz-conditioning)."""
        from .conditioning import NOTE_EXCESS, generator_excess

        excess = generator_excess(s, hull_radius)
        if excess <= NOTE_EXCESS:
            return None
        which = ('recondition = "none" lets them grow; "select" or "project" keeps them of the set\'s size'
                 if self.params["recondition"] == "none" else "the recondition option did not keep them down")
        return (f"the CZ's generators are {excess:.2g} times its interval hull (its constraints cancel "
                f"the rest), so its LPs have lost about {np.log10(excess):.0f} digits; {which}")

    def budgets(self, n: int) -> tuple[int | None, int | None]:
        """(max_generators, max_constraints) for sets in R^n: the options resolved ("auto":
        ``auto_budgets``; "none" or None: no reduction)."""
        auto = auto_budgets(n)
        out = []
        for key, default in zip(("max_generators", "max_constraints"), auto):
            v = self.params[key]
            out.append(default if v == "auto" else None if v in (None, "none") else int(v))
        return out[0], out[1]

    def size(self, s: ConstrainedZonotope) -> float:
        """size~ of Algorithm 1: the inscribed radius, or the product of the hull widths (plus
        ``size_offsets``). The widths are the set's own interval hull about c: the LP values
        that ``_intersect`` kept with the set (``hull_estimate``, a cache of the value like
        ``hull``; for a candidate that ``candidate`` found Algorithm 1 would reject, upper
        bounds of them), else the certified ``interval_hull``."""
        if self.params["size"] == "inscribed":
            return s.inscribed_radius()
        est = s._cache.get("hull_estimate")
        if est is None:
            hull = s.interval_hull()
            lo, hi = hull.lo - s.c, hull.hi - s.c
        else:
            lo, hi = est
        return self._product(hi - lo)

    def _product(self, widths: np.ndarray) -> float:
        """The "hull_product" size of a set with these hull widths: prod(widths + size_offsets)."""
        off = self.params["size_offsets"]
        if off is not None:
            widths = widths + self._offsets(widths.size)
        return float(np.prod(widths))

    def _offsets(self, n: int) -> np.ndarray:
        """``size_offsets`` for sets in R^n as an array (zeros if None)."""
        off = self.params["size_offsets"]
        if off is None:
            return np.zeros(n)
        off = np.asarray(off, float)
        if off.shape != (n,):
            raise ShapeError(f"size_offsets has {off.size} entries for a set in R^{n}")
        return off

    # -- geometry ------------------------------------------------------------------------------
    def contains(self, s: ConstrainedZonotope, x: np.ndarray, tol: float = 1e-9) -> bool:
        return s.contains(x, tol)

    def interval_hull(self, s: ConstrainedZonotope) -> Box:
        return s.interval_hull()

    def inscribed_radius(self, s: ConstrainedZonotope, x: np.ndarray) -> float:
        return s.inscribed_radius(x)

    def complexity(self, s: ConstrainedZonotope) -> dict[str, int]:
        return {"generators": s.num_generators, "constraints": s.num_constraints}

    def project(self, s: ConstrainedZonotope, dims: tuple[int, int]) -> np.ndarray:
        return project(s, dims)

    def sample(self, s: ConstrainedZonotope, rng: np.random.Generator, count: int) -> np.ndarray:
        return sample(s, rng, count)

    def center(self, s: ConstrainedZonotope) -> np.ndarray:
        return s.c

    def to_arrays(self, s: ConstrainedZonotope) -> dict[str, np.ndarray]:
        return {"c": s.c, "G": s.G, "A": s.A, "b": s.b}

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> ConstrainedZonotope:
        try:
            return ConstrainedZonotope(arrays["c"], arrays["G"], arrays["A"], arrays["b"])
        except KeyError as exc:
            raise ShapeError(f"constrained zonotope arrays need 'c', 'G', 'A' and 'b', missing {exc}") from None

    def linear_encoding(self, s: ConstrainedZonotope) -> LinearEncoding:
        return s.encoding()

    def step_solver(self, target: ConstrainedZonotope, input_box: Box, objective: str,
                    u_nominal: np.ndarray) -> StepSolver:
        """``CZStepSolver`` (factor bounds as column bounds) for "inf" and "tracking"; the generic
        LP of ``setreps.tracking_lp`` for "interior" (its objective is the gauge)."""
        if objective in ("inf", "tracking"):
            return CZStepSolver(target, input_box, objective, u_nominal, self.interval_hull(target))
        return super().step_solver(target, input_box, objective, u_nominal)
