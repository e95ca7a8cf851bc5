"""The CZ backend's choices and its "auto" reduction budgets."""

from __future__ import annotations

SIZES = ("hull_product", "inscribed")
#: "auto" reduction budgets: max(AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM n) generators and
#: max(AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM n) constraints (on the Dubins study, n = 3,
#: 200 / 60 keep 0.93 of the unreduced Lambda_0's inscribed radius at 0.4 of its time).
AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM = 200, 25
AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM = 60, 8


def auto_budgets(n: int) -> tuple[int, int]:
    """The "auto" (max_generators, max_constraints) of a CZ in R^n: bounded complexity, so the
    memory and the per-step LPs stay bounded on any horizon."""
    return max(AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM * n), max(AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM * n)
GAMMAS = ("pinv", "lp")
