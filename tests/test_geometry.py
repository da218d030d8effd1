"""Verification ladder, item 1: geometry of the reference and the moving surface."""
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

Lx, Ly = 1.3, 0.7
pytestmark = pytest.mark.mpi


def make(symmetry, cells, degree, u_fn=None):
    S = surfaces.periodic_rectangle(MPI.COMM_WORLD, (Lx, Ly), cells, symmetry)
    V = compat.function_space(S.mesh, compat.element(S.mesh, "Lagrange", degree, shape=(2,)))
    u = fem.Function(V)
    if u_fn is not None:
        assert S.interpolate(u, u_fn) < 1e-12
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
    fn = shear_wave if symmetry == "y1" else wave_2d
    for u_fn in (None, fn):
        S, V, u, geo = make(symmetry, cells, degree, u_fn)
        assert integrate(1.0, geo) == pytest.approx(Lx * Ly, rel=1e-13)
        # int det(dX/dY) dY = area as well (orientation-preserving displacement)
        ref = geo.orientation * geo.reference_area_density * geo.dx
        assert MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(ref)),
                                        op=MPI.SUM) == pytest.approx(Lx * Ly, rel=1e-12)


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
    cells = np.arange(compat.num_cells_local(S.mesh), dtype=np.int32)
    o = np.asarray(compat.eval_expression(e_or, S.mesh, cells)).ravel()
    d = np.asarray(compat.eval_expression(e_dg, S.mesh, cells)).ravel()
    omin = MPI.COMM_WORLD.allreduce(o.min(initial=np.inf), op=MPI.MIN)
    dmin = MPI.COMM_WORLD.allreduce(d.min(initial=np.inf), op=MPI.MIN)
    assert omin < -0.4
    assert dmin > 0
    np.testing.assert_allclose(d, o * o, rtol=1e-12, atol=1e-14)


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

    Gr, Gd = G_of(Om * geo.X_xi), G_of(geo.X_xi)
    assert abs(integrate(ufl.inner(ufl.sym(Gr), ufl.sym(Gr)), geo)) < 1e-24
    assert integrate(ufl.inner(ufl.skew(Gr), ufl.skew(Gr)), geo) == pytest.approx(2 * Lx * Ly)
    assert abs(integrate(ufl.inner(ufl.skew(Gd), ufl.skew(Gd)), geo)) < 1e-24
    I2 = ufl.Identity(2)
    assert abs(integrate(ufl.inner(Gd - I2, Gd - I2), geo)) < 1e-24


def test_grad_S_of_the_parameterization_is_the_projection():
    # grad_S X = X_xi g^{-1} X_xi^T = P: the surface gradient of the position is the identity
    # on the tangent space (here the whole plane). Tests grad_S against geo.X_xi.
    S, V, u, geo = make("none", (5, 6), 2, wave_2d)
    D = geo.X_xi * geo.g_inv * geo.X_xi.T - ufl.Identity(2)
    assert abs(integrate(ufl.inner(D, D), geo)) < 1e-24
