"""Verification ladder, item 4: the UFL-derived partial variations against the paper's
closed forms on a flat (but deformed) surface.

    dE_nabla/dX[W] = -<sigma_EI, G[W]>,  sigma_EI = K((nabla q)^T nabla q - |nabla q|^2/2 Id)
                                                                  (eq:partial_variation_UNabla)
    dE_dw/dX[W]    =  <u_R, Tr G[W]>,    u_R = omega/4 (|q|^2 - 1)^2   (E_R part, flat: II = 0)
    dE/dq[r]       =  K <nabla q, nabla r> + omega <(|q|^2 - 1) q, r>     (eq:FOMolecular, weak)
"""
from __future__ import annotations

import pytest
import ufl
from mpi4py import MPI
from dolfinx import fem

from forms.energies import DoubleWell, FrankOseenElastic
from forms.geometry import SurfaceGeometry
from run.process import compat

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

    fo = scalar(ufl.derivative(FrankOseenElastic(K).form(geo, q), u, W))
    fo_closed = scalar(-ufl.inner(sigma_EI, G) * geo.dA)
    dw = scalar(ufl.derivative(DoubleWell(OMEGA).form(geo, q), u, W))
    dw_closed = scalar(u_R * ufl.tr(G) * geo.dA)
    assert abs(fo) > 1e-3 and abs(dw) > 1e-5
    assert fo == pytest.approx(fo_closed, rel=1e-12)
    assert dw == pytest.approx(dw_closed, rel=1e-11)


@pytest.mark.parametrize("symmetry,degree", [("none", 2), ("y1", 1)])
def test_variation_in_q_is_the_weak_molecular_field(symmetry, degree):
    S, u, q, W, eps, one = state(symmetry, degree)
    geo = SurfaceGeometry(S.mesh, S.chart, u, 2 * degree + 3)
    E = (FrankOseenElastic(K) + DoubleWell(OMEGA)).form(geo, q)
    weak = (K * ufl.inner(geo.grad_S(q), geo.grad_S(W))
            + OMEGA * (ufl.inner(q, q) - 1) * ufl.inner(q, W)) * geo.dA
    assert scalar(ufl.derivative(E, q, W)) == pytest.approx(scalar(weak), rel=1e-12)
