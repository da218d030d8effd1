"""Verification ladder, item 1: geometry of the reference and the moving surface.

Identities that hold up to round-off are checked against C eps times the sizes of what is
summed (tests/roundoff.py): the integrands, and the products that cancel in det g, g^{-1}
and det X_xi, whose size relative to the result is metric_condition(geo).
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI
from dolfinx import fem

from forms.geometry import SurfaceGeometry
from run.process import compat
from run import surfaces

from conftest import rates
from roundoff import (C, EPS, det_terms, frob, metric_condition, roundoff_bound,
                      roundoff_bound_sq)

Lx, Ly = 1.3, 0.7
pytestmark = pytest.mark.mpi


def value_scale(fn, points):
    """|fn| + max(Lx, Ly) |grad fn| (sup over the points, central differences): the round-off
    of fn at points whose coordinates carry a round-off of eps max(Lx, Ly) (recovered from the
    embedding's angles), i.e. the scale of the values two cells give a shared dof."""
    h = 1e-6
    grad = max(np.abs(fn(points + h * e) - fn(points - h * e)).max() / (2 * h) for e in np.eye(2))
    scale = np.abs(fn(points)).max(initial=0.0) + max(Lx, Ly) * grad
    return MPI.COMM_WORLD.allreduce(scale, op=MPI.MAX)


def make(symmetry, cells, degree, u_fn=None):
    S = surfaces.periodic_rectangle(MPI.COMM_WORLD, (Lx, Ly), cells, symmetry)
    V = compat.function_space(S.mesh, compat.element(S.mesh, "Lagrange", degree, shape=(2,)))
    u = fem.Function(V)
    if u_fn is not None:
        # fn periodic: neighbouring cells give a shared dof the same value up to round-off,
        # C eps value_scale (a non-periodic fn gives ~1e-2).
        mismatch = S.interpolate(u, u_fn)
        assert mismatch <= C * EPS * value_scale(u_fn, S.flat_points(V).reshape(-1, 2)), mismatch
    geo = SurfaceGeometry(S.mesh, S.chart, u, 2 * degree + 4)
    return S, V, u, geo


def integrate(expr, geo):
    return MPI.COMM_WORLD.allreduce(
        fem.assemble_scalar(compat.compile_form(expr * geo.dA)), op=MPI.SUM)


def shear_wave(p):
    """A periodic displacement that does not fold: (0.1 sin(2 pi y/Ly), 0.05 cos(2 pi y/Ly))."""
    y = p[:, 1]
    return np.column_stack([0.1 * np.sin(2 * np.pi * y / Ly), 0.05 * np.cos(2 * np.pi * y / Ly)])


def wave_2d(p):
    x, y = p[:, 0], p[:, 1]
    return np.column_stack([0.1 * np.sin(2 * np.pi * y / Ly) + 0.03 * np.cos(2 * np.pi * x / Lx),
                            0.04 * np.sin(2 * np.pi * (x / Lx + y / Ly))])


@pytest.mark.parametrize("symmetry,cells", [("none", (6, 5)), ("y1", (4, 7))])
@pytest.mark.parametrize("degree", [1, 2])
def test_area_exact_and_invariant_under_periodic_displacement(symmetry, cells, degree):
    # Area of the reference rectangle; a periodic displacement keeps it, since
    # det(I + grad u) - 1 - div u is a null Lagrangian (exact at the discrete level too).
    # Margin: C eps int (1 + metric_condition) dA -- the integrand and the products that
    # cancel in det g (sqrt(det g) = |det X_xi|) and in det X_xi / det Y_xi (relative size
    # <= metric_condition), and the cancellation of div u + det grad u between cells.
    fn = shear_wave if symmetry == "y1" else wave_2d
    for u_fn in (None, fn):
        S, V, u, geo = make(symmetry, cells, degree, u_fn)
        bound = roundoff_bound(1.0, metric_condition(geo), measure=geo.dA)
        area = integrate(1.0, geo)
        assert abs(area - Lx * Ly) <= bound, (area, bound)
        # int det(dX/dY) dY = area as well (orientation-preserving displacement)
        ref = geo.orientation * geo.reference_area_density * geo.dx
        area = MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(ref)),
                                        op=MPI.SUM)
        assert abs(area - Lx * Ly) <= bound, (area, bound)


@pytest.mark.parametrize("symmetry", ["none", "y1"])
def test_chart_orientation_and_components(symmetry):
    # |grad_S f|^2 of f = (sin(2 pi x/Lx), cos(2 pi y/Ly)) integrates to
    # ((2 pi/Lx)^2 [2D only] + (2 pi/Ly)^2) Lx Ly / 2 on the undeformed rectangle: a swapped or
    # transposed chart Jacobian (Lx != Ly) would give another number. P2 converges at h^4.
    exact = ((2 * np.pi / Lx) ** 2 * (symmetry == "none") + (2 * np.pi / Ly) ** 2) * Lx * Ly / 2
    errs = []
    for n in (8, 16, 32):
        cells = (n, n) if symmetry == "none" else (4, n)
        S, V, u, geo = make(symmetry, cells, 2)
        f = fem.Function(V)
        S.interpolate(f, lambda p: np.column_stack([np.sin(2 * np.pi * p[:, 0] / Lx) * (
            symmetry == "none"), np.cos(2 * np.pi * p[:, 1] / Ly)]))
        D = geo.grad_S(f)
        errs.append(abs(integrate(ufl.inner(D, D), geo) - exact) / exact)
    assert errs[-1] < 1e-4
    assert min(rates(errs)) > 3.5, errs


def test_deformed_metric_matches_closed_form_1d():
    # 1D reduction with X = (y1 + f1(y2), y2 + f2(y2)): det g = (1 + f2')^2 exactly, the
    # area element is |1 + f2'| and the oriented ratio is 1 + f2'.
    a = 0.4
    S, V, u, geo = make("y1", (4, 64), 2, lambda p: np.column_stack(
        [0.2 * np.sin(2 * np.pi * p[:, 1] / Ly), a * Ly / (2 * np.pi) * np.sin(2 * np.pi * p[:, 1] / Ly)]))
    # int (1 + f2')^2 dy2 * Lx = Lx (Ly + a^2 Ly / 2)
    ratio = geo.det_g / ufl.det(geo.Y_xi.T * geo.Y_xi)  # det g in the y-coordinates
    val = MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(
        ratio * geo.reference_area_density * geo.dx)), op=MPI.SUM)
    assert val == pytest.approx(Lx * (Ly + a * a * Ly / 2), rel=1e-4)


def test_orientation_detects_folding_that_det_g_cannot():
    # f2 = a Ly/(2 pi) sin(2 pi y/Ly) with a = 1.5 folds where 1 + 1.5 cos < 0. det g stays
    # positive (a Gram determinant); the oriented ratio goes negative.
    S, V, u, geo = make("y1", (4, 64), 1, lambda p: np.column_stack(
        [0 * p[:, 1], 1.5 * Ly / (2 * np.pi) * np.sin(2 * np.pi * p[:, 1] / Ly)]))
    pts = np.array([[0.5]])
    e_or = compat.expression(geo.orientation, pts)
    e_dg = compat.expression(geo.det_g / ufl.det(geo.Y_xi.T * geo.Y_xi), pts)
    # det g = det(X_xi)^2 pointwise, up to C eps times the products that cancel in det g and
    # det(X_xi)^2, relative to det(Y_xi^T Y_xi) (near the fold, d and o^2 are far smaller
    # than these products).
    gY = ufl.det(geo.Y_xi.T * geo.Y_xi)
    e_s = compat.expression((det_terms(geo.g) + det_terms(geo.X_xi) ** 2) / gY, pts)
    cells = np.arange(compat.num_cells_local(S.mesh), dtype=np.int32)
    o = np.asarray(compat.eval_expression(e_or, S.mesh, cells)).ravel()
    d = np.asarray(compat.eval_expression(e_dg, S.mesh, cells)).ravel()
    s = np.asarray(compat.eval_expression(e_s, S.mesh, cells)).ravel()
    omin = MPI.COMM_WORLD.allreduce(o.min(initial=np.inf), op=MPI.MIN)
    dmin = MPI.COMM_WORLD.allreduce(d.min(initial=np.inf), op=MPI.MIN)
    assert omin < -0.4
    assert dmin > 0
    assert np.all(np.abs(d - o * o) <= C * EPS * s), np.max(np.abs(d - o * o) / (EPS * s),
                                                            initial=0)


@pytest.mark.parametrize("symmetry,cells", [("none", (5, 6)), ("y1", (4, 9))])
def test_G_of_rigid_rotation_is_skew_and_of_dilation_is_pure_strain(symmetry, cells):
    # On a deformed surface: W = Omega X (rotation) gives S[W] = 0, W = X (dilation) gives
    # A[W] = 0 and G[W] = P (= identity in codimension 0). X is not periodic, so the test
    # uses the reference derivative of W directly: W_xi = Omega X_xi, resp. X_xi.
    fn = shear_wave if symmetry == "y1" else wave_2d
    S, V, u, geo = make(symmetry, cells, 2, fn)
    Om = ufl.as_matrix([[0.0, -1.0], [1.0, 0.0]])

    def G_of(W_xi):
        return geo.tangential_left(W_xi * geo.g_inv * geo.X_xi.T)

    # Margins: a residual R of G = W_xi g^{-1} X_xi^T that vanishes up to round-off has
    # |R| <= C eps |G| metric_condition pointwise, so int |R|^2 dA <= (C eps)^2 int (|G|
    # metric_condition)^2 dA; |skew Gr|^2 = 2 up to C eps int |Gr|^2 metric_condition dA.
    Gr, Gd = G_of(Om * geo.X_xi), G_of(geo.X_xi)
    kappa = metric_condition(geo)
    r_bound = roundoff_bound_sq(frob(Gr) * kappa, measure=geo.dA)
    d_bound = roundoff_bound_sq(frob(Gd) * kappa, measure=geo.dA)
    assert abs(integrate(ufl.inner(ufl.sym(Gr), ufl.sym(Gr)), geo)) <= r_bound
    skew2 = integrate(ufl.inner(ufl.skew(Gr), ufl.skew(Gr)), geo)
    assert abs(skew2 - 2 * Lx * Ly) <= roundoff_bound(frob(Gr) ** 2 * kappa, measure=geo.dA), skew2
    assert abs(integrate(ufl.inner(ufl.skew(Gd), ufl.skew(Gd)), geo)) <= d_bound
    I2 = ufl.Identity(2)
    assert abs(integrate(ufl.inner(Gd - I2, Gd - I2), geo)) <= d_bound


def test_grad_S_of_the_parameterization_is_the_projection():
    # grad_S X = X_xi g^{-1} X_xi^T = P: the surface gradient of the position is the identity
    # on the tangent space (here the whole plane). Tests grad_S against geo.X_xi.
    # Margin as for G above: (C eps)^2 int (|X_xi g^{-1} X_xi^T| metric_condition)^2 dA.
    S, V, u, geo = make("none", (5, 6), 2, wave_2d)
    P = geo.X_xi * geo.g_inv * geo.X_xi.T
    D = P - ufl.Identity(2)
    assert abs(integrate(ufl.inner(D, D), geo)) <= roundoff_bound_sq(
        frob(P) * metric_condition(geo), measure=geo.dA)
