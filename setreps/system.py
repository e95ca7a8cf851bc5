"""The discrete-time system x_{k+1} in f(x_k, u_k) + W of eq. (1), given symbolically.

``System`` compiles, from sympy expressions for f:
- f itself, A(x, u) = D_x f and B(x, u) = D_u f (eq. (7)), batched over points;
- the Hessians Hess[F_i] of F(z) = f(x, u), z = (x, u), as rigorous interval enclosures over
  boxes T_x x T_u, batched over many boxes at once (the bound H_bar_i of Lemma 5); an entry is
  left out only when it is proved identically zero (``_hessian_code``), so no simplification
  of the whole Hessian is needed;
- the affine-in-control split f = f0(x) + f1(x) u when it exists (the relaxation under eq. (15)).
"""

from __future__ import annotations

import keyword
from functools import cached_property
from typing import Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from . import interval as iv
from .arrays import finite_array
from .codegen import compile_interval, compile_numpy, compile_scalar
from .errors import BoxError, ModelError, NotAffineInControlError, ShapeError
from .expressions import parse_expression


def _check_names(names: Sequence[str], kind: str) -> None:
    for name in names:
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ModelError(f"{kind} name {name!r} is not a valid identifier")
        if name.startswith("_"):
            raise ModelError(f"{kind} name {name!r} must not start with an underscore")


#: Compiled interval code of expressions (``codegen.compile_interval``).
IntervalFn = Callable[[Sequence[iv.Interval]], list[iv.Interval]]

#: Points (per coordinate of z) at which the Hessian entries are probed: the first half in
#: [0.1, 1.5] (inside the domains of sqrt and log), the rest in [-1.5, 1.5].
ZERO_PROBES = 6
#: Largest ``sympy.count_ops`` of an entry on which the symbolic zero test is tried; a larger
#: entry that vanishes at every probe point is kept (a looser but still rigorous bound).
ZERO_TEST_MAX_OPS = 400


def _expand_denominators(e: sp.Expr) -> sp.Expr:
    """``e`` with the sums under negative powers multiplied out where that shrinks them.

    A denominator such as the determinant of a mass matrix, m11*m22 - m12**2, has terms that
    cancel; multiplied out it is a short sum whose interval evaluation stays away from 0,
    while the unexpanded form repeats each variable and its enclosure can contain 0."""

    def shrink(a: sp.Pow) -> sp.Expr:
        base = sp.expand(a.base)
        return sp.Pow(base, a.exp) if sp.count_ops(base) < sp.count_ops(a.base) else a

    return e.replace(lambda a: a.is_Pow and a.exp.is_negative and a.base.is_Add, shrink)


def _hessian_candidates(jac: sp.Matrix, z: Sequence[sp.Symbol]
                        ) -> tuple[list[tuple[int, int, int]], list[sp.Expr]]:
    """The upper-triangular Hessian entries of F_i(z) = f_i(x, u) that sympy does not reduce
    to 0 by itself, from the Jacobian ``jac`` = D_z f, each in a form for interval evaluation
    (Lemma 5): common factors pulled out of sums (``sympy.factor_terms``), which never widens
    an enclosure beyond rounding, since interval arithmetic is subdistributive:
    A (B + C) is contained in A B + A C.
    """
    keys: list[tuple[int, int, int]] = []
    exprs: list[sp.Expr] = []
    for i in range(jac.rows):
        for p in range(len(z)):
            grad_p = jac[i, p]
            depends = grad_p.free_symbols
            for q in range(p, len(z)):
                if z[q] not in depends:
                    continue
                entry = grad_p.diff(z[q])
                if entry != 0:
                    keys.append((i, p, q))
                    exprs.append(sp.factor_terms(entry))
    return keys, exprs


def _nonzero_somewhere(hess: IntervalFn, d: int, count: int) -> np.ndarray:
    """For each entry of the compiled interval Hessian ``hess``: is it proved non-zero?

    Each probe point is a degenerate box; an enclosure of the value there that excludes 0
    proves the entry is not identically zero. A probe where an entry is undefined (sqrt or log
    off their domain, a pole) proves nothing.
    """
    rng = np.random.default_rng(0)
    points = rng.uniform(-1.5, 1.5, (ZERO_PROBES, d))
    half = ZERO_PROBES // 2
    points[:half] = rng.uniform(0.1, 1.5, (half, d))
    proved = np.zeros(count, dtype=bool)
    for point in points:
        try:
            with np.errstate(all="ignore"):
                encs = hess([iv.Interval(np.array([v])) for v in point])
        except ValueError:
            continue
        proved |= np.array([bool(e.lo[0] > 0 or e.hi[0] < 0) for e in encs])
    return proved


def _identically_zero(e: sp.Expr) -> bool:
    """A cheap symbolic proof that ``e`` is identically zero: ``cancel`` (rational functions),
    then trig and hyperbolic functions rewritten as exponentials, multiplied out and cancelled.
    False means not proved (only tried on entries of at most ``ZERO_TEST_MAX_OPS`` operations)."""
    if sp.count_ops(e) > ZERO_TEST_MAX_OPS:
        return False
    return sp.cancel(e) == 0 or sp.cancel(sp.expand(e.rewrite(sp.exp))) == 0


def _hessian_code(jac: sp.Matrix, z: Sequence[sp.Symbol], name: str
                  ) -> tuple[list[tuple[int, int, int]], list[sp.Expr], IntervalFn | None]:
    """The structurally non-zero upper-triangular Hessian entries of F_i in z = (x, u), their
    expressions and their interval code (the bound H_bar_i of Lemma 5).

    An entry that sympy does not reduce to 0 is kept if a probe proves it non-zero
    (``_nonzero_somewhere``) or if it is not proved identically zero (``_identically_zero``):
    only entries proved zero are dropped, so the bound stays rigorous.
    """
    keys, exprs = _hessian_candidates(jac, z)
    if not exprs:
        return [], [], None

    def compile_(entries: list[sp.Expr]) -> IntervalFn:
        try:
            return compile_interval(entries, z)
        except ModelError as exc:
            raise ModelError(f"{name}: the Hessian of f (Lemma 5): {exc}") from None

    hess = compile_(exprs)
    proved = _nonzero_somewhere(hess, len(z), len(exprs))
    keep = [k for k, e in enumerate(exprs) if proved[k] or not _identically_zero(e)]
    if len(keep) == len(exprs):
        return keys, exprs, hess
    keys = [keys[k] for k in keep]
    exprs = [exprs[k] for k in keep]
    return keys, exprs, compile_(exprs) if exprs else None


class System:
    """f : R^n x R^m -> R^n with additive disturbance (eq. (1)), compiled from sympy.

    Parameters
    ----------
    states, inputs:
        sympy symbols x_1..x_n and u_1..u_m.
    dynamics:
        n sympy expressions for f(x, u) in those symbols only (parameters already substituted).
    name:
        a label for messages and tables.
    """

    def __init__(
        self,
        states: Sequence[sp.Symbol],
        inputs: Sequence[sp.Symbol],
        dynamics: Sequence[sp.Expr],
        name: str = "system",
    ) -> None:
        self.name = name
        self.states = tuple(states)
        self.inputs = tuple(inputs)
        self.n = len(self.states)
        self.m = len(self.inputs)
        if self.n == 0 or self.m == 0:
            raise ModelError(f"{name}: needs at least one state and one input")
        _check_names([s.name for s in self.states + self.inputs], "state/input")
        if len({s.name for s in self.states + self.inputs}) != self.n + self.m:
            raise ModelError(f"{name}: state and input names must be distinct")
        if len(dynamics) != self.n:
            raise ModelError(f"{name}: {self.n} states but {len(dynamics)} dynamics expressions")
        self.f_exprs = tuple(sp.sympify(e) for e in dynamics)
        allowed = set(self.states + self.inputs)
        for i, e in enumerate(self.f_exprs):
            stray = e.free_symbols - allowed
            if stray:
                raise ModelError(
                    f"{name}: dynamics of {self.states[i]} uses unknown symbols "
                    f"{sorted(str(s) for s in stray)}"
                )
        z = self.states + self.inputs
        jac = sp.Matrix([_expand_denominators(e) for e in self.f_exprs]).jacobian(z)
        self.jac_x = jac[:, : self.n]
        self.jac_u = jac[:, self.n :]
        self._f = compile_numpy(self.f_exprs, z)
        self._jac = compile_numpy(list(self.jac_x) + list(self.jac_u), z)
        self._f_scalar = compile_scalar(self.f_exprs, z)
        self._jac_scalar = compile_scalar(list(self.jac_x) + list(self.jac_u), z)

        self.hessian_entries, hess_exprs, self._hess_interval = _hessian_code(jac, z, name)
        self.hessian_exprs = tuple(hess_exprs)

    # -- construction from strings (study files) ------------------------------------------------
    @classmethod
    def from_strings(
        cls,
        states: Sequence[str],
        inputs: Sequence[str],
        dynamics: Sequence[str],
        parameters: Mapping[str, float | str] | None = None,
        name: str = "system",
    ) -> "System":
        """Build from expression strings, parsed by the whitelist of ``setreps.expressions``.

        Parameter values may be numbers or expressions in earlier parameters (``"2*m*g"``).
        """
        _check_names(list(states) + list(inputs), "state/input")
        params = dict(parameters or {})
        _check_names(list(params), "parameter")
        syms = {s: sp.Symbol(s, real=True) for s in list(states) + list(inputs)}
        clash = set(params) & set(syms)
        if clash:
            raise ModelError(f"{name}: {sorted(clash)} declared both as parameter and state/input")
        values: dict[str, sp.Expr] = {}
        for key, raw in params.items():
            values[key] = parse_expression(raw, values, where=f"parameter {key}")
            if values[key].free_symbols:
                raise ModelError(f"parameter {key} is not a constant")
        names = {**values, **syms}
        exprs = [
            parse_expression(d, names, where=f"dynamics[{i}] ({states[i] if i < len(states) else '?'})")
            for i, d in enumerate(dynamics)
        ]
        return cls([syms[s] for s in states], [syms[u] for u in inputs], exprs, name=name)

    # -- evaluation -----------------------------------------------------------------------------
    def _split(self, x: np.ndarray, u: np.ndarray) -> list[np.ndarray]:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape[-1:] != (self.n,) or u.shape[-1:] != (self.m,):
            raise ShapeError(
                f"{self.name}: expected x (..., {self.n}) and u (..., {self.m}), got {x.shape} and {u.shape}"
            )
        return [x[..., i] for i in range(self.n)] + [u[..., j] for j in range(self.m)]

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """f(x, u), batched: x (..., n), u (..., m) -> (..., n)."""
        return self._f(*self._split(x, u))

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) = (D_x f, D_u f) at (x, u) (eq. (7)), batched: (..., n, n), (..., n, m)."""
        flat = self._jac(*self._split(x, u))
        n, m = self.n, self.m
        a = flat[..., : n * n].reshape(flat.shape[:-1] + (n, n))
        b = flat[..., n * n :].reshape(flat.shape[:-1] + (n, m))
        return a, b

    def f_point(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """f at one point through the ``math`` module (fast for the online controller)."""
        return np.array(self._f_scalar(*x, *u), dtype=float)

    # -- affine-in-control structure --------------------------------------------------------------
    @cached_property
    def is_affine_in_control(self) -> bool:
        """True if D_u f does not depend on u, i.e. f(x, u) = f0(x) + f1(x) u.

        D_u f is independent of u exactly when the u-u block of every Hessian Hess[F_i]
        vanishes identically, which the zero test of the Hessian entries has decided (an entry
        is dropped only when it is proved zero, so a doubtful case counts as not affine).
        """
        return all(p < self.n for _, p, _ in self.hessian_entries)

    @cached_property
    def _affine_parts(self):
        """f0(x) = f(x, 0) and f1(x) = D_u f(x, 0), compiled (the split under eq. (15))."""
        if not self.is_affine_in_control:
            raise NotAffineInControlError(
                f"{self.name} is not affine in control: D_u f depends on {self.inputs}"
            )
        zero_u = {u: 0 for u in self.inputs}
        f0 = [e.subs(zero_u) for e in self.f_exprs]
        f1 = [e.subs(zero_u) for e in self.jac_u]
        args = self.states
        return (compile_numpy(f0, args), compile_numpy(f1, args),
                compile_scalar(f0 + f1, args))

    def f0_f1(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f0(x), f1(x)) with f(x, u) = f0(x) + f1(x) u, batched: (..., n), (..., n, m)."""
        f0, f1, _ = self._affine_parts
        x = np.asarray(x, dtype=float)
        cols = [x[..., i] for i in range(self.n)]
        return f0(*cols), f1(*cols).reshape(x.shape[:-1] + (self.n, self.m))

    def f0_f1_point(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f0(x), f1(x)) at one point, through the ``math`` module."""
        vals = np.array(self._affine_parts[2](*np.asarray(x, float).tolist()), dtype=float)  # floats: fastest in math
        return vals[: self.n], vals[self.n :].reshape(self.n, self.m)

    # -- Lemma 5 -------------------------------------------------------------------------------
    def hessian_bounds(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """H_bar of Lemma 5 over boxes [lo, hi] in z = (x, u), batched.

        ``lo``, ``hi``: (K, n + m). Returns (K, n, n + m, n + m) with
        H_bar[k, i, p, q] >= sup over box k of |Hess[F_i]_{p, q}| (symmetric in p, q), from a
        rigorous interval evaluation of the symbolic Hessian entries.
        """
        d = self.n + self.m
        lo = finite_array(lo, "hessian_bounds.lo", (None, d))
        hi = finite_array(hi, "hessian_bounds.hi", (lo.shape[0], d))
        if (lo > hi).any():
            k, j = np.argwhere(lo > hi)[0]
            raise BoxError(f"hessian_bounds: box {k} is inverted in coordinate {j + 1} of z = (x, u)")
        out = np.zeros((lo.shape[0], self.n, d, d))
        if self._hess_interval is None:
            return out
        boxes = [iv.Interval(lo[:, j], hi[:, j]) for j in range(d)]
        try:
            encs = self._hess_interval(boxes)
        except ValueError as exc:  # sqrt / log of an interval wholly outside their domain
            raise ModelError(f"{self.name}: a Hessian entry of f is undefined on a candidate box "
                             f"({exc}); is the box outside the domain of f?") from None
        for (i, p, q), enc in zip(self.hessian_entries, encs):
            mag = enc.mag
            if not np.all(np.isfinite(mag)):
                raise ModelError(
                    f"{self.name}: the Hessian entry ({p}, {q}) of f_{i + 1} is unbounded on a "
                    "candidate box (a singularity of f inside the tube?)"
                )
            out[:, i, p, q] = mag
            out[:, i, q, p] = mag
        return out

    @cached_property
    def _value_interval(self):
        z = self.states + self.inputs
        return compile_interval(list(self.f_exprs) + list(self.jac_x) + list(self.jac_u), z)

    def value_enclosures(self, x: np.ndarray, u: np.ndarray) -> tuple[iv.Interval, iv.Interval, iv.Interval]:
        """Rigorous enclosures of f, D_x f and D_u f at points (batched: x (K, n), u (K, m)),
        by interval evaluation on the degenerate boxes {(x, u)}: (K, n), (K, n, n), (K, n, m).
        They bound the rounding of the float values used for eq. (7)."""
        x = np.atleast_2d(np.asarray(x, float))
        u = np.atleast_2d(np.asarray(u, float))
        cols = [iv.Interval(x[:, i]) for i in range(self.n)] + [iv.Interval(u[:, j]) for j in range(self.m)]
        encs = self._value_interval(cols)
        lo = np.stack([e.lo for e in encs], axis=-1)
        hi = np.stack([e.hi for e in encs], axis=-1)
        n, m, K = self.n, self.m, x.shape[0]

        def part(a: int, b: int, shape: tuple[int, ...]) -> iv.Interval:
            return iv.Interval(lo[:, a:b].reshape((K,) + shape), hi[:, a:b].reshape((K,) + shape))

        return part(0, n, (n,)), part(n, n + n * n, (n, n)), part(n + n * n, n + n * n + n * m, (n, m))

    @cached_property
    def hessian_variables(self) -> tuple[int, ...]:
        """Indices into z = (x, u) of the variables the Hessians depend on or couple: the ones
        worth shrinking in Algorithm 1 (delta_sc < 1)."""
        idx: set[int] = set()
        z = self.states + self.inputs
        for (_, p, q), e in zip(self.hessian_entries, self.hessian_exprs):
            idx.update((p, q))
            idx.update(z.index(s) for s in e.free_symbols)
        return tuple(sorted(idx))

    def __repr__(self) -> str:
        return f"System({self.name!r}, n={self.n}, m={self.m})"
