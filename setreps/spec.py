"""The reach-avoid specification of Section III: Xo, Xu, Xt, Xi, U and W.

``ReachAvoidSpec`` checks Assumption 2 (W = [[-w, w]], boxes U and Xi) and Assumption 3
(Xi and Xt inside Xo \\ Xu) at construction; each violation is a ``SpecError`` naming the set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .boxes import Box
from .errors import ShapeError, SpecError


@dataclass(frozen=True, eq=False)
class ReachAvoidSpec:
    """Operating domain Xo, unsafe boxes Xu (a union), target Xt, initial set Xi, input box U
    and disturbance box W = [[-w, w]] (Assumption 2)."""

    operating: Box
    unsafe: tuple[Box, ...]
    target: Box
    initial: Box
    inputs: Box
    disturbance: Box

    def __init__(
        self,
        operating: Box,
        unsafe: Sequence[Box],
        target: Box,
        initial: Box,
        inputs: Box,
        disturbance: Box,
    ) -> None:
        n = operating.dim
        for label, box in [("target Xt", target), ("initial set Xi", initial),
                           ("disturbance W", disturbance)] + [
                               (f"unsafe box {i + 1}", b) for i, b in enumerate(unsafe)]:
            if box.dim != n:
                raise ShapeError(f"{label} has dimension {box.dim}, the operating domain {n}")
        if not np.allclose(disturbance.lo, -disturbance.hi, rtol=0, atol=1e-15):
            raise SpecError(f"Assumption 2: W must be centred at 0 (W = [[-w, w]]), got {disturbance}")
        if (operating.radius <= 0).any():
            raise SpecError(f"the operating domain Xo must be full-dimensional, got {operating}")
        if (target.radius <= 0).any():
            raise SpecError(f"the target Xt must be full-dimensional (eq. 2 needs its interior), got {target}")
        for label, box in (("Xi", initial), ("Xt", target)):
            if not operating.contains_box(box):
                raise SpecError(f"Assumption 3: {label} = {box} is not inside Xo = {operating}")
            for i, bad in enumerate(unsafe):
                if box.intersects(bad):
                    raise SpecError(f"Assumption 3: {label} = {box} meets unsafe box {i + 1} = {bad}")
        object.__setattr__(self, "operating", operating)
        object.__setattr__(self, "unsafe", tuple(unsafe))
        object.__setattr__(self, "target", target)
        object.__setattr__(self, "initial", initial)
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "disturbance", disturbance)

    @property
    def n(self) -> int:
        return self.operating.dim

    @property
    def m(self) -> int:
        return self.inputs.dim

    @property
    def w(self) -> np.ndarray:
        """Disturbance radius w of W = [[-w, w]]."""
        return self.disturbance.hi

    def is_safe(self, x: np.ndarray) -> np.ndarray | bool:
        """x in Xo \\ Xu (batched over points)."""
        ok = np.asarray(self.operating.contains(x))
        for box in self.unsafe:
            ok = ok & ~np.asarray(box.contains(x))
        return bool(ok) if ok.ndim == 0 else ok

    def with_disturbance(self, w: np.ndarray) -> "ReachAvoidSpec":
        """The same specification with W = [[-w, w]]."""
        w = np.asarray(w, dtype=float)
        return ReachAvoidSpec(self.operating, self.unsafe, self.target, self.initial,
                              self.inputs, Box(-w, w, name="W"))
