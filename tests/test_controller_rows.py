"""The rows every controller LP of eq. (15) shares (setreps.controller_rows): the target's
coordinates, the normalized rows, and the ||u - ref||_inf objective rows, and that both
controller LPs (setreps.tracking_lp and the CZ backend's CZStepSolver) are built from them."""

from __future__ import annotations

import numpy as np
import pytest

from setreps.boxes import Box
from setreps.controller_rows import MIN_SCALE, TargetFrame, inf_norm_rows, normalize_rows, reference_input
from setreps.tracking_lp import LinearStepSolver
from setreps_backends.constrained_zonotope import ConstrainedZonotope, ConstrainedZonotopeBackend


def test_the_frame_floors_thin_radii_and_scales_rows_into_z():
    """d_i >= MIN_SCALE max(d); a row R_x x + R_l lam = e reads the same in z = (x - c) / d."""
    frame = TargetFrame.of(np.array([1.0, -2.0]), np.array([0.5, 0.0]))
    np.testing.assert_array_equal(frame.d, [0.5, 0.5 * MIN_SCALE])
    rng = np.random.default_rng(0)
    Rx, Rl, x, lam = rng.normal(size=(3, 2)), rng.normal(size=(3, 4)), rng.normal(size=2), rng.normal(size=4)
    rows = frame.rows(Rx, Rl, Rx @ x + Rl @ lam)
    z = (x - frame.c) / frame.d
    np.testing.assert_allclose(rows.matrix @ np.r_[z, lam], rows.rhs, atol=1e-12)
    np.testing.assert_allclose(np.abs(rows.matrix).max(axis=1), 1.0)  # unit max-norm rows
    np.testing.assert_allclose(rows.width * rows.rhs, Rx @ x + Rl @ lam - Rx @ frame.c, atol=1e-12)
    np.testing.assert_allclose(frame.generators(np.eye(2)), np.diag(1.0 / frame.d))


def test_normalize_rows_counts_the_extra_column_and_keeps_zero_rows():
    rows = normalize_rows(np.array([[2.0, -4.0], [0.0, 0.0], [0.5, 0.0]]), np.array([8.0, 1.0, 1.0]),
                          np.array([1.0, 0.0, 2.0]))
    np.testing.assert_array_equal(rows.width, [4.0, 1.0, 2.0])
    np.testing.assert_array_equal(rows.extra, [0.25, 0.0, 1.0])
    np.testing.assert_array_equal(rows.rhs, [2.0, 1.0, 0.5])


@pytest.mark.parametrize("objective", ["inf", "tracking", "interior"])
def test_the_objective_rows_bound_the_max_norm(objective):
    """t satisfies the 2m rows exactly when t >= ||u - ref||_inf, ref = u~ for "tracking" only."""
    u_nominal = np.array([0.3, -0.7])
    ref = reference_input(objective, u_nominal, 2)
    np.testing.assert_array_equal(ref, u_nominal if objective == "tracking" else np.zeros(2))
    A, lo, hi = inf_norm_rows(ref, 3, 4)  # columns (u1, u2, other, t)
    rng = np.random.default_rng(1)
    for _ in range(50):
        u, t = rng.uniform(-1, 1, 2), rng.uniform(0, 2)
        v = np.r_[u, rng.normal(), t]
        assert np.all(lo <= A @ v) and np.all(A @ v <= hi) == (t >= np.abs(u - ref).max())


def test_both_controller_lps_are_built_from_the_shared_rows():
    """The polyhedral controller LP and the CZ one: the frame of the target (centre, floored
    hull radius) in their dynamics rows, and the objective rows of ``inf_norm_rows``."""
    cz = ConstrainedZonotope(np.array([1.0, 2.0]), np.array([[1.0, 0.5, 0.0], [0.0, 1e-3, 0.2]]),
                             np.array([[1.0, 1.0, 1.0]]), np.zeros(1))
    box = Box(-np.ones(2), np.ones(2))
    u_nominal = np.array([0.1, -0.2])
    be = ConstrainedZonotopeBackend()
    hull = be.interval_hull(cz)
    frame = TargetFrame.of(cz.c, hull.radius)
    solver = be.step_solver(cz, box, "tracking", u_nominal)
    np.testing.assert_array_equal(solver.d, frame.d)
    np.testing.assert_array_equal(solver._lp.frame.c, cz.c)
    A, lo, hi = inf_norm_rows(u_nominal, solver.it, solver.model.ncols)
    np.testing.assert_array_equal(solver.model.A[-4:], A)
    np.testing.assert_array_equal(solver.model.ru[-4:], hi)
    generic = LinearStepSolver(cz.encoding(), box, "tracking", u_nominal, center=hull.center, scale=hull.radius)
    np.testing.assert_array_equal(generic.frame.d, frame.d)
    A, lo, hi = inf_norm_rows(u_nominal, generic.it, generic.model.ncols)
    np.testing.assert_array_equal(generic.model.A[-4:], A)
    np.testing.assert_array_equal(generic.model.ru[-4:], hi)
