r"""The checks gaugeflow's own tests use, as helpers of the public API (run.api): an author of
a new energy term unit-tests its UFL forms with them in a few lines.

``taylor_remainders``  |E(f + h d) - E(f) - h dE[d]| for h = h0/2^k in one block f of the
                       state (u, q, the normal field nh, the mean-curvature vector H) at a
                       generic smooth state; O(h^2) (``taylor_rate`` ~ 2) iff the derivative
                       ufl.derivative takes is the derivative of the energy.
``gauge_identity``     the chain rule eq:deformation_transport_tensor (and its vector form):
                       transporting q with fixed proxy components (q^{ij}, q_{ij}, q^i_j,
                       q_i^j; q^i, q_i) changes E at the rate dE/dX|_partial[W] +
                       <dE/dq, Psi[W] q> of the registry's gauge; returns the relative
                       difference (round-off for a correct registry entry and energy).
``short_run``          a scene run for a few steps in a temporary folder; its energy law
                       (eq:dissipation, eq:dissipation_tensor) as measured by the run.
"""
from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np


def _surface(kind: str, comm, level=1):
    from run import scene as scene_mod
    from run import surfaces
    if kind == "square":
        return _Square(comm)
    if kind == "flat":
        return surfaces.periodic_rectangle(comm, (1.0, 1.0), (6, 6), "none")
    if kind == "flat-1d":
        return surfaces.periodic_rectangle(comm, (1.0, 1.0), (4, 12), "y1")
    sc = scene_mod.validate({"surface": {"kind": kind, "refinement": level},
                             "field": {"kind": "none"}, "energy": {"sigma": 1.0}})
    return sc.surface_kind.build(comm, sc.surface)


class _Square:
    """The unit square as a plain planar mesh (gdim = tdim = 2, chart Y = x): for the gauge
    identities, whose transported fields are rational in grad u (on the torus-embedded
    periodic mesh FFCx cannot tabulate the mesh-Jacobian derivatives they produce)."""

    def __init__(self, comm):
        import ufl
        from dolfinx import mesh as dmesh
        from forms.geometry import Chart
        self.mesh = dmesh.create_unit_square(comm, 6, 6)
        self.chart = Chart(J=ufl.Jacobian(self.mesh), m=2)

    def interpolate(self, f, fn):
        from run.process import compat
        V = f.function_space
        bs = V.dofmap.index_map_bs
        x = compat.dof_coordinates(V)[:, :2]
        f.x.array[:] = np.asarray(fn(x), float).reshape(-1, bs).reshape(-1)
        f.x.scatter_forward()
        return 0.0


def generic_state(surface, field_kind: str, degree: int = 1, seed: int = 11):
    """Smooth generic Functions u, q (of the kind's block), nh and H on a surface (a dict of
    dolfinx Functions; nh and H only on curved surfaces) and a random direction per block."""
    from dolfinx import fem
    from forms.fields import KINDS
    from run.process import compat
    mesh, m = surface.mesh, surface.chart.m
    kind = KINDS[field_kind]
    k = kind.size(m)

    def space(n):
        return compat.function_space(mesh, compat.element(mesh, "Lagrange", degree, shape=(n,)))
    Vm, Vk = space(m), space(k)
    rng = np.random.default_rng(seed)
    f = {"u": fem.Function(Vm), "q": fem.Function(Vk)}
    if m == 3:
        f["nh"], f["H"] = fem.Function(Vm), fem.Function(Vm)
    P = Vm.tabulate_dof_coordinates()[:, :m]
    if m == 2:   # periodic smooth functions of the reference coordinates (flat scenes)
        def per(p, a, b):
            return np.sin(2 * np.pi * (a * p[:, 0] + b * p[:, 1])) + 0.3 * np.cos(
                2 * np.pi * (b * p[:, 0] - p[:, 1]))
        surface.interpolate(f["u"], lambda p: 0.05 * np.column_stack([per(p, 1, 0), per(p, 0, 1)]))
        surface.interpolate(f["q"], lambda p: np.column_stack(
            [1.0 + 0.5 * per(p, i % 2, 1 - i % 2 + i // 2) for i in range(k)]))
        d = {b: fem.Function(g.function_space) for b, g in f.items()}
        for b, g in d.items():
            n = g.function_space.dofmap.index_map_bs
            surface.interpolate(g, lambda p, n=n: np.column_stack(
                [np.cos(2 * np.pi * (p[:, 1] + 0.1 * i)) + 0.3 * np.sin(2 * np.pi * p[:, 0])
                 for i in range(n)]))
    else:
        nrm = P / np.linalg.norm(P, axis=1)[:, None]
        f["u"].x.array[:] = (0.05 * np.column_stack([P[:, 0] * P[:, 1], P[:, 2],
                                                      -P[:, 0] ** 2])).reshape(-1)
        f["nh"].x.array[:] = (nrm * (1 + 0.02 * P[:, [0]])).reshape(-1)
        f["H"].x.array[:] = (-2 * nrm + 0.1 * rng.standard_normal(P.shape)).reshape(-1)
        from run.process import compat
        Pk = compat.dof_coordinates(Vk)[:, :3]
        base = np.column_stack([1 + 0 * Pk[:, 0], 0.3 * Pk[:, 2], 0.8 * Pk[:, 0],
                                0.5 * Pk[:, 1], -0.4 * Pk[:, 2] * Pk[:, 0]] * 2)[:, :k]
        f["q"].x.array[:] = (base + 0.2 * rng.standard_normal((len(Pk), k))).reshape(-1)
        d = {b: fem.Function(g.function_space) for b, g in f.items()}
        for g in d.values():
            g.x.array[:] = rng.standard_normal(g.x.array.size)
    for g in list(f.values()) + list(d.values()):
        g.x.scatter_forward()
    return f, d


def _assemble(form, comm):
    from dolfinx import fem
    from run.process import compat
    return comm.allreduce(fem.assemble_scalar(compat.compile_form(form)))


def _geometry(surface, f, kind, quadrature_degree=4):
    from forms.fields import KINDS
    from forms.geometry import SurfaceGeometry
    geo = SurfaceGeometry(surface.mesh, surface.chart, f["u"], quadrature_degree,
                          normal_field=f.get("nh"))
    geo.aux = {"H": f.get("H")}
    geo.field_kind = KINDS[kind]
    return geo


def taylor_remainders(term, block: str = "q", field_kind: str = "vector",
                      surface: str = "sphere", degree: int = 1, h0: float = 2e-3,
                      levels: int = 4, comm=None):
    """(dE[d], first-order remainders |E(f+hd) - E(f)|, second-order remainders
    |E(f+hd) - E(f) - h dE[d]|) of an energy term (an EnergyTerm or Energy) in one block."""
    import ufl
    from mpi4py import MPI
    from forms.fields import KINDS
    comm = comm or MPI.COMM_WORLD
    S = _surface(surface, comm)
    f, d = generic_state(S, field_kind, degree)
    geo = _geometry(S, f, field_kind)
    q = KINDS[field_kind].value(f["q"], S.chart.m)
    E = term.form(geo, q)
    dE = _assemble(ufl.derivative(E, f[block], d[block]), comm)
    E0 = _assemble(E, comm)
    base = f[block].x.array.copy()
    first, second = [], []
    from dolfinx import fem
    from run.process import compat
    Ef = compat.compile_form(E)
    for k in range(levels):
        h = h0 / 2 ** k
        f[block].x.array[:] = base + h * d[block].x.array
        Eh = comm.allreduce(fem.assemble_scalar(Ef))
        first.append(abs(Eh - E0))
        second.append(abs(Eh - E0 - h * dE))
    f[block].x.array[:] = base
    return dE, first, second


def taylor_rate(term, block="q", field_kind="vector", surface="sphere", **kw) -> float:
    """The smallest observed order of the second-order Taylor remainder (2 for a correct
    derivative; inf where E is affine in the block or does not depend on it)."""
    dE, first, second = taylor_remainders(term, block, field_kind, surface, **kw)
    # affine in the block (or independent of it): the second-order remainder is round-off
    # (for a smooth non-affine term it is ~h times the first-order one, 1e-3 here)
    if max(second) < 1e-9 * max(max(first), 1e-300) or max(second) < 1e-15:
        return math.inf
    r = np.log2(np.array(second[:-1]) / np.array(second[1:]))
    return float(r.min())


# -- the gauge identities ---------------------------------------------------------------------
def _proxy_transport(u, q0, gauge: str, order: int):
    """(proxy components of q0 at the state u, the field made from given proxy components at
    the state u). Codimension 0: the tangent basis d_i X = F e_i with the deformation
    gradient F = I + grad u (a reference frame change that leaves every proxy identity
    unchanged, and keeps mesh-Jacobian derivatives out of the forms)."""
    import ufl
    m = u.ufl_shape[0]
    X = ufl.Identity(m) + ufl.grad(u)      # planar mesh: grad u is (m, m)
    Xinv = ufl.inv(X)
    if order == 1:
        c = {"upper": Xinv * q0, "lower": X.T * q0}[gauge]     # q^i and q_i at the state
        return c, {"upper": lambda c: X * c, "lower": lambda c: Xinv.T * c}[gauge]
    comp = {"upper-upper": (Xinv, Xinv.T), "lower-lower": (X.T, X),
            "upper-lower": (Xinv, X), "lower-upper": (X.T, Xinv.T)}[gauge]
    back = {"upper-upper": (X, X.T), "lower-lower": (Xinv.T, Xinv),
            "upper-lower": (X, Xinv), "lower-upper": (Xinv.T, X.T)}[gauge]
    C = comp[0] * q0 * comp[1]
    return C, (lambda C: back[0] * C * back[1])


def gauge_identity(energy, field_kind: str, gauge: str, comm=None, degree: int = 2) -> float:
    r"""Relative difference between d/de E[X + eW, q[X + eW]] (q carried with fixed proxy
    components of the gauge: upper q^{ij}/q^i, lower q_{ij}/q_i, mixed q^i_j, q_i^j; Jaumann
    the average of the two fully upper/lower (tensor) or upper/lower (vector) transports;
    material: fixed Cartesian components) and dE/dX|_partial[W] + dE/dq[Psi[W] q] with the
    registry's Psi, on the flat periodic square (codimension 0, where every proxy is
    invertible): round-off for a correct registry entry, for any energy."""
    import ufl
    from mpi4py import MPI
    from dolfinx import fem
    from petsc4py import PETSc
    from forms.fields import KINDS
    from forms.geometry import SurfaceGeometry
    comm = comm or MPI.COMM_WORLD
    kind = KINDS[field_kind]
    S = _surface("square", comm)
    f, d = generic_state(S, field_kind, degree)
    m = S.chart.m
    eps = ufl.variable(fem.Constant(S.mesh, PETSc.ScalarType(0.0)))
    W = d["u"]
    qdeg = 2 * degree + 4

    def geo_at(u):
        g = SurfaceGeometry(S.mesh, S.chart, u, qdeg)
        g.field_kind = kind
        return g
    q0 = kind.value(f["q"], m)
    geo0 = geo_at(f["u"])
    geo_e = geo_at(f["u"] + eps * W)

    def transported(name):
        if name == "material":
            return q0
        if name == "jaumann":
            pair = ("upper", "lower") if kind.order == 1 else ("upper-upper", "lower-lower")
            return 0.5 * (transported(pair[0]) + transported(pair[1]))
        c, _ = _proxy_transport(f["u"], q0, name, kind.order)
        _, back = _proxy_transport(f["u"] + eps * W, q0, name, kind.order)
        return back(c)
    lhs = ufl.diff(energy.density(geo_e, transported(gauge)) * geo_e.area_density, eps)
    fam = kind.family
    Psi_q = fam.GAUGES[gauge].apply(geo0.G(W), q0)
    partial_X = ufl.diff(energy.density(geo_e, q0) * geo_e.area_density, eps)
    rhs = partial_X
    if Psi_q is not None:
        rhs = rhs + ufl.diff(energy.density(geo0, q0 + eps * Psi_q) * geo0.area_density, eps)
    L = _assemble(lhs * geo0.dx, comm)
    R = _assemble(rhs * geo0.dx, comm)
    return abs(L - R) / max(abs(L), abs(R), 1e-300)


# -- a short run -------------------------------------------------------------------------------
def short_run(scene, overrides=(), steps: int = 5, comm=None, out=None) -> dict:
    """Run a scene (a path or a validated run.scene.Scene) for ``steps`` accepted steps with output
    off, in a temporary folder; returns {"rows": energy.csv rows, "law": the run's energy-law
    check (worst_rate_mismatch, energy_balance_error), "status", "problem"}."""
    from mpi4py import MPI
    from run import scene as scene_mod
    from run.driver.run import Run
    comm = comm or MPI.COMM_WORLD
    sc = scene if isinstance(scene, scene_mod.Scene) else scene_mod.load(scene, list(overrides))
    sc = sc.with_changes({"limits": {"max_steps": steps},
                          "output": {"vtk": False, "plots": False, "progress": 1e9}})
    tmp = None
    if out is None:
        tmp = tempfile.mkdtemp(prefix="gaugeflow-check-") if comm.rank == 0 else None
        out = Path(comm.bcast(tmp, root=0))
    run = Run(sc, Path(out), comm, echo=lambda *a, **k: None)
    status = "completed"
    try:
        run.execute()
    except Exception as e:     # a stop (max-steps is the expected one) is a result here
        kind = getattr(e, "kind", None)
        if kind is None:
            raise
        status = kind
    law = run.energy_law_check()
    return {"rows": list(run.log.rows) if run.log else [], "law": law, "status": status,
            "problem": run.problem, "out": out}


# -- the residual against its Jacobian ------------------------------------------------------------
def residual_jacobian_remainders(problem, hs, shift: float = 7.0, seed: int | None = None):
    """|F(y + h d, ydot + shift h d) - F(y, ydot) - h J d| for the steps ``hs``, with J =
    dF/dy + shift dF/dydot the compiled (exact) Jacobian TS assembles, at the problem's state
    with a generic rate ydot (so the Phi terms are active) and a generic direction d (seeded by
    ``seed``, default 1 + rank). O(h^2) iff J is the derivative of F; y and ydot are restored."""
    from mpi4py import MPI
    from petsc4py import PETSc
    from dolfinx import fem
    import dolfinx.fem.petsc as fem_petsc
    from run.process import compat
    p = problem
    rng = np.random.default_rng(1 + MPI.COMM_WORLD.rank if seed is None else seed)
    p.ydot.x.array[:] = 0.3 * rng.standard_normal(p.ydot.x.array.size)
    p.ydot.x.scatter_forward()
    d = fem.Function(p.W)
    d.x.array[:] = rng.standard_normal(d.x.array.size)
    d.x.scatter_forward()
    p.shift.value = shift
    F = fem_petsc.create_vector(p._F)

    def residual():
        with F.localForm() as f:
            f.set(0.0)
        fem_petsc.assemble_vector(F, p._F)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return F.copy()
    J = fem_petsc.assemble_matrix(p._J)
    J.assemble()
    Jd = J.createVecLeft()
    J.mult(compat.petsc_vec(d), Jd)
    F0 = residual()
    y0, yd0 = p.y.x.array.copy(), p.ydot.x.array.copy()
    out = []
    for h in hs:
        p.y.x.array[:] = y0 + h * d.x.array
        p.ydot.x.array[:] = yd0 + shift * h * d.x.array
        r = residual()
        r.axpy(-1.0, F0)
        r.axpy(-h, Jd)
        out.append(r.norm())
    p.y.x.array[:], p.ydot.x.array[:] = y0, yd0
    return out
