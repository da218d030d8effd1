"""The blocks of a gradient-flow state: access by name, setting them from the scene's data,
the consistent algebraic blocks (mass solves), and gathering the surface for output. A mixin
of run.problem.GradientFlow (which owns the spaces, maps and compiled forms it uses)."""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc

from run.process import compat
from run.process import petsc_options as petsc_options_mod
from run.solvers.linear import DIFFERENTIAL


class BlockAccess:
    """Block access, projections and mass solves of GradientFlow."""

    # -- block access -------------------------------------------------------------------------
    def has(self, name: str) -> bool:
        return name in self.maps

    def block(self, name: str) -> np.ndarray:
        """Local (owned + ghost) values of one block, shape (nnodes, k) (k = m except for
        the field of a scalar or 2-tensor kind)."""
        return self.y.x.array[self.maps[name]].reshape(-1, self.sizes[name])

    def owned_entries(self, differential: bool) -> np.ndarray:
        """Sorted local indices of the owned entries of y in the differential blocks (u, q)
        or in the algebraic ones (mu, auxiliary); empty if the problem has none."""
        n_owned = compat.petsc_vec(self.y).getLocalSize()
        parts = [idx[idx < n_owned] for name, idx in self.maps.items()
                 if (name in DIFFERENTIAL) == differential]
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)

    def field_cartesian(self, name: str = "q") -> np.ndarray:
        """Nodal Cartesian values of the field (or mu): (n,), (n, m) or (n, m, m)."""
        return self.kind.to_cartesian(self.block(name), self.m)

    def nodal_normals(self):
        """Unit normals at the nodes of the fields' tangent space (None on flat scenes)."""
        if self.geo.codim == 0 or ("nh" not in self.names and self.geo.n_field is None):
            return None     # flat in-plane scenes; a scalar field needs no tangent space
        n = self.dof_values("nh") if "nh" in self.names else \
            self.dof_values(None, self.geo.n_field)
        return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]

    def set_field_from_points(self, fn, ncomp: int, director=False) -> float:
        """Set q from ``fn(points) -> (npts, ncomp)`` Cartesian values (or, with
        ``director``, m director components and the order S), projected onto the kind's
        tangential fields at the nodes (kind.from_cartesian); returns the periodicity
        mismatch."""
        V = compat.function_space(self.mesh, compat.element(self.mesh, "Lagrange", self.degree,
                                                            shape=(ncomp,)))
        tmp = fem.Function(V)
        mismatch = self.surface.interpolate(tmp, fn)
        vals = tmp.x.array.reshape(-1, ncomp)
        normals = self.nodal_normals()
        m = self.m
        if director:
            from forms.fields import qtensor_from_director
            T = qtensor_from_director(vals[:, :m], vals[:, m], normals)
        elif self.kind.order == 2:
            T = vals.reshape(-1, m, m)
        elif self.kind.order == 0:
            T = vals[:, 0]
        else:
            T = vals
        self.set_block("q", self.kind.from_cartesian(T, normals))
        return mismatch

    def set_block(self, name: str, values: np.ndarray):
        self.y.x.array[self.maps[name]] = np.asarray(values).reshape(-1)
        self.y.x.scatter_forward()

    def set_block_from_points(self, name: str, fn) -> float:
        """Set a block from ``fn(points) -> (npts, m)`` at the reference coordinates of the
        dof points (see the surface's interpolate); returns the periodicity mismatch."""
        tmp = fem.Function(self.Vc)
        mismatch = self.surface.interpolate(tmp, fn)
        self.set_block(name, tmp.x.array.reshape(-1, self.m))
        return mismatch

    def dof_values(self, name: str, ufl_expr=None) -> np.ndarray:
        """Local values (nnodes, m) of a block, or of a UFL vector interpolated into Vc."""
        if ufl_expr is None:
            return self.block(name)
        f = fem.Function(self.Vc)
        f.interpolate(compat.expression(ufl_expr, compat.interpolation_points(self.Vc)))
        return f.x.array.reshape(-1, self.m)

    def cell_values(self):
        """Owned cells' reference dof points and block values (for the flat output)."""
        pts = self.surface.flat_points(self.Vc)[: len(self._cells)]
        nodes = np.array([compat.cell_dofs(self.Vc, c) for c in self._cells])
        data = {n: self.block(n)[nodes] for n in self.names if n in ("u", "q", "mu")}
        return pts, data

    # -- consistent algebraic blocks, semi-discrete velocity ---------------------------------
    def _make_mass_ksp(self):
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(self.prefix + "mass_")
        # Conjugate gradients with Jacobi: a mass matrix scaled by its diagonal has a condition
        # number bounded independently of h and of the cells' sizes and shapes (Wathen 1987),
        # so CG converges in a mesh-independent number of iterations; an LU of the (moving,
        # re-assembled) mass matrix in every measurement cost 2.2 s per step at 200 x 200
        # cells (docs/performance.md). -gf_mass_ksp_type preonly -gf_mass_pc_type lu restores
        # the direct solve.
        mass_opts = {"ksp_type": "cg", "pc_type": "jacobi", "ksp_rtol": 1e-13,
                     "ksp_atol": 1e-300, "ksp_max_it": 2000}
        names = petsc_options_mod.set_defaults(self.prefix + "mass_", mass_opts)
        try:
            ksp.setFromOptions()
        finally:
            petsc_options_mod.clear(names)
        return ksp

    def _mass_solve(self, L, out: fem.Function, mass=None, mat=None, bvec=None):
        mass = mass or self._mass
        mat = mat or self._Mmat
        bvec = bvec or self._bvec
        mat.zeroEntries()
        fem_petsc.assemble_matrix(mat, mass)
        mat.assemble()
        with bvec.localForm() as b:
            b.set(0.0)
        fem_petsc.assemble_vector(bvec, L)
        bvec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        # one KSP per matrix size (the field's block space may differ from the m-vector one:
        # PETSc does not let a KSP change sizes)
        size = mat.getSize()
        if size not in self._mass_ksps:
            self._mass_ksps[size] = self._mass_ksp if not self._mass_ksps \
                else self._make_mass_ksp()
        ksp = self._mass_ksps[size]
        ksp.setOperators(mat)
        x = compat.petsc_vec(out)
        ksp.solve(bvec, x)
        if ksp.getConvergedReason() < 0 and ksp.getType() != "preonly":
            # (a degenerate mesh: take the direct solve for this and every later one)
            ksp.setType("preonly")
            ksp.getPC().setType("lu")
            if petsc_options_mod.lu_solver_type():
                ksp.getPC().setFactorSolverType(petsc_options_mod.lu_solver_type())
            ksp.solve(bvec, x)
        out.x.scatter_forward()

    def _project_block(self, name: str, rhs: str):
        tmp = fem.Function(self.Vc)
        self._mass_solve(self._forms[rhs], tmp)
        self.set_block(name, tmp.x.array.reshape(-1, self.m))

    def project_normal(self):
        """n_h := L2 projection of the cell normal (its algebraic equation)."""
        if "nh" in self.names:
            self._project_block("nh", "rhs_nh")

    def consistent_start(self):
        """Solve the algebraic equations at t = 0 (a consistent DAE start): the normal field
        and mean-curvature vector from the surface, mu = projection of dE/dq, the normal
        projection's multiplier from dE/dn_h."""
        self.project_normal()
        if "H" in self.names:
            self._project_block("H", "rhs_H")
        if "q" in self.names:
            self.project_mu()
        if "Ln" in self.names:
            self.set_block("Ln", np.zeros_like(self.block("Ln")))
            self._project_block("Ln", "rhs_Ln")

    def project_mu(self):
        """mu := L2 projection of dE/dq (F_mu = 0) in the kind's inner product."""
        tmp = fem.Function(self.Vf)
        self._mass_solve(self._L_mu, tmp, self._forms["mass_f"], self._Mfmat, self._bvec_f)
        self.set_block("mu", tmp.x.array.reshape(-1, self.sizes["mu"]))

    def tangential_projection(self, name: str = "q"):
        """Project a block onto the fields' tangent space at its nodes, (I - n^ n^) v with n^
        the nodal normal field (the initial field must be tangential)."""
        if self.geo.codim == 0:
            return
        self.set_block(name, self.kind.from_cartesian(self.field_cartesian(name),
                                                      self.nodal_normals()))

    # -- output of curved surfaces ---------------------------------------------------------------
    def normal_and_curvature(self):
        """Nodal unit normal and mean curvature H = -H_v . n (local arrays, for output)."""
        tmp = fem.Function(self.Vc)
        if "nh" in self.names:
            n = self.block("nh").copy()
        else:
            self._mass_solve(self._forms["out_n"], tmp)
            n = tmp.x.array.reshape(-1, 3).copy()
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        if "H" in self.names:
            Hv = self.block("H")
        else:
            self._mass_solve(self._forms["out_H"], tmp)
            Hv = tmp.x.array.reshape(-1, 3)
        return n, -np.einsum("ij,ij->i", Hv, n)

    def _global_nodes(self):
        """(global node index of each local node, owned count, global count) of Vc."""
        im = self.Vc.dofmap.index_map
        n_local = im.size_local + im.num_ghosts
        glob = np.asarray(im.local_to_global(np.arange(n_local, dtype=np.int32)))
        return glob, im.size_local, im.size_global

    def gather_surface(self, extra: dict | None = None):
        """Collective: on rank 0, the reference node positions Y (N, 3), the triangles (global
        node indices, DOLFINx's node order per cell) and the nodal values of every block and
        of ``extra`` ({name: local array (nnodes, k)}); None elsewhere."""
        glob, owned, N = self._global_nodes()
        Y = self.Vc.tabulate_dof_coordinates()[:owned, :3]
        vals = {n: self.block(n)[:owned] for n in self.names}
        for k, v in (extra or {}).items():
            vals[k] = np.asarray(v)[:owned]
        cells = np.array([glob[compat.cell_dofs(self.Vc, c)] for c in self._cells])
        data = self.comm.gather((glob[:owned], Y, vals, cells), root=0)
        if self.comm.rank != 0:
            return None
        out = {"Y": np.zeros((N, 3)), "cells": np.concatenate([d[3] for d in data])}
        for idx, Yr, _, _ in data:
            out["Y"][idx] = Yr
        for k in data[0][2]:
            shape = data[0][2][k].shape[1:]
            arr = np.zeros((N,) + shape)
            for idx, _, vr, _ in data:
                arr[idx] = vr[k]
            out[k] = arr
        return out
