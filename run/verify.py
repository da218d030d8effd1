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
        from dolfinx import mesh as dmesh
        from forms.geometry import Chart
        self.mesh = dmesh.create_unit_square(comm, 6, 6)
        self.chart = Chart.of_mesh(self.mesh, 2)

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


def taylor_remainders(term, block: str = "q", field_kind: str = "vector",
                      surface: str = "sphere", degree: int = 1, h0: float = 2e-3,
                      levels: int = 4, comm=None):
    """(dE[d], first-order remainders |E(f+hd) - E(f)|, second-order remainders
    |E(f+hd) - E(f) - h dE[d]|) of an energy term (an EnergyTerm or Energy) in one block."""
    from mpi4py import MPI
    from forms.fields import KINDS
    from forms.verification import derivative_forms, state_geometry
    comm = comm or MPI.COMM_WORLD
    S = _surface(surface, comm)
    f, d = generic_state(S, field_kind, degree)
    kind = KINDS[field_kind]
    E, dE_form = derivative_forms(term, state_geometry(S, f, kind), kind.value(f["q"], S.chart.m),
                                  f[block], d[block])
    dE = _assemble(dE_form, comm)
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
def gauge_identity(energy, field_kind: str, gauge: str, comm=None, degree: int = 2) -> float:
    r"""Relative difference between d/de E[X + eW, q[X + eW]] (q carried with fixed proxy
    components of the gauge: upper q^{ij}/q^i, lower q_{ij}/q_i, mixed q^i_j, q_i^j; Jaumann
    the average of the two fully upper/lower (tensor) or upper/lower (vector) transports;
    material: fixed Cartesian components) and dE/dX|_partial[W] + dE/dq[Psi[W] q] with the
    registry's Psi (forms.verification.gauge_identity_forms), on the flat periodic square
    (codimension 0, where every proxy is invertible): round-off for a correct registry
    entry, for any energy."""
    from mpi4py import MPI
    from dolfinx import fem
    from petsc4py import PETSc
    from forms.fields import KINDS
    from forms.verification import gauge_identity_forms
    comm = comm or MPI.COMM_WORLD
    S = _surface("square", comm)
    f, d = generic_state(S, field_kind, degree)
    eps = fem.Constant(S.mesh, PETSc.ScalarType(0.0))
    lhs, rhs = gauge_identity_forms(energy, KINDS[field_kind], gauge, S.mesh, S.chart, f["u"],
                                    f["q"], d["u"], eps, 2 * degree + 4)
    L, R = _assemble(lhs, comm), _assemble(rhs, comm)
    return abs(L - R) / max(abs(L), abs(R), 1e-300)


# -- a short run -------------------------------------------------------------------------------
def short_run(scene, overrides=(), steps: int = 5, comm=None, out=None) -> dict:
    """Run a scene (a path or a validated run.scene.Scene) for ``steps`` accepted steps with output
    off, in a temporary folder; returns {"rows": energy.csv rows, "law": the run's energy-law
    check (worst_rate_mismatch, energy_balance_error), "status", "problem"}."""
    from mpi4py import MPI
    from run import scene as scene_mod
    from run.driver.run import Run
    from run.output.energy_log import energy_law
    comm = comm or MPI.COMM_WORLD
    sc = scene if isinstance(scene, scene_mod.Scene) else scene_mod.load(scene, list(overrides))
    sc = scene_mod.with_changes(sc, {"limits": {"max_steps": steps},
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
    rows = list(run.log.rows) if run.log else []
    return {"rows": rows, "law": energy_law(rows), "status": status,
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
    F = fem_petsc.create_vector(p.F)

    def residual():
        with F.localForm() as f:
            f.set(0.0)
        fem_petsc.assemble_vector(F, p.F)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return F.copy()
    J = p.create_jacobian()
    p.assemble_jacobian(J)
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
