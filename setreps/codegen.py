"""Compile sympy expressions into fast NumPy functions and into interval enclosures.

The code is generated from sympy trees that setreps built itself (never from user text), with
common subexpressions shared (``sympy.cse``).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
import sympy as sp

from . import interval as iv
from .errors import ModelError

_INTERVAL_FUNCS = {
    sp.sin: "sin",
    sp.cos: "cos",
    sp.tan: "tan",
    sp.exp: "exp",
    sp.log: "log",
    sp.Abs: "abs",
    sp.atan: "atan",
    sp.tanh: "tanh",
    sp.sinh: "sinh",
    sp.cosh: "cosh",
}


def compile_numpy(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]) -> Callable[..., np.ndarray]:
    """Return ``fn(*arrays) -> ndarray`` of shape ``broadcast_shape + (len(exprs),)``.

    Constant entries are broadcast, so ``fn`` works for one point and for a batch alike.
    """
    raw = sp.lambdify(list(args), list(exprs), modules="numpy", cse=True)
    count = len(exprs)

    def fn(*values: np.ndarray) -> np.ndarray:
        shape = np.broadcast_shapes(*(np.shape(v) for v in values))
        out = np.empty(shape + (count,))
        for i, entry in enumerate(raw(*values)):
            out[..., i] = entry
        return out

    return fn


def compile_scalar(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]) -> Callable[..., list[float]]:
    """Return ``fn(*floats) -> list`` using the ``math`` module: the fastest path for one point
    (the online controller)."""
    return sp.lambdify(list(args), list(exprs), modules="math", cse=True)


class _IntervalPrinter:
    """Translate a sympy tree into Python source over ``setreps.interval`` objects."""

    def __init__(self, original: dict[sp.Symbol, sp.Symbol] | None = None) -> None:
        self.constants: list[iv.Interval] = []
        self.original = original or {}  # renamed symbol -> the caller's symbol, for messages

    def const(self, value: iv.Interval) -> str:
        self.constants.append(value)
        return f"_K[{len(self.constants) - 1}]"

    def __call__(self, e: sp.Expr) -> str:
        if isinstance(e, sp.Symbol):
            return e.name
        if isinstance(e, sp.Integer):
            return self.const(iv.Interval.const(int(e)))
        if isinstance(e, sp.Rational):
            return self.const(iv.Interval.rational(int(e.p), int(e.q)))
        if isinstance(e, sp.Float):
            return self.const(iv.Interval.const(float(e)))
        if e is sp.pi:
            return self.const(iv.PI)
        if e is sp.E:
            return self.const(iv.E)
        if isinstance(e, sp.Add):
            return "(" + " + ".join(self(a) for a in e.args) + ")"
        if isinstance(e, sp.Mul):
            return "(" + " * ".join(self(a) for a in e.args) + ")"
        if isinstance(e, sp.Pow):
            base, expo = e.args
            if expo.is_Integer:
                return f"_ipow({self(base)}, {int(expo)})"
            if expo == sp.Rational(1, 2):
                return f"_F['sqrt']({self(base)})"
            if expo == sp.Rational(-1, 2):
                return f"_ipow(_F['sqrt']({self(base)}), -1)"
            return f"_F['exp']({self(expo)} * _F['log']({self(base)}))"
        for func, name in _INTERVAL_FUNCS.items():
            if isinstance(e, func):
                return f"_F[{name!r}]({self(e.args[0])})"
        raise ModelError(
            f"cannot bound {str(e.xreplace(self.original))[:80]} by interval arithmetic: it is not an arithmetic "
            "expression in the whitelisted functions (is f twice continuously differentiable? "
            "Assumption 1)"
        )


def compile_interval(
    exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]
) -> Callable[[Sequence[iv.Interval]], list[iv.Interval]]:
    """Return ``fn(intervals) -> list of Interval`` enclosing each expression over the boxes.

    ``intervals`` holds one ``Interval`` per argument (arrays of a common shape: one entry per
    box). The enclosure is rigorous (see ``setreps.interval``).
    """
    safe = [sp.Symbol(f"_z{i}") for i in range(len(args))]
    printer = _IntervalPrinter(dict(zip(safe, args)))
    exprs = [sp.sympify(e).xreplace(dict(zip(args, safe))) for e in exprs]
    replacements, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("_t"))
    names = [a.name for a in safe]
    lines = [f"def _fn({', '.join(names)}):"]
    for sym, sub in replacements:
        lines.append(f"    {sym.name} = {printer(sub)}")
    lines.append("    return [" + ", ".join(printer(r) for r in reduced) + "]")
    namespace: dict[str, Any] = {"_K": printer.constants, "_F": iv.FUNCTIONS, "_ipow": iv.ipow}
    exec(compile("\n".join(lines), "<setreps interval code>", "exec"), namespace)  # noqa: S102
    raw = namespace["_fn"]

    def fn(intervals: Sequence[iv.Interval]) -> list[iv.Interval]:
        shape = np.broadcast_shapes(*(np.shape(x.lo) for x in intervals))
        out = []
        for r in raw(*intervals):
            r = r if isinstance(r, iv.Interval) else iv.Interval(r)
            # constant entries (_K[i], shape ()) get the shape of the batch too
            out.append(iv.Interval(np.broadcast_to(r.lo, shape), np.broadcast_to(r.hi, shape)))
        return out

    return fn
