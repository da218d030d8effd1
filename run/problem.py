"""The discrete gradient-flow problem: unknowns, compiled forms, and measurements at a state.

``GradientFlow`` holds the mixed state y (the blocks the model calls for: u, q, mu and the
curvature unknowns of forms.auxiliary, one Lagrange space each) and its rate ydot, the
residual F(y, ydot) of forms.flow with its Jacobian, the global constraints (forms.constraints),
and the forms that measure a state: the energy terms, area and volume, the semi-discrete energy
law (eq:dissipation), the oriented area ratio, the smallest mesh angle. Time stepping is
run.stepper's business, output is run.writers'.
"""
from __future__ import annotations

import time

import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc

from forms import flow as flow_forms_mod
from forms.constraints import reduced_volume
from forms.variations import partial
from . import compat
from . import petsc_options as petsc_options_mod
from .errors import RunStopped


def quadrature_points(mesh, degree: int) -> np.ndarray:
    import basix
    cell = {1: basix.CellType.interval, 2: basix.CellType.triangle}[mesh.topology.dim]
    pts, _ = basix.make_quadrature(cell, degree)
    return pts


class GradientFlow:
    """Spaces, forms and measurements of one gradient-flow problem."""

    def __init__(self, surface, model, degree: int, quadrature_degree: int, mobility: float,
                 petsc_options: dict | None = None, prefix: str = petsc_options_mod.PREFIX,
                 reuse_preconditioner: int = 5, constraints=()):
        self.surface = surface
        self.mesh = mesh = surface.mesh
        self.comm = mesh.comm
        self.model = model
        self.energy = model.energy
        self.gauge = model.gauge
        self.time_derivative = model.time_derivative
        self.degree = degree
        self.quadrature_degree = quadrature_degree
        self.prefix = prefix
        self.constraints = list(constraints)
        # 0 = automatic: LU is cheap in 1D (plain LU, KSP preonly); in 2D the factorization
        # dominates and is reused over 5 Newton iterations (docs/performance.md)
        self.reuse = int(reuse_preconditioner) or (1 if surface.tdim == 1 else 5)
        petsc_options_mod.command_line_options()  # snapshot before any of our settings
        self.petsc_options = dict(petsc_options or {})
        m = surface.chart.m
        self.m = m
        self.block_info = model.block_list()
        # One blocked (vector) Lagrange space for the whole state: every block has the same
        # element, and a blocked space inserts element matrices by node blocks, several times
        # faster than a mixed element of the same blocks (the Jacobian's insertion dominated
        # the assembly of the curved flows).
        self.bs = sum(k for _, k, _ in self.block_info)
        self.W = compat.function_space(mesh, compat.element(mesh, "Lagrange", degree,
                                                            shape=(self.bs,)))
        self.y = fem.Function(self.W, name="y")
        self.ydot = fem.Function(self.W, name="ydot")
        v = ufl.TestFunction(self.W)
        dy = ufl.TrialFunction(self.W)
        self.mobility_value = float(mobility)
        self.lam = fem.Constant(mesh, PETSc.ScalarType(mobility))

        # the state at the last preconditioner assembly (solver.preconditioner =
        # geometry-frozen: forms.flow.preconditioner_rows)
        self.y_frozen = fem.Function(self.W, name="y_frozen")
        self.flow = flow_forms_mod.flow_forms(mesh, surface.chart, model, self.y, self.ydot, v,
                                              self.lam, quadrature_degree,
                                              y_frozen=self.y_frozen)
        self.geo = self.flow.geo
        self.names = self.flow.blocks.names
        self.shift = fem.Constant(mesh, PETSc.ScalarType(1.0))
        F = self.flow.F
        # global constraints: c_i dQ_i/dX[W] with c_i = k_i (Q_i - Q0_i)/Q0_i refreshed from
        # the state before each assembly (run.stepper); the Jacobian's rank-one part is
        # applied matrix-free
        self.c = [fem.Constant(mesh, PETSc.ScalarType(0.0)) for _ in self.constraints]
        self._Q_forms = [cst.form(self.geo) for cst in self.constraints]
        # dQ_i/dX[W] in the u-block of the state's test function (also the rank-one vectors
        # of run.stepper)
        self.dQ_forms = [partial(Q, self.y, self.flow.blocks, u=self.flow.blocks.split(v)["u"])
                         for Q in self._Q_forms]
        by_block = dict(self.flow.by_block)
        pc_rows = dict(self.flow.by_block_pc) if self.flow.by_block_pc else None
        for c, dQ in zip(self.c, self.dQ_forms):
            F = F + self.lam * c * dQ
            by_block["u"] = by_block["u"] + self.lam * c * dQ
            if pc_rows is not None:
                pc_rows["u"] = pc_rows["u"] + self.lam * c * dQ
        #: the compiled Jacobian is exact, or the geometry-frozen preconditioner (only for a
        #: matrix-free Newton operator, run.stepper)
        self.exact_jacobian = pc_rows is None
        self.F_form = F
        if self.geo.codim == 0:
            J = [ufl.derivative(F, self.y, dy) + self.shift * ufl.derivative(F, self.ydot, dy)]
        else:
            J = self._jacobian_blocks(by_block if pc_rows is None else pc_rows, dy)

        # Collapsed block spaces (every block has the same element) and their maps into y.
        # The space of one block (m components) and, per block, the indices of its entries
        # in y: node-major, node n's block at n*bs + offset. Both spaces number the nodes
        # alike (same mesh, same scalar element), checked here.
        self.Vc = compat.function_space(mesh, compat.element(mesh, "Lagrange", degree,
                                                             shape=(m,)))
        xW, xV = self.W.tabulate_dof_coordinates(), self.Vc.tabulate_dof_coordinates()
        if xW.shape != xV.shape or not np.allclose(xW, xV, rtol=0, atol=1e-12):
            raise RuntimeError("the block space and the state space number nodes differently")
        nodes = np.arange(len(xV))[:, None]
        self.maps = {}
        self.sizes = dict(self.flow.blocks.sizes)
        for name in self.names:
            off = self.flow.blocks.offsets[name]
            k = self.sizes[name]
            self.maps[name] = (nodes * self.bs + off + np.arange(k)[None, :]).reshape(-1)
        has_u, has_q = "u" in self.names, "q" in self.names
        # the field's own block space (k components of its kind, forms.fields) and its
        # mass matrix <kind(z), kind(w)> (the Riesz map of mu), where k differs from m
        self.kind = model.kind
        kf = self.sizes.get("q", m)
        self.Vf = self.Vc if kf == m else compat.function_space(
            mesh, compat.element(mesh, "Lagrange", degree, shape=(kf,)))
        wf, zf = ufl.TestFunction(self.Vf), ufl.TrialFunction(self.Vf)
        self.V = fem.Function(self.Vc, name="V") if has_u else None   # surface velocity
        self.ndot = fem.Function(self.Vc, name="ndot") if "nh" in self.names else None
        w = ufl.TestFunction(self.Vc)
        z = ufl.TrialFunction(self.Vc)
        mass = ufl.inner(z, w) * self.geo.dA
        forms = {"F": F, "mass": mass}
        if has_u:
            L_V = flow_forms_mod.velocity_functional(self.flow, w, self.lam, self.y)
            for c, Q in zip(self.c, self._Q_forms):
                L_V = L_V - self.lam * c * partial(Q, self.y, self.flow.blocks, u=w)
            forms["L_V"] = L_V
            if model.motion == "normal":
                forms["mass_V"] = flow_forms_mod.metric(model, self.geo, z, w) * self.geo.dA
        if has_q:
            forms["L_mu"] = partial(self.flow.lagrangian, self.y, self.flow.blocks, q=wf)
            forms["mass_f"] = ufl.inner(self.kind.value(zf, m), self.kind.value(wf, m)) \
                * self.geo.dA
        self._aux_forms(forms, w, z)
        rates = flow_forms_mod.energy_rate_terms(self.flow, self.V, self.ndot)

        t0 = time.perf_counter()
        self._F = compat.compile_form(forms.pop("F"))
        self._J_parts = [compat.compile_form(a) for a in J]
        self._J = self._J_parts[0] if len(self._J_parts) == 1 else None
        self._E_terms = {k: compat.compile_form(a) for k, a in self.flow.energy_terms.items()}
        self._forms = {k: compat.compile_form(a) for k, a in forms.items()}
        self._mass = self._forms["mass"]
        self._L_V = self._forms.get("L_V")
        self._L_mu = self._forms.get("L_mu")
        self._rates = {k: compat.compile_form(a) for k, a in rates.items() if a is not None}
        self._Q = [compat.compile_form(Q) for Q in self._Q_forms]
        self._area = compat.compile_form(1.0 * self.geo.dA) if m == 3 else None
        self._volume = compat.compile_form(self.geo.vector_integral(self.geo.X / 3.0)) \
            if m == 3 and surface.tdim == 2 and self.geo.codim == 1 else None
        self._orient = compat.expression(self.geo.orientation,
                                         quadrature_points(mesh, quadrature_degree)) \
            if has_u else None
        self._vertices = compat.expression(self.geo.X, np.array(
            [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])) if m == 3 and surface.tdim == 2 else None
        self.compile_time = time.perf_counter() - t0

        self._cells = np.arange(compat.num_cells_local(mesh), dtype=np.int32)
        self._Mmat = fem_petsc.create_matrix(self._mass)
        self._MVmat = fem_petsc.create_matrix(self._forms["mass_V"]) \
            if "mass_V" in self._forms else None
        self._Mfmat = fem_petsc.create_matrix(self._forms["mass_f"]) \
            if "mass_f" in self._forms else None
        self._bvec_f_fn = fem.Function(self.Vf) if has_q and kf != m else None
        self._bvec_f = compat.petsc_vec(self._bvec_f_fn) if has_q and kf != m else None
        # right-hand sides of the m-vector block space and of the field's space
        self._bvec_fn = fem.Function(self.Vc)
        self._bvec = compat.petsc_vec(self._bvec_fn)
        self._mass_ksp = self._make_mass_ksp()
        self._mass_ksps = {}

    def _jacobian_blocks(self, by_block: dict, dy) -> list:
        """dF_i/dy + shift dF_i/dydot for every block row i: one kernel per row instead of
        one for the whole mixed Jacobian, which for the full Frank-Oseen-Helfrich flow is C
        code the compiler needs many minutes for. (One kernel per block pair compiles
        fastest but assembles slowest: each pass inserts the whole mixed element matrix.)"""
        from ufl.algorithms import expand_derivatives
        out = []
        for Fi in by_block.values():
            Ji = expand_derivatives(ufl.derivative(Fi, self.y, dy)
                                    + self.shift * ufl.derivative(Fi, self.ydot, dy))
            if Ji.integrals():
                out.append(Ji)
        return out

    def assemble_jacobian(self, A):
        """A := dF/dy + shift dF/dydot at the state (A's entries are replaced); with the
        geometry-frozen preconditioner, that of its rows at the current state."""
        if not self.exact_jacobian:
            self.y_frozen.x.array[:] = self.y.x.array
            self.y_frozen.x.scatter_forward()
        A.zeroEntries()
        for a in self._J_parts:
            fem_petsc.assemble_matrix(A, a)
        A.assemble()

    def create_jacobian(self):
        return fem_petsc.create_matrix(self._J_parts[0])

    def _aux_forms(self, forms, w, z):
        """Right-hand sides that set the auxiliary blocks consistently at t = 0 (and the
        normal field's rate for the energy law)."""
        geo, parts, blocks = self.geo, self.flow.parts, self.flow.blocks
        if "nh" in self.names:
            forms["rhs_nh"] = geo.vector_integral(w)
            # L_n = -Riesz(dE/dn_h): from dL/dn_h[z] = dE/dn_h[z] + <L_n, z> = 0 with L_n = 0
            forms["rhs_Ln"] = -partial(self.flow.lagrangian, self.y, blocks, nh=w)
            if "u" in self.names:
                # d/dt <n_h - n(u), w>_{dA(u)} = 0: <ndot, w> = -d/du <n_h - n, w>[V] (n_h fixed)
                res = ufl.inner(parts["nh"], w) * geo.dA - geo.vector_integral(w)
                dv = self.flow.blocks.embed(u=self.V)
                forms["rhs_ndot"] = -ufl.derivative(res, self.y, dv)
        lb = -ufl.tr(geo.g_inv * geo.X_xi.T * geo.d_xi(w)) * geo.dA   # <Delta_S X, w>
        if "H" in self.names:
            forms["rhs_H"] = lb
        if self.m == 3 and self.surface.tdim == 2:
            # for the output: the nodal normal and mean curvature of any curved surface
            forms["out_n"] = geo.vector_integral(w)
            forms["out_H"] = lb

    # -- unknowns and terms, for the start-up report and summary.json -------------------------
    def describe(self) -> dict:
        ndofs = self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs
        return {
            "unknowns": [f"{n}: P{self.degree}^{k} ({d})" for n, k, d in self.block_info],
            "dofs": int(ndofs),
            "active_terms": list(self.flow.active) + [
                f"constraint {c.quantity}: k/2 (Q - Q0)^2/Q0, k = s E0/Q0, s = "
                f"{c.stiffness:g} (penalty)" for c in self.constraints],
            "energy_terms": self.energy.describe(),
        }

    # -- block access -------------------------------------------------------------------------
    def has(self, name: str) -> bool:
        return name in self.maps

    def block(self, name: str) -> np.ndarray:
        """Local (owned + ghost) values of one block, shape (nnodes, k) (k = m except for
        the field of a scalar or 2-tensor kind)."""
        return self.y.x.array[self.maps[name]].reshape(-1, self.sizes[name])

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
        mass_opts = {"ksp_type": "preonly", "pc_type": "lu"}
        if petsc_options_mod.lu_solver_type():
            mass_opts["pc_factor_mat_solver_type"] = petsc_options_mod.lu_solver_type()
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

    # -- measurements at the current state -----------------------------------------------------
    def _scalar(self, a) -> float:
        return self.comm.allreduce(fem.assemble_scalar(a), op=MPI.SUM)

    def quantities(self) -> list[float]:
        """The constrained quantities Q_i at the state."""
        return [self._scalar(Q) for Q in self._Q]

    def update_constraints(self):
        """c_i = k_i (Q_i - Q0_i)/Q0_i at the state (before assembling F or J)."""
        if not self.constraints:
            return []
        Qs = self.quantities()
        for cst, c, Q in zip(self.constraints, self.c, Qs):
            c.value = cst.multiplier(Q)
        return Qs

    def set_constraint_targets(self):
        """Q0 and the penalty moduli from the initial state (forms.constraints)."""
        if not self.constraints:
            return
        E_ref = sum(self._scalar(a) for a in self._E_terms.values())
        for cst, Q in zip(self.constraints, self.quantities()):
            cst.calibrate(Q, E_ref)

    def energies(self) -> dict:
        out = {k: self._scalar(a) for k, a in self._E_terms.items()}
        for cst, Q in zip(self.constraints, self.quantities()):
            out[cst.name] = cst.value(Q)
        out["energy"] = sum(out.values())
        return out

    def geometry_measures(self) -> dict:
        """Area, enclosed volume, reduced volume, constraint multipliers and drifts, and the
        smallest mesh angle (curved surfaces; empty on flat ones)."""
        out = {}
        if self._area is None:
            return out
        A = self._scalar(self._area)
        out["area"] = A
        if self._volume is not None:
            Vol = self._scalar(self._volume)
            out["volume"] = Vol
            out["reduced_volume"] = reduced_volume(A, Vol) if A > 0 else float("nan")
        for cst, Q in zip(self.constraints, self.quantities()):
            out[f"{cst.quantity}_multiplier"] = cst.multiplier(Q)
            out[f"{cst.quantity}_drift"] = (Q - cst.target) / cst.target
        out["min_angle_deg"] = self.min_angle()
        return out

    def min_angle(self, where: bool = False):
        """Smallest interior angle (degrees) of the current mesh's vertex triangles; with
        ``where``, also the reference position (x, y, z) of that triangle's first node."""
        x = np.asarray(compat.eval_expression(self._vertices, self.mesh, self._cells))
        x = x.reshape(len(self._cells), 3, 3)
        worst, at = 180.0, (np.nan, np.nan, np.nan)
        if len(x):
            ang = []
            for i in range(3):
                a = x[:, (i + 1) % 3] - x[:, i]
                b = x[:, (i + 2) % 3] - x[:, i]
                c = np.einsum("ij,ij->i", a, b) / np.maximum(
                    np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
                ang.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
            per_cell = np.min(ang, axis=0)
            k = int(np.argmin(per_cell))
            worst, at = float(per_cell[k]), tuple(float(v) for v in self.surface.Y0[k])
        if not where:
            return self.comm.allreduce(worst, op=MPI.MIN)
        best = self.comm.allreduce((worst, self.comm.rank), op=MPI.MIN)
        return best[0], self.comm.bcast(at, root=best[1])

    def velocity(self):
        """V = -lambda grad_L2 E at the state (a mass solve in the flow's metric)."""
        if self.V is None:
            return None
        self.update_constraints()
        if self._MVmat is not None:
            self._mass_solve(self._L_V, self.V, self._forms["mass_V"], self._MVmat)
        else:
            self._mass_solve(self._L_V, self.V)
        if self.ndot is not None:
            self._mass_solve(self._forms["rhs_ndot"], self.ndot)
        return self.V

    def energy_law(self) -> dict:
        """Semi-discrete energy law at the state (eq:dissipation):
        dissipation = <V, V>_M/lambda + lambda ||P_h mu||^2 and
        rate_predicted = -dissipation + <mu, (Phi - Psi)[V] q> + tangency defect,
        with V = -lambda dE/dX."""
        self.velocity()
        lam = self.mobility_value
        V2 = self._scalar(self._rates["V2"]) if "V2" in self._rates else 0.0
        mu2 = self._scalar(self._rates["mu2"]) if "mu2" in self._rates else 0.0
        extra = self._scalar(self._rates["extra"]) if "extra" in self._rates else 0.0
        tang = self._scalar(self._rates["tangency"]) if "tangency" in self._rates else 0.0
        diss = V2 / lam + lam * mu2
        out = {"dissipation": diss, "gauge_rate": extra, "rate_predicted": -diss + extra + tang}
        if "tangency" in self._rates:
            out["tangency_rate"] = tang
        return out

    def orientation_min(self):
        """(min over local quadrature points of the oriented area ratio, where) globally."""
        if self._orient is None:
            return (1.0, tuple(np.full(self.m, np.nan)))
        vals = compat.eval_expression(self._orient, self.mesh, self._cells)
        vals = np.asarray(vals).reshape(len(self._cells), -1)
        if vals.size:
            c = int(np.argmin(vals.min(axis=1)))
            local = (float(vals[c].min()), tuple(self.surface.Y0[c]))
        else:
            local = (np.inf, tuple(np.full(self.m, np.nan)))
        allv = self.comm.allgather(local)
        return min(allv, key=lambda p: p[0])

    def ranges(self) -> dict:
        """Global [min, max] of the displacement components f^i and of |q|."""
        out = {}
        if "u" in self.names:
            u = self.block("u")
            for i in range(self.m):
                lo = self.comm.allreduce(float(u[:, i].min(initial=np.inf)), op=MPI.MIN)
                hi = self.comm.allreduce(float(u[:, i].max(initial=-np.inf)), op=MPI.MAX)
                out[f"f{i + 1}_range"] = [lo, hi]
        if "q" in self.names:
            qc = self.field_cartesian("q")
            ql = np.sqrt(np.sum(qc.reshape(len(qc), -1) ** 2, axis=1))
            out["q_length_range"] = [
                self.comm.allreduce(float(ql.min(initial=np.inf)), op=MPI.MIN),
                self.comm.allreduce(float(ql.max(initial=-np.inf)), op=MPI.MAX)]
        return out

    def finite(self) -> bool:
        ok = bool(np.all(np.isfinite(self.y.x.array)))
        return self.comm.allreduce(ok, op=MPI.LAND)

    def check_state(self, t: float, tangle_tol: float):
        """Raise RunStopped if the state is not finite or (nearly) folded; returns the
        smallest oriented area ratio."""
        if not self.finite():
            raise RunStopped("nan", f"the state contains NaN/inf at t={t:.6g}; the last "
                             "finite state is kept in the output", t)
        omin, where = self.orientation_min()
        if omin <= tangle_tol:
            at = ", ".join(f"{w:.3g}" for w in where)
            coords = "(y1, y2)" if len(where) == 2 else "(x, y, z)"
            if "q" in self.names:
                why = ("the total-Lagrangian mesh tangles here (physical material folding of "
                       "this gauge/time-derivative model, see README)")
            else:
                # no field: a geometric flow that shrinks the surface (MCF near extinction)
                # or compresses its parameterization
                why = (f"the surface has shrunk or its cells are compressed {1 / omin:.0f}:1 "
                       "here (a geometric flow near extinction, or tangential compression "
                       "of the mesh); lower output.tangle_tol to go further")
            raise RunStopped(
                "tangled",
                f"the surface parameterization {'folds' if 'q' in self.names else 'degenerates'}"
                f" at t={t:.6g}: the oriented area ratio det(dX/dY) reached {omin:.3g} <= "
                f"{tangle_tol:g} near {coords}=({at}); " + why, t)
        return omin
