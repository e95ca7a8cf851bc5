"""Checked conversion of user arrays: every public constructor goes through here, so a NaN or a
wrong shape is reported with the array's name instead of surfacing later as a wrong set."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import NonFiniteError, ShapeError


def finite_array(
    value: object,
    name: str,
    shape: Sequence[int | None] | None = None,
    *,
    allow_inf: bool = False,
) -> np.ndarray:
    """Return ``value`` as a read-only float64 array, checking finiteness and shape.

    ``shape`` may contain ``None`` for a free dimension. Raises ``ShapeError`` or
    ``NonFiniteError`` naming ``name``.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: cannot be read as an array of numbers ({exc})") from exc
    if shape is not None:
        if arr.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(arr.shape, shape)
        ):
            want_txt = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
            raise ShapeError(f"{name}: expected shape {want_txt}, got {arr.shape}")
    if np.isnan(arr).any():
        raise NonFiniteError(f"{name}: contains NaN")
    if not allow_inf and np.isinf(arr).any():
        raise NonFiniteError(f"{name}: contains an infinity")
    arr.setflags(write=False)
    return arr
