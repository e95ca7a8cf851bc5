"""The discrete-time system x_{k+1} in f(x_k, u_k) + W of eq. (1), given symbolically.

``System`` compiles, from sympy expressions for f:
- f itself, A(x, u) = D_x f and B(x, u) = D_u f (eq. 7), batched over points;
- the Hessians Hess[F_i] of F(z) = f(x, u), z = (x, u), as rigorous interval enclosures over
  boxes T_x x T_u, batched over many boxes at once (the bound H_bar_i of Lemma 5);
- the affine-in-control split f = f0(x) + f1(x) u when it exists (the relaxation under eq. 15).
"""

from __future__ import annotations

import keyword
from functools import cached_property
from typing import Mapping, Sequence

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


class System:
    """f : R^n x R^m -> R^n with additive disturbance (eq. 1), compiled from sympy.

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
        f_mat = sp.Matrix(self.f_exprs)
        self.jac_x = f_mat.jacobian(self.states)
        self.jac_u = f_mat.jacobian(self.inputs)
        self._f = compile_numpy(self.f_exprs, z)
        self._jac = compile_numpy(list(self.jac_x) + list(self.jac_u), z)
        self._f_scalar = compile_scalar(self.f_exprs, z)
        self._jac_scalar = compile_scalar(list(self.jac_x) + list(self.jac_u), z)

        # Hessians of F_i in z = (x, u): keep the structurally non-zero upper-triangular entries.
        self.hessian_entries: list[tuple[int, int, int]] = []
        hess_exprs: list[sp.Expr] = []
        for i, e in enumerate(self.f_exprs):
            h = sp.hessian(e, z)
            for p in range(len(z)):
                for q in range(p, len(z)):
                    entry = sp.simplify(h[p, q])
                    if entry != 0:
                        self.hessian_entries.append((i, p, q))
                        hess_exprs.append(entry)
        self.hessian_exprs = tuple(hess_exprs)
        try:
            self._hess_interval = compile_interval(hess_exprs, z) if hess_exprs else None
        except ModelError as exc:
            raise ModelError(f"{name}: the Hessian of f (Lemma 5): {exc}") from None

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
        """(A, B) = (D_x f, D_u f) at (x, u) (eq. 7), batched: (..., n, n), (..., n, m)."""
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
        """True if D_u f does not depend on u, i.e. f(x, u) = f0(x) + f1(x) u."""
        return all(not (e.free_symbols & set(self.inputs)) for e in self.jac_u)

    @cached_property
    def _affine_parts(self):
        if not self.is_affine_in_control:
            raise NotAffineInControlError(
                f"{self.name} is not affine in control: D_u f depends on {self.inputs}"
            )
        zero_u = {u: 0 for u in self.inputs}
        f0 = [sp.simplify(e.subs(zero_u)) for e in self.f_exprs]
        f1 = list(self.jac_u)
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
        for (i, p, q), e in zip(self.hessian_entries, self.hessian_exprs):
            idx.update((p, q))
            idx.update(z.index(s) for s in e.free_symbols)
        return tuple(sorted(idx))

    def __repr__(self) -> str:
        return f"System({self.name!r}, n={self.n}, m={self.m})"
