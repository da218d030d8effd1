"""The discrete gradient-flow problem: unknowns, compiled forms, and measurements at a state.

``GradientFlow`` holds the mixed state y (the blocks the model calls for: u, q, mu and the
curvature unknowns of forms.auxiliary, one Lagrange space each) and its rate ydot, the
residual F(y, ydot) of forms.flow with its Jacobian, the global constraints (forms.constraints),
and the forms that measure a state: the energy terms, area and volume, the semi-discrete energy
law (eq:dissipation), the oriented area ratio, the smallest mesh angle. Time stepping is
run.stepper's business, output is run.writers'. Block access and mass solves are the mixin
run.blocks.BlockAccess, the measurements run.measures.Measurements.
"""
from __future__ import annotations

import time

import numpy as np
import ufl
from petsc4py import PETSc
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc

from forms import flow as flow_forms_mod
from forms.variations import partial
from run.process import compat
from run.process import petsc_options as petsc_options_mod
from run.problem.blocks import BlockAccess
from run.problem.measures import Measurements


def quadrature_points(mesh, degree: int) -> np.ndarray:
    import basix
    cell = {1: basix.CellType.interval, 2: basix.CellType.triangle}[mesh.topology.dim]
    pts, _ = basix.make_quadrature(cell, degree)
    return pts


class GradientFlow(BlockAccess, Measurements):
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
        self.y_frozen = fem.Function(self.W, name="y_frozen") \
            if model.preconditioner == "geometry-frozen" else None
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
