"""Solves with mass matrices on the moving surface: the L2 projections that set the
algebraic blocks and the Riesz maps of the semi-discrete velocity and of mu.

Conjugate gradients with Jacobi: a mass matrix scaled by its diagonal has a condition number
bounded independently of h and of the cells' sizes and shapes (Wathen 1987), so CG converges
in a mesh-independent number of iterations where an LU of the re-assembled mass matrix would
be factored at every measurement (docs/performance.md). ``-gf_mass_ksp_type preonly
-gf_mass_pc_type lu`` restores the direct solve; a CG that fails (a degenerate mesh) falls
back to it for this and every later solve.
"""
from __future__ import annotations

from petsc4py import PETSc
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc

from run.process import compat
from run.process import petsc_options

MASS_OPTIONS = {"ksp_type": "cg", "pc_type": "jacobi", "ksp_rtol": 1e-13, "ksp_atol": 1e-300,
                "ksp_max_it": 2000}


class MassSystem:
    """<z, w> on one space (a compiled bilinear form): its matrix, re-assembled at every solve
    (the surface moves), a right-hand side vector and the KSP under ``<prefix>mass_``."""

    def __init__(self, mass_form, space, comm, prefix: str):
        self.form = mass_form
        self.mat = fem_petsc.create_matrix(mass_form)
        self._rhs_fn = fem.Function(space)          # (keeps the Vec's memory alive)
        self.rhs = compat.petsc_vec(self._rhs_fn)
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setOptionsPrefix(prefix + "mass_")
        names = petsc_options.set_defaults(prefix + "mass_", MASS_OPTIONS)
        try:
            self.ksp.setFromOptions()
        finally:
            petsc_options.clear(names)

    def solve(self, L, out: fem.Function):
        """out := M^-1 L for a compiled linear form L on the same space."""
        mat, b, ksp = self.mat, self.rhs, self.ksp
        mat.zeroEntries()
        fem_petsc.assemble_matrix(mat, self.form)
        mat.assemble()
        with b.localForm() as loc:
            loc.set(0.0)
        fem_petsc.assemble_vector(b, L)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        ksp.setOperators(mat)
        x = compat.petsc_vec(out)
        ksp.solve(b, x)
        if ksp.getConvergedReason() < 0 and ksp.getType() != "preonly":
            self.use_lu()
            ksp.solve(b, x)
        out.x.scatter_forward()

    @property
    def direct(self) -> bool:
        """The solve is LU (after a failed CG, or by the options): part of a checkpoint."""
        return self.ksp.getType() == "preonly"

    def use_lu(self):
        """The direct solve, for this and every later solve."""
        ksp = self.ksp
        ksp.setType("preonly")
        ksp.getPC().setType("lu")
        if petsc_options.lu_solver_type():
            ksp.getPC().setFactorSolverType(petsc_options.lu_solver_type())
