"""The CZ backend's options (``OPTIONS``, the ``options`` table of
``ConstrainedZonotopeBackend``: each one's default and what it accepts), the reduction methods
and their parser, and the "auto" reduction budgets."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from setreps.errors import StudyFileError
from setreps.options import Option

from ..zonotope import REDUCTIONS

SIZES = ("hull_product", "inscribed")
GAMMAS = ("pinv", "lp")
#: "project": every reduced set is reconditioned (``conditioning.reconditioned``); "none": kept as
#: the operators leave it; "select": of the two, per step, the one that certifies the larger
#: inscribed ball (``ConstrainedZonotopeBackend.reduce``).
RECONDITIONS = ("none", "project", "select")
#: Inner methods: constraint elimination, and the zonotope reductions used on [G; A].
METHODS = ("eliminate", "eliminate_private", *REDUCTIONS)
#: "auto" reduction budgets: max(AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM n) generators and
#: max(AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM n) constraints (on the Dubins study, n = 3,
#: 200 / 60 keep 0.93 of the unreduced Lambda_0's inscribed radius at 0.4 of its time).
AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM = 200, 25
AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM = 60, 8


def auto_budgets(n: int) -> tuple[int, int]:
    """The "auto" (max_generators, max_constraints) of a CZ in R^n: bounded complexity, so the
    memory and the per-step LPs stay bounded on any horizon."""
    return max(AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM * n), max(AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM * n)


def parse_methods(spec: str | Sequence[str]) -> tuple[str, ...]:
    """"eliminate+merge" or ["eliminate", "merge"] -> ("eliminate", "merge")."""
    items = spec.split("+") if isinstance(spec, str) else list(spec)
    items = [str(m).strip() for m in items if str(m).strip()]
    bad = [m for m in items if m not in METHODS]
    if bad or not items:
        raise StudyFileError(f"constrained_zonotope reduction {spec!r}: expected methods from {METHODS} "
                             "joined by '+'")
    if sum(m in REDUCTIONS for m in items) > 1:
        raise StudyFileError(f"constrained_zonotope reduction {spec!r}: at most one generator merging method")
    return tuple(items)


def _parses(spec: Any) -> bool:
    """``spec`` is a reduction that ``parse_methods`` accepts."""
    try:
        parse_methods(spec)
    except (StudyFileError, AttributeError, TypeError):
        return False
    return True


def _offsets(value: Any) -> bool:
    """``value`` is a list of finite non-negative numbers."""
    try:
        off = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return off.ndim == 1 and bool(np.all(np.isfinite(off))) and not bool(np.any(off < 0))


#: A reduction budget: a non-negative integer, "auto" (``auto_budgets``) or "none" / None (no
#: reduction).
_BUDGET = Option("auto", choices=("auto", "none", None), number=int, low=0)

OPTIONS: dict[str, Option] = {
    "size": Option("hull_product", choices=SIZES),
    "size_offsets": Option(None, choices=(None,), accepts=_offsets,
                           accepts_text="a list of non-negative numbers (one per coordinate)"),
    "max_generators": _BUDGET,
    "max_constraints": _BUDGET,
    "reduction": Option("eliminate_private+sum", accepts=_parses,
                        accepts_text=f"methods from {list(METHODS)} joined by '+', at most one of "
                                     f"{sorted(REDUCTIONS)}"),
    "remove_redundant": Option(True, choices=(True, False)),
    "headroom": Option(0.25, number=float, low=0.0, high=1.0, high_open=True),
    "gamma": Option("pinv", choices=GAMMAS),
    "recondition": Option("select", choices=RECONDITIONS),
}
