"""From a validated scene to a discrete problem with its initial state: the surface (from the
surface registry), the energy (only terms with a coefficient), the gauge and time derivative
(from the gauge registry), the unknowns, and u0, q0, mu0."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from forms.energies import DoubleWell, FrankOseenElastic
from gauges.vector import GAUGES, TIME_DERIVATIVES
from . import surfaces
from .errors import InputError
from .expr import Expression
from .problem import GradientFlow
from .tomltext import show


def build_energy(scene: dict, mesh):
    """The total energy of the scene, its coefficients as Constants of the mesh (changing K
    or omega does not recompile the forms)."""
    from dolfinx import fem
    from petsc4py import PETSc
    e = scene["energy"]
    c = {k: fem.Constant(mesh, PETSc.ScalarType(e[k])) for k in ("K", "omega")}
    return FrankOseenElastic(c["K"]) + DoubleWell(c["omega"])


def build_problem(scene: dict, comm=MPI.COMM_WORLD, petsc_prefix: str = "gf_"):
    s, d, f = scene["surface"], scene["discretization"], scene["flow"]
    surface = surfaces.SURFACES[s["kind"]].build(comm, scene)
    energy = build_energy(scene, surface.mesh)
    qdeg = d["quadrature_degree"] or 2 * d["degree"] + 2
    return GradientFlow(surface, energy, GAUGES[f["gauge"]],
                        TIME_DERIVATIVES[f["time_derivative"]], d["degree"], qdeg,
                        f["mobility"], petsc_options=scene.get("petsc"), prefix=petsc_prefix,
                        reuse_preconditioner=scene["solver"]["reuse_preconditioner"])


def set_initial_state(problem: GradientFlow, scene: dict):
    """u0, q0 from the scene's expressions, mu0 = projection of dE/dq (a consistent DAE
    start). Non-periodic, non-finite or tangling initial data are InputErrors."""
    Lx, Ly = scene["surface"]["size"]
    for block, key in (("u", ("surface", "displacement")), ("q", ("field", "initial"))):
        given = scene[key[0]][key[1]]
        exprs = [Expression(e) for e in given]

        def fn(p, exprs=exprs):
            return np.column_stack([e(p[:, 0], p[:, 1], Lx, Ly) for e in exprs])

        name = ".".join(key)
        with np.errstate(all="ignore"):   # non-finite values are reported below, in words
            mismatch = problem.set_block_from_points(block, fn)
        if not problem.finite():
            raise InputError(f"{name} = {show(given)} evaluates to NaN or inf on the mesh")
        scale = max(1.0, float(problem.comm.allreduce(
            np.max(np.abs(problem.block(block)), initial=0.0), op=MPI.MAX)))
        if mismatch > 1e-9 * scale:
            raise InputError(f"{name} = {show(given)} is not periodic on the "
                             f"{Lx:g} x {Ly:g} rectangle (values differ by {mismatch:.3g} "
                             "across the identified sides)")
    omin, where = problem.orientation_min()
    if omin <= 0:
        raise InputError(f"surface.displacement folds the initial surface: det(dX/dY) = "
                         f"{omin:.3g} near (y1, y2) = ({where[0]:.3g}, {where[1]:.3g})")
    problem.project_mu()
