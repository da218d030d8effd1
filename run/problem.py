"""The discrete gradient-flow problem: unknowns, compiled forms, and measurements at a state.

``GradientFlow`` holds the mixed state y = (u, q, mu) and its rate ydot on one Lagrange space
per block, the residual F(y, ydot) of forms.flow with its Jacobian, and the forms that measure
a state: the energy terms, the semi-discrete energy law (eq:dissipation), the oriented area
ratio. Time stepping is run.stepper's business, output is run.writers'.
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
from forms.variations import partial
from . import compat
from . import petsc_options as petsc_options_mod
from .errors import RunStopped

BLOCKS = ("u", "q", "mu")
DESCRIPTIONS = {"u": "displacement X - Y", "q": "field (Cartesian components)",
                "mu": "molecular field ~ dE/dq"}


def quadrature_points(mesh, degree: int) -> np.ndarray:
    import basix
    cell = {1: basix.CellType.interval, 2: basix.CellType.triangle}[mesh.topology.dim]
    pts, _ = basix.make_quadrature(cell, degree)
    return pts


class GradientFlow:
    """Spaces, forms and measurements of one gradient-flow problem."""

    def __init__(self, surface, energy, gauge, time_derivative, degree: int,
                 quadrature_degree: int, mobility: float, petsc_options: dict | None = None,
                 prefix: str = petsc_options_mod.PREFIX, reuse_preconditioner: int = 5):
        self.surface = surface
        self.mesh = mesh = surface.mesh
        self.comm = mesh.comm
        self.energy = energy
        self.gauge = gauge
        self.time_derivative = time_derivative
        self.degree = degree
        self.quadrature_degree = quadrature_degree
        self.prefix = prefix
        # 0 = automatic: LU is cheap in 1D (plain LU, KSP preonly); in 2D the factorization
        # dominates and is reused over 5 Newton iterations (docs/performance.md)
        self.reuse = int(reuse_preconditioner) or (1 if surface.tdim == 1 else 5)
        petsc_options_mod.command_line_options()  # snapshot before any of our settings
        self.petsc_options = dict(petsc_options or {})
        m = surface.chart.m
        self.m = m
        el = compat.element(mesh, "Lagrange", degree, shape=(m,))
        self.W = compat.function_space(mesh, compat.mixed_element([el, el, el]))
        self.y = fem.Function(self.W, name="y")
        self.ydot = fem.Function(self.W, name="ydot")
        v = ufl.TestFunction(self.W)
        dy = ufl.TrialFunction(self.W)
        self.mobility_value = float(mobility)
        self.lam = fem.Constant(mesh, PETSc.ScalarType(mobility))

        self.flow = flow_forms_mod.flow_forms(mesh, surface.chart, energy, gauge,
                                              time_derivative, self.y, self.ydot, v, self.lam,
                                              quadrature_degree)
        self.geo = self.flow.geo
        self.shift = fem.Constant(mesh, PETSc.ScalarType(1.0))
        F = self.flow.F
        J = ufl.derivative(F, self.y, dy) + self.shift * ufl.derivative(F, self.ydot, dy)

        # Collapsed block spaces (u, q, mu share one element) and their maps into y.
        self.Vc, self.maps = None, {}
        for i, name in enumerate(BLOCKS):
            Vi, mp = self.W.sub(i).collapse()
            self.Vc = self.Vc or Vi
            self.maps[name] = np.asarray(mp)
        self.V = fem.Function(self.Vc, name="V")        # semi-discrete surface velocity
        w = ufl.TestFunction(self.Vc)
        z = ufl.TrialFunction(self.Vc)
        mass = ufl.inner(z, w) * self.geo.dA
        L_V = flow_forms_mod.velocity_functional(self.flow, energy, gauge, self.y, w, self.lam)
        L_mu = partial(self.flow.energy, self.y, self.flow.blocks, q=w)
        rates = flow_forms_mod.energy_rate_terms(self.flow, gauge, time_derivative, self.y,
                                                 self.V, self.lam)

        t0 = time.perf_counter()
        self._F = compat.compile_form(F)
        self._J = compat.compile_form(J)
        self._E_terms = {k: compat.compile_form(a) for k, a in self.flow.energy_terms.items()}
        self._mass = compat.compile_form(mass)
        self._L_V = compat.compile_form(L_V)
        self._L_mu = compat.compile_form(L_mu)
        self._rates = {k: compat.compile_form(a) for k, a in rates.items() if a is not None}
        self._orient = compat.expression(self.geo.orientation,
                                         quadrature_points(mesh, quadrature_degree))
        self.compile_time = time.perf_counter() - t0

        self._cells = np.arange(compat.num_cells_local(mesh), dtype=np.int32)
        self._Mmat = fem_petsc.create_matrix(self._mass)
        self._bvec = fem_petsc.create_vector(self._L_V)
        self._mass_ksp = self._make_mass_ksp()

    # -- unknowns and terms, for the start-up report and summary.json -------------------------
    def describe(self) -> dict:
        ndofs = self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs
        return {
            "unknowns": [f"{n}: P{self.degree}^{self.m} ({DESCRIPTIONS[n]})" for n in BLOCKS],
            "dofs": int(ndofs),
            "active_terms": list(self.flow.active),
            "energy_terms": self.energy.describe(),
        }

    # -- block access -------------------------------------------------------------------------
    def block(self, name: str) -> np.ndarray:
        """Local (owned + ghost) values of one block, shape (nnodes, m)."""
        return self.y.x.array[self.maps[name]].reshape(-1, self.m)

    def set_block(self, name: str, values: np.ndarray):
        self.y.x.array[self.maps[name]] = np.asarray(values).reshape(-1)
        self.y.x.scatter_forward()

    def set_block_from_points(self, name: str, fn) -> float:
        """Set a block from ``fn(points) -> (npts, m)`` at the flat coordinates of the dof
        points (see ReferenceSurface.interpolate); returns the periodicity mismatch."""
        tmp = fem.Function(self.Vc)
        mismatch = self.surface.interpolate(tmp, fn)
        self.set_block(name, tmp.x.array.reshape(-1, self.m))
        return mismatch

    def cell_values(self):
        """Owned cells' flat dof points and block values (for output)."""
        pts = self.surface.flat_points(self.Vc)[: len(self._cells)]
        nodes = np.array([compat.cell_dofs(self.Vc, c) for c in self._cells])
        data = {n: self.block(n)[nodes] for n in BLOCKS}
        return pts, data

    # -- consistent molecular field and semi-discrete velocity ---------------------------------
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

    def _mass_solve(self, L, out: fem.Function):
        self._Mmat.zeroEntries()
        fem_petsc.assemble_matrix(self._Mmat, self._mass)
        self._Mmat.assemble()
        with self._bvec.localForm() as b:
            b.set(0.0)
        fem_petsc.assemble_vector(self._bvec, L)
        self._bvec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._mass_ksp.setOperators(self._Mmat)
        x = compat.petsc_vec(out)
        self._mass_ksp.solve(self._bvec, x)
        out.x.scatter_forward()

    def project_mu(self):
        """mu := L2 projection of dE/dq (F_mu = 0), making the initial state consistent."""
        tmp = fem.Function(self.Vc)
        self._mass_solve(self._L_mu, tmp)
        self.set_block("mu", tmp.x.array.reshape(-1, self.m))

    # -- measurements at the current state -----------------------------------------------------
    def _scalar(self, a) -> float:
        return self.comm.allreduce(fem.assemble_scalar(a), op=MPI.SUM)

    def energies(self) -> dict:
        out = {k: self._scalar(a) for k, a in self._E_terms.items()}
        out["energy"] = sum(out.values())
        return out

    def energy_law(self) -> dict:
        """Semi-discrete energy law at the state (eq:dissipation):
        dissipation = lambda ||grad_L2 E||^2 = ||V||^2/lambda + lambda ||mu||^2 and
        rate_predicted = -dissipation + <mu, (Phi - Psi)[V] q>, with V = -lambda dE/dX."""
        self._mass_solve(self._L_V, self.V)
        lam = self.mobility_value
        V2 = self._scalar(self._rates["V2"])
        mu2 = self._scalar(self._rates["mu2"])
        extra = self._scalar(self._rates["extra"]) if "extra" in self._rates else 0.0
        diss = V2 / lam + lam * mu2
        return {"dissipation": diss, "gauge_rate": extra, "rate_predicted": -diss + extra}

    def orientation_min(self):
        """(min over local quadrature points of the oriented area ratio, where) globally."""
        vals = compat.eval_expression(self._orient, self.mesh, self._cells)
        vals = np.asarray(vals).reshape(len(self._cells), -1)
        if vals.size:
            c = int(np.argmin(vals.min(axis=1)))
            local = (float(vals[c].min()), tuple(self.surface.Y0[c]))
        else:
            local = (np.inf, (np.nan, np.nan))
        allv = self.comm.allgather(local)
        return min(allv, key=lambda p: p[0])

    def ranges(self) -> dict:
        """Global [min, max] of the displacement components f^i and of |q|."""
        u, q = self.block("u"), self.block("q")
        out = {}
        for i in range(self.m):
            lo = self.comm.allreduce(float(u[:, i].min(initial=np.inf)), op=MPI.MIN)
            hi = self.comm.allreduce(float(u[:, i].max(initial=-np.inf)), op=MPI.MAX)
            out[f"f{i + 1}_range"] = [lo, hi]
        ql = np.linalg.norm(q, axis=1)
        out["q_length_range"] = [self.comm.allreduce(float(ql.min(initial=np.inf)), op=MPI.MIN),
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
            raise RunStopped(
                "tangled",
                f"the surface parameterization folds at t={t:.6g}: the oriented area ratio "
                f"det(dX/dY) reached {omin:.3g} <= {tangle_tol:g} near (y1, y2)=({where[0]:.3g}, "
                f"{where[1]:.3g}); the total-Lagrangian mesh tangles here (physical material "
                "folding of this gauge/time-derivative model, see README)", t)
        return omin
