"""Verification ladder, item 2: Taylor remainders of every energy term in u and in q, and of
the flow residual against its Jacobian (the IJacobian PETSc's Newton uses).

|E(y + h d) - E(y) - h dE[d]| = O(h^2) is asserted from log-ratios, as dolfinx and
dolfin-adjoint do; a wrong derivative leaves an O(h) remainder and fails.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI
from dolfinx import fem

from forms.energies import TERMS
from forms.geometry import SurfaceGeometry
from gauges.vector import GAUGES, TIME_DERIVATIVES
from run.process import compat
from run import surfaces
from run.verify import residual_jacobian_remainders

from conftest import make_scene, rates

pytestmark = pytest.mark.mpi
H = [1e-2 / 2 ** k for k in range(4)]


def twist(p):
    y = p[:, 1]
    th = np.pi / 4 * np.sin(np.pi * y) ** 2 + 0.1 * np.sin(2 * np.pi * p[:, 0])
    ln = 1 - 0.25 * np.sin(np.pi * y) ** 2
    return np.column_stack([ln * np.cos(th), ln * np.sin(th)])


def wave(p):
    x, y = p[:, 0], p[:, 1]
    return np.column_stack([0.1 * np.sin(2 * np.pi * y) + 0.02 * np.sin(2 * np.pi * x),
                            0.05 * np.cos(2 * np.pi * y)])


def direction(p):
    x, y = p[:, 0], p[:, 1]
    return np.column_stack([np.cos(2 * np.pi * y) + 0.3 * np.sin(2 * np.pi * x),
                            np.sin(4 * np.pi * y) - 0.2 * np.cos(2 * np.pi * (x + y))])


def scalar(a):
    return MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(a)), op=MPI.SUM)


@pytest.mark.parametrize("term", [t for t, cls in TERMS.items()
                                  if cls.flat and "vector" in cls.kinds])
@pytest.mark.parametrize("block", ["u", "q"])
@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("symmetry", ["y1", "none"])
def test_energy_term_taylor(term, block, degree, symmetry):
    cls = TERMS[term]
    (coeff,) = cls.coefficients
    S = surfaces.periodic_rectangle(MPI.COMM_WORLD, (1.0, 1.0),
                                    (4, 12) if symmetry == "y1" else (6, 6), symmetry)
    V = compat.function_space(S.mesh, compat.element(S.mesh, "Lagrange", degree, shape=(2,)))
    u, q, d = fem.Function(V), fem.Function(V), fem.Function(V)
    y1_fn = (lambda f: (lambda p: f(np.column_stack([0 * p[:, 0], p[:, 1]])))) if \
        symmetry == "y1" else (lambda f: f)
    S.interpolate(u, y1_fn(wave))
    S.interpolate(q, y1_fn(twist))
    S.interpolate(d, y1_fn(direction))
    energy = cls(0.7)
    geo = SurfaceGeometry(S.mesh, S.chart, u, 2 * degree + 4)
    E = energy.form(geo, q)
    target = u if block == "u" else q
    dE = scalar(ufl.derivative(E, target, d))
    E0 = scalar(E)
    base = target.x.array.copy()
    first, second = [], []
    Ef = compat.compile_form(E)
    for h in H:
        target.x.array[:] = base + h * d.x.array
        Eh = MPI.COMM_WORLD.allreduce(fem.assemble_scalar(Ef), op=MPI.SUM)
        first.append(abs(Eh - E0))
        second.append(abs(Eh - E0 - h * dE))
    target.x.array[:] = base
    assert abs(dE) > 1e-6, "direction must not be degenerate for this test"
    assert min(rates(first)) > 0.95
    if max(second) < 1e-13 * max(1.0, abs(E0)):
        return  # E is affine in this direction (e.g. the area of a 1D P1 strip): exact
    assert min(rates(second)) > 1.9, (second, rates(second))


@pytest.mark.parametrize("gauge", list(GAUGES))
@pytest.mark.parametrize("td", list(TIME_DERIVATIVES))
def test_flow_residual_jacobian_taylor(gauge, td):
    """F(y + h d, ydot + shift h d) - F(y, ydot) - h J d = O(h^2), J = dF/dy + shift dF/dydot:
    the exact Jacobian that TS assembles, for all 16 gauge x time-derivative pairs."""
    from run.problem import build_problem, set_initial_state
    sc = make_scene(flow={"gauge": gauge, "time_derivative": td},
                    surface={"displacement": ["0.05*sin(2*pi*y)", "0.02*cos(2*pi*y)"]})
    p = build_problem(sc)
    set_initial_state(p, sc)
    second = residual_jacobian_remainders(p, H)
    assert min(rates(second)) > 1.9, (second, rates(second))
