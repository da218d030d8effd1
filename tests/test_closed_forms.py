"""Verification ladder, item 4: the UFL-derived partial variations against the paper's
closed forms on a flat (but deformed) surface.

    dE_nabla/dX[W] = -<sigma_EI, G[W]>,  sigma_EI = K((nabla q)^T nabla q - |nabla q|^2/2 Id)
                                                                  (eq:partial_variation_UNabla)
    dE_dw/dX[W]    =  <u_R, Tr G[W]>,    u_R = omega/4 (|q|^2 - 1)^2   (E_R part, flat: II = 0)
    dE/dq[r]       =  K <nabla q, nabla r> + omega <(|q|^2 - 1) q, r>     (eq:FOMolecular, weak)

Both sides are algebraically equal; they differ by round-off only, bounded by C eps times the
integrals of |both integrands| and of the sizes of the products the kernels sum
(tests/roundoff.py). grad_S q, G[W] and their X-derivatives go through g^{-1}, whose relative
round-off is metric_condition(geo) eps.
"""
from __future__ import annotations

import pytest
import ufl
from mpi4py import MPI
from dolfinx import fem

from forms.energies import DoubleWell, FrankOseenElastic
from forms.geometry import SurfaceGeometry
from run.process import compat

from roundoff import frob, metric_condition, roundoff_bound
from test_gauges import state

pytestmark = pytest.mark.mpi
K, OMEGA = 0.13, 0.7


def scalar(a):
    return MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(a)), op=MPI.SUM)


@pytest.mark.parametrize("symmetry,degree", [("none", 1), ("none", 2), ("y1", 2)])
def test_partial_variation_in_X_closed_forms(symmetry, degree):
    S, u, q, W, eps, one = state(symmetry, degree)
    geo = SurfaceGeometry(S.mesh, S.chart, u, 2 * degree + 3)
    Dq = geo.grad_S(q)
    G = geo.G(W)
    sigma_EI = K * (Dq.T * Dq - 0.5 * ufl.inner(Dq, Dq) * ufl.Identity(2))
    u_R = 0.25 * OMEGA * (ufl.inner(q, q) - 1) ** 2

    kappa = metric_condition(geo)

    fo_form = ufl.derivative(FrankOseenElastic(K).form(geo, q), u, W)
    fo_closed_density = -ufl.inner(sigma_EI, G)
    dw_form = ufl.derivative(DoubleWell(OMEGA).form(geo, q), u, W)
    dw_closed_density = u_R * ufl.tr(G)
    fo, fo_closed = scalar(fo_form), scalar(fo_closed_density * geo.dA)
    dw, dw_closed = scalar(dw_form), scalar(dw_closed_density * geo.dA)
    assert abs(fo) > 1e-3 and abs(dw) > 1e-5
    # Margin: C eps (int |both integrands| + int (sizes of the kernels' products) dA), the
    # products being K |grad_S q|^2 |G| resp. omega/4 (|q|^2 + 1)^2 |G| (u_R is computed from
    # |q|^2 and 1), times metric_condition.
    fo_bound = roundoff_bound(fo_form, fo_closed_density,
                              K * ufl.inner(Dq, Dq) * frob(G) * kappa, measure=geo.dA)
    dw_bound = roundoff_bound(dw_form, dw_closed_density,
                              0.25 * OMEGA * (ufl.inner(q, q) + 1) ** 2 * frob(G) * kappa,
                              measure=geo.dA)
    assert abs(fo - fo_closed) <= fo_bound, (fo, fo_closed, fo_bound)
    assert abs(dw - dw_closed) <= dw_bound, (dw, dw_closed, dw_bound)


@pytest.mark.parametrize("symmetry,degree", [("none", 2), ("y1", 1)])
def test_variation_in_q_is_the_weak_molecular_field(symmetry, degree):
    S, u, q, W, eps, one = state(symmetry, degree)
    geo = SurfaceGeometry(S.mesh, S.chart, u, 2 * degree + 3)
    E = (FrankOseenElastic(K) + DoubleWell(OMEGA)).form(geo, q)
    Dq, DW = geo.grad_S(q), geo.grad_S(W)
    weak = (K * ufl.inner(Dq, DW) + OMEGA * (ufl.inner(q, q) - 1) * ufl.inner(q, W))
    variation = ufl.derivative(E, q, W)
    a, b = scalar(variation), scalar(weak * geo.dA)
    # Margin: C eps (int |both integrands| + int (K |grad_S q| |grad_S W| metric_condition
    # + omega (|q|^2 + 1) |q| |W|) dA), the sizes of the products summed.
    bound = roundoff_bound(variation, weak, K * frob(Dq) * frob(DW) * metric_condition(geo)
                           + OMEGA * (ufl.inner(q, q) + 1) * frob(q) * frob(W), measure=geo.dA)
    assert abs(a - b) <= bound, (a, b, bound)
