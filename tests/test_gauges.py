"""Verification ladder, item 3: the gauge identities, exact to round-off.

For each gauge the field is *transported* with the deformation W as the paper defines the
gauge (independently of gauges/vector.py):

    material : Cartesian components fixed               (def:goi_vector)
    upper    : contravariant components q^i fixed        (def:upper_goi_vector)
    lower    : covariant components q_i = <q, d_i X> fixed (def:lower_goi_vector)
    jaumann  : the average of upper and lower            (eth_J = (eth^# + eth^b)/2)

and the total derivative d/de E[X + e W, q(e)] must equal the partial variation plus the
injected term of the registry, dE/dX|_partial[W] + dE/dq[Psi[W] q] (eq:deformation_transport_vector).
Also: (Phi - Psi) of every pair against tab:gauge_vs_time_derivative.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI
from dolfinx import fem

from forms.energies import DoubleWell, FrankOseenElastic
from forms.geometry import SurfaceGeometry
from gauges.vector import GAUGES, TIME_DERIVATIVES, rate_mismatch_operator
from run.process import compat
from run import surfaces

pytestmark = pytest.mark.mpi


def transport_material(geo0, geo_e, q):
    return q


def transport_upper(geo0, geo_e, q):
    c = geo0.g_inv * geo0.X_xi.T * q          # contravariant components (xi basis)
    return geo_e.X_xi * c


def transport_lower(geo0, geo_e, q):
    b = geo0.X_xi.T * q                       # covariant components
    return geo_e.X_xi * geo_e.g_inv * b


def transport_jaumann(geo0, geo_e, q):
    return 0.5 * (transport_upper(geo0, geo_e, q) + transport_lower(geo0, geo_e, q))


TRANSPORTS = {"material": transport_material, "upper": transport_upper,
              "lower": transport_lower, "jaumann": transport_jaumann}


def test_every_registered_gauge_has_an_independent_transport():
    assert set(TRANSPORTS) == set(GAUGES)


def smooth(p, a):
    x, y = p[:, 0], p[:, 1]
    return np.column_stack([a[0] * np.sin(2 * np.pi * y) + a[1] * np.cos(2 * np.pi * x),
                            a[2] * np.cos(2 * np.pi * y) + a[3] * np.sin(2 * np.pi * (x + y))])


class _Square:
    """A non-periodic flat square mesh whose chart is the mesh itself (J_Y = Jacobian(mesh)):
    the identities are pointwise, and FFCx 0.5 cannot compile the second derivatives that
    transported fields need on manifold meshes (design §3), so 2D cases use this mesh."""

    def __init__(self, n):
        import dolfinx.mesh
        from forms.geometry import Chart
        self.mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, n, n)
        self.chart = Chart(J=ufl.Jacobian(self.mesh), m=2)

    def interpolate(self, f, fn):
        f.interpolate(lambda x: fn(x[:2].T).T)


class _Interval:
    """The y1-invariant reduction on a non-periodic flat interval mesh along y2 (see _Square)."""

    def __init__(self, n):
        import dolfinx.mesh
        from forms.geometry import Chart
        self.mesh = dolfinx.mesh.create_unit_interval(MPI.COMM_WORLD, n)
        J = ufl.Jacobian(self.mesh)
        self.chart = Chart(J=ufl.as_matrix([[0.0], [J[0, 0]]]), m=2, fixed=((1.0, 0.0),),
                           weight=1.0)

    def interpolate(self, f, fn):
        f.interpolate(lambda x: fn(np.column_stack([0 * x[0], x[0]])).T)


def state(symmetry, degree):
    if symmetry == "square":
        S = _Square(5)
    elif symmetry == "interval":
        S = _Interval(10)
    else:
        S = surfaces.periodic_rectangle(MPI.COMM_WORLD, (1.0, 1.2),
                                        (4, 10) if symmetry == "y1" else (5, 6), symmetry)
    # the fields are functions of p / L, periodic on the periodic rectangle (L = its size):
    # a field that is not would give a seam node the value of whichever cell comes last, so
    # that the state, not just its round-off, would depend on the partition
    L = np.array([1.0, 1.2]) if symmetry in ("none", "y1") else np.ones(2)
    V = compat.function_space(S.mesh, compat.element(S.mesh, "Lagrange", degree, shape=(2,)))
    R = compat.function_space(S.mesh, compat.element(S.mesh, "DG", 0))
    u, q, W = fem.Function(V), fem.Function(V), fem.Function(V)
    k = 0.0 if symmetry in ("y1", "interval") else 1.0

    def q0(p):
        return (1 - 0.2 * np.sin(np.pi * p[:, 1]) ** 2)[:, None] * np.column_stack(
            [np.cos(0.7 * np.sin(2 * np.pi * p[:, 1])),
             np.sin(0.7 * np.sin(2 * np.pi * p[:, 1])) + 0.1 * k * np.sin(2 * np.pi * p[:, 0])])
    for f, fn in ((u, lambda p: smooth(p, [0.08, 0.03 * k, 0.05, 0.02 * k])), (q, q0),
                  (W, lambda p: smooth(p, [1.0, 0.5 * k, -0.7, 0.4]))):
        mismatch = S.interpolate(f, lambda p, fn=fn: fn(p / L))
        assert not mismatch or mismatch < 1e-9, f"the fixture is not periodic ({mismatch:.3g})"
    eps, one = fem.Function(R), fem.Function(R)
    one.x.array[:] = 1.0
    return S, u, q, W, eps, one


def d_eps(E, eps, one):
    return MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(
        ufl.derivative(E, eps, one))), op=MPI.SUM)


ENERGIES = {"frank_oseen": lambda: FrankOseenElastic(0.1),
            "double_well": lambda: DoubleWell(0.5),
            "total": lambda: FrankOseenElastic(0.1) + DoubleWell(0.5)}


@pytest.mark.parametrize("gauge", list(GAUGES))
@pytest.mark.parametrize("energy", list(ENERGIES))
@pytest.mark.parametrize("symmetry,degree", [("square", 1), ("square", 2), ("interval", 1),
                                             ("interval", 2)])
def test_gauge_identity(gauge, energy, symmetry, degree):
    S, u, q, W, eps, one = state(symmetry, degree)
    en = ENERGIES[energy]()
    qdeg = 2 * degree + 3
    geo0 = SurfaceGeometry(S.mesh, S.chart, u, qdeg)
    geo_e = SurfaceGeometry(S.mesh, S.chart, u + eps * W, qdeg)
    total = d_eps(en.form(geo_e, TRANSPORTS[gauge](geo0, geo_e, q)), eps, one)
    partial = d_eps(en.form(geo_e, q), eps, one)
    Psi_q = GAUGES[gauge].apply(geo0.G(W), q)
    injected = 0.0 if Psi_q is None else d_eps(en.form(geo0, q + eps * Psi_q), eps, one)
    assert abs(partial) > 1e-5
    assert abs(total - (partial + injected)) <= 1e-12 * (abs(partial) + abs(injected)), \
        (total, partial, injected)
    # The gauge matters: the injected term is not negligible here. Except for Jaumann, whose
    # injected term <dE/dq, A q> vanishes for rotation-invariant densities where A is
    # constant: always for the double well (q . A q = 0), and cellwise for P1 deformations.
    if gauge != "material" and not (gauge == "jaumann" and (energy == "double_well"
                                                           or degree == 1)):
        assert abs(injected) > 1e-3 * abs(partial)


# tab:gauge_vs_time_derivative: rows = time derivative, columns = gauge
TABLE = {
    ("material", "material"): lambda G: 0 * G, ("upper", "material"): lambda G: -G,
    ("lower", "material"): lambda G: G.T, ("jaumann", "material"): lambda G: -ufl.skew(G),
    ("material", "upper"): lambda G: G, ("upper", "upper"): lambda G: 0 * G,
    ("lower", "upper"): lambda G: 2 * ufl.sym(G), ("jaumann", "upper"): lambda G: ufl.sym(G),
    ("material", "lower"): lambda G: -G.T, ("upper", "lower"): lambda G: -2 * ufl.sym(G),
    ("lower", "lower"): lambda G: 0 * G, ("jaumann", "lower"): lambda G: -ufl.sym(G),
    ("material", "jaumann"): lambda G: ufl.skew(G), ("upper", "jaumann"): lambda G: -ufl.sym(G),
    ("lower", "jaumann"): lambda G: ufl.sym(G), ("jaumann", "jaumann"): lambda G: 0 * G,
}


@pytest.mark.parametrize("gauge", list(GAUGES))
@pytest.mark.parametrize("td", list(TIME_DERIVATIVES))
def test_rate_operator_matches_table(gauge, td):
    S, u, q, W, eps, one = state("none", 1)
    geo = SurfaceGeometry(S.mesh, S.chart, u, 4)
    M = rate_mismatch_operator(GAUGES[gauge], TIME_DERIVATIVES[td], geo, W)
    ref = TABLE[(gauge, td)](geo.G(W))
    if M is None:
        assert gauge == td
        return
    diff = MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(
        ufl.inner(M - ref, M - ref) * geo.dA)), op=MPI.SUM)
    size = MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(
        ufl.inner(ref, ref) * geo.dA)), op=MPI.SUM)
    assert size > 1e-3
    assert diff <= 1e-26 * max(size, 1.0)
