"""The discrete gradient-flow problem: unknowns, compiled forms, and what is measured at a
state.

``GradientFlow`` holds the mixed state y (the blocks the model calls for: u, q, mu and the
curvature unknowns of forms.auxiliary, one blocked Lagrange space for all) and its rate ydot,
and compiles the forms of forms.system: the residual F(y, ydot) of forms.flow with the global
constraints (forms.constraints) and its Jacobian, the projections that set the algebraic
blocks, and the measurements. Its collaborators own their state: ``blocks``
(run.problem.state: block access, initial data, gathering), the mass systems
(run.problem.mass) and ``measures`` (run.problem.measures). Time stepping is
run.solvers.stepper's business, output is run.output's.
"""
from __future__ import annotations

import time

import numpy as np
from petsc4py import PETSc
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc

from forms.system import problem_forms
from run.process import compat
from run.process import petsc_options
from run.problem.mass import MassSystem
from run.problem.measures import Measurements
from run.problem.state import StateBlocks

#: the reference-cell vertices of a triangle, where the vertex positions X are evaluated
TRIANGLE_VERTICES = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


class GradientFlow:
    """Spaces, compiled forms and measurements of one gradient-flow problem: ``surface`` (a
    run.surfaces reference surface), ``model`` (forms.flow.FlowModel), Lagrange ``degree``,
    ``quadrature_degree``, the ``mobility`` lambda, the solver's PETSc options ``prefix``
    and the global ``constraints`` (forms.constraints)."""

    def __init__(self, surface, model, degree: int, quadrature_degree: int, mobility: float,
                 prefix: str = petsc_options.PREFIX, constraints=()):
        self.surface = surface
        self.mesh = mesh = surface.mesh
        self.comm = mesh.comm
        self.model = model
        self.energy, self.kind = model.energy, model.kind
        self.gauge, self.time_derivative = model.gauge, model.time_derivative
        self.degree, self.quadrature_degree = degree, quadrature_degree
        self.prefix = prefix
        self.constraints = list(constraints)
        petsc_options.command_line_options()  # snapshot before any of our settings
        self.m = m = surface.chart.m
        self.block_info = model.block_list()
        # One blocked (vector) Lagrange space for the whole state: every block has the same
        # element, and a blocked space inserts element matrices by node blocks, several times
        # faster than a mixed element of the same blocks.
        self.bs = sum(k for _, k, _ in self.block_info)
        self.W = self._space(self.bs)
        self.y = fem.Function(self.W, name="y")
        self.ydot = fem.Function(self.W, name="ydot")
        self.mobility_value = float(mobility)
        self.lam = fem.Constant(mesh, PETSc.ScalarType(mobility))
        self.shift = fem.Constant(mesh, PETSc.ScalarType(1.0))
        # the multipliers c_i = k_i (Q_i - Q0_i)/Q0_i, refreshed from the state before each
        # assembly (measures.update_constraints)
        self.c = [fem.Constant(mesh, PETSc.ScalarType(0.0)) for _ in self.constraints]
        # the state at the last preconditioner assembly (solver.preconditioner =
        # geometry-frozen: forms.flow.preconditioner_rows)
        self.y_frozen = fem.Function(self.W, name="y_frozen") \
            if model.preconditioner == "geometry-frozen" else None
        # the block space (m components) and the field's own block space (k components of
        # its kind, forms.fields), where k differs from m
        names = [n for n, _, _ in self.block_info]
        self.Vc = self._space(m)
        kf = dict((n, k) for n, k, _ in self.block_info).get("q", m)
        self.Vf = self.Vc if kf == m else self._space(kf)
        # the material velocity V_m and, for an observer whose mesh moves, the mesh velocity
        # V_o at a state (the energy law, forms.observers)
        self.V = fem.Function(self.Vc, name="V") \
            if model.velocity_block is not None else None
        self.Vo = fem.Function(self.Vc, name="V_o") \
            if not model.material and "u" in names else None
        self.ndot = fem.Function(self.Vc, name="ndot") if "nh" in names else None

        self.ufl = problem_forms(mesh, surface.chart, model, self.W, self.Vc, self.Vf, self.y,
                                 self.ydot, self.lam, self.shift, self.c, self.constraints,
                                 quadrature_degree, V=self.V, ndot=self.ndot,
                                 y_frozen=self.y_frozen, Vo=self.Vo)
        self.flow = self.ufl.flow
        self.geo = self.flow.geo
        self.exact_jacobian = self.ufl.exact_jacobian
        self.blocks = StateBlocks(self.y, self.flow.blocks, self.Vc, surface, model.kind, m,
                                  degree, model.fixed_normal)
        self.names, self.sizes, self.maps = self.blocks.names, self.blocks.sizes, \
            self.blocks.maps

        t0 = time.perf_counter()
        u = self.ufl
        self.F = compat.compile_form(u.F)
        self.J_parts = [compat.compile_form(a) for a in u.J]
        compiled = {"energy_terms": {k: compat.compile_form(a) for k, a in u.energy_terms.items()}}
        self.forms = {k: compat.compile_form(a) for k, a in u.aux.items()}
        compiled["rates"] = {k: compat.compile_form(a) for k, a in u.rates.items()}
        compiled["Q"] = [compat.compile_form(Q) for Q in u.Q]
        for k in ("area", "volume"):
            compiled[k] = compat.compile_form(getattr(u, k)) if getattr(u, k) is not None \
                else None
        compiled["orientation"] = compat.expression(
            u.orientation, compat.quadrature_points(mesh, quadrature_degree)) \
            if u.orientation is not None else None
        compiled["vertices"] = compat.expression(u.vertices, TRIANGLE_VERTICES) \
            if u.vertices is not None else None
        self.compile_time = time.perf_counter() - t0

        self.measures = Measurements(self.comm, self.blocks, compiled, self.constraints, self.c,
                                     surface, mesh)
        f = self.forms
        self.mass = MassSystem(f["mass"], self.Vc, self.comm, prefix)
        self.mass_V = MassSystem(f["mass_V"], self.Vc, self.comm, prefix) \
            if "mass_V" in f else self.mass
        self.mass_f = MassSystem(f["mass_f"], self.Vf, self.comm, prefix) \
            if "mass_f" in f else None

    def _space(self, k: int):
        return compat.function_space(self.mesh, compat.element(self.mesh, "Lagrange",
                                                               self.degree, shape=(k,)))

    # -- the residual and its Jacobian (run.solvers.stepper) -----------------------------------
    @property
    def dQ_forms(self) -> list:
        """dQ_i/dX[W] with W the test function of the momentum row (UFL): the rank-one
        vectors of the constraints' Jacobian (its rows)."""
        return self.ufl.dQ

    @property
    def dQ_cols(self) -> list:
        """dQ_i/dX[du] (UFL): the rank-one parts' columns (the observer's mesh displacement;
        the same vectors as dQ_forms for the material observer)."""
        return self.ufl.dQ_cols

    @property
    def has_tangency_rate(self) -> bool:
        return "tangency" in self.ufl.rates

    @property
    def has_observer_rate(self) -> bool:
        """The energy law has the observer defect of a moving observer mesh
        (forms.observers)."""
        return "observer" in self.ufl.rates

    def create_jacobian(self):
        """The Jacobian's matrix: the sparsity of the whole mixed element, every entry of it
        present (an explicit zero), and zero values skipped from then on (see
        assemble_jacobian)."""
        A = fem_petsc.create_matrix(self.J_parts[0])
        _insert_pattern(A, self.W)
        A.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, True)
        return A

    def assemble_jacobian(self, A):
        """A := dF/dy + shift dF/dydot at the state (A's entries are replaced); with the
        geometry-frozen preconditioner, that of its rows at the current state.

        Every kernel of J_parts (one per block row) returns the element matrix of the whole
        mixed element, mostly zeros outside its row, and PETSc's search for each entry's
        place in its row was most of the assembly. A matrix of create_jacobian skips zero
        values: FO-Helfrich sphere, 642 vertices, 827 ms then 291 ms, the same matrix. Its
        pattern is the whole preallocated one, fixed before the first assembly, so the
        factorization's analysis is unchanged and every assembly sums the same values in the
        same order (a restart, whose first assembly is another run's n-th, stays bitwise on
        several ranks too)."""
        if not self.exact_jacobian:
            self.y_frozen.x.array[:] = self.y.x.array
            self.y_frozen.x.scatter_forward()
        A.zeroEntries()
        for a in self.J_parts:
            fem_petsc.assemble_matrix(A, a)
        A.assemble()

    # -- the algebraic blocks, the semi-discrete velocity --------------------------------------
    def _project_block(self, name: str, rhs: str):
        tmp = fem.Function(self.Vc)
        self.mass.solve(self.forms[rhs], tmp)
        self.blocks.set_block(name, tmp.x.array.reshape(-1, self.m))

    def project_normal(self):
        """n_h := L2 projection of the cell normal (its algebraic equation)."""
        if "nh" in self.names:
            self._project_block("nh", "rhs_nh")

    def project_mu(self):
        """mu := L2 projection of dE/dq (F_mu = 0) in the kind's inner product."""
        tmp = fem.Function(self.Vf)
        self.mass_f.solve(self.forms["L_mu"], tmp)
        self.blocks.set_block("mu", tmp.x.array.reshape(-1, self.sizes["mu"]))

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
            self.blocks.set_block("Ln", np.zeros_like(self.block("Ln")))
            self._project_block("Ln", "rhs_Ln")
        if "V" in self.names:
            # the constraints' multipliers are 0 at t = 0 (Q = Q0), before their targets are set
            if all(cst.target is not None for cst in self.constraints):
                self.measures.update_constraints()
            self.mass_V.solve(self.forms["L_V"], self.V)
            self.blocks.set_block("V", self.V.x.array.reshape(-1, self.m))

    def velocity(self):
        """V = -lambda grad_L2 E at the state (a mass solve in the flow's metric), and the
        normal field's rate."""
        if self.V is None:
            return None
        self.measures.update_constraints()
        if "V" in self.names:
            # an observer: V_m is a block of the state (solved with it), the mesh velocity
            # V_o[V_m] the observer's rule (forms.observers)
            self.V.x.array[:] = self.block("V").reshape(-1)
            self.V.x.scatter_forward()
            if self.Vo is not None:
                self.mass.solve(self.forms["L_mesh"], self.Vo)
        else:
            self.mass_V.solve(self.forms["L_V"], self.V)
        if self.ndot is not None:
            self.mass.solve(self.forms["rhs_ndot"], self.ndot)
        return self.V

    def mesh_velocity(self):
        """The velocity of the mesh nodes at the state (V_o of an observer, V for the
        material one, None on a fixed grid; after ``velocity``)."""
        if not self.has("u"):
            return None
        return self.Vo if self.Vo is not None else self.V

    def energy_law(self) -> dict:
        """Semi-discrete energy law at the state (eq:dissipation):
        dissipation = <V, V>_M/lambda + lambda ||P_h mu||^2 and
        rate_predicted = -dissipation + <mu, (Phi - Psi)[V] q> + tangency defect
        + observer defect (forms.observers), with V = -lambda dE/dX the material velocity."""
        self.velocity()
        r = self.measures.law_rates()
        lam = self.mobility_value
        diss = r["V2"] / lam + lam * r["mu2"]
        out = {"dissipation": diss, "gauge_rate": r["extra"],
               "rate_predicted": -diss + r["extra"] + r["tangency"] + r["observer"]}
        if self.has_tangency_rate:
            out["tangency_rate"] = r["tangency"]
        if self.has_observer_rate:
            out["observer_rate"] = r["observer"]
        return out

    def normal_and_curvature(self):
        """Nodal unit normal and mean curvature H = -H_v . n (local arrays, for output)."""
        tmp = fem.Function(self.Vc)
        if "nh" in self.names:
            n = self.block("nh").copy()
        else:
            self.mass.solve(self.forms["out_n"], tmp)
            n = tmp.x.array.reshape(-1, 3).copy()
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        if "H" in self.names:
            Hv = self.block("H")
        else:
            self.mass.solve(self.forms["out_H"], tmp)
            Hv = tmp.x.array.reshape(-1, 3)
        return n, -np.einsum("ij,ij->i", Hv, n)

    # -- the state and what is measured at it (the collaborators', by name) ------------------
    def has(self, name: str) -> bool:
        return self.blocks.has(name)

    def block(self, name: str) -> np.ndarray:
        return self.blocks.block(name)

    def field_cartesian(self, name: str = "q") -> np.ndarray:
        return self.blocks.field_cartesian(name)

    def set_block_from_points(self, name, fn) -> float:
        return self.blocks.set_block_from_points(name, fn)

    def set_field_from_points(self, fn, ncomp, director=False) -> float:
        return self.blocks.set_field_from_points(fn, ncomp, director)

    def owned_entries(self, differential: bool) -> np.ndarray:
        return self.blocks.owned_entries(differential)

    def cell_values(self):
        return self.blocks.cell_values()

    def gather_surface(self, extra=None):
        return self.blocks.gather_surface(extra)

    def energies(self) -> dict:
        return self.measures.energies()

    def geometry_measures(self) -> dict:
        return self.measures.geometry_measures()

    def orientation_min(self):
        return self.measures.orientation_min()

    def min_angle(self, where: bool = False):
        return self.measures.min_angle(where)

    def finite(self) -> bool:
        return self.measures.finite()

    def ranges(self) -> dict:
        return self.measures.ranges()

    def update_constraints(self):
        return self.measures.update_constraints()

    def set_constraint_targets(self):
        self.measures.set_constraint_targets()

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


def _insert_pattern(A, W):
    """An explicit zero in every entry that the cell integrals over W x W insert (the
    element matrices of the owned cells), then A assembled. Skipping zeros from a first
    assembly on would compress A's pattern to the nonzeros of that one state (272 764 of
    1 452 168 entries at the symmetric initial state of the FO-Helfrich sphere) and later
    assemblies would drop entries."""
    bs, offsets, zeros = W.dofmap.bs, np.arange(W.dofmap.bs), None
    for c in range(compat.num_cells_local(W.mesh)):
        idx = (compat.cell_dofs(W, c)[:, None] * bs + offsets).ravel().astype(PETSc.IntType)
        if zeros is None:   # (every cell has the element's dofs)
            zeros = np.zeros(idx.size ** 2, dtype=PETSc.ScalarType)
        A.setValuesLocal(idx, idx, zeros, addv=PETSc.InsertMode.ADD_VALUES)
    A.assemble()
