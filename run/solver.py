"""The coupled evolution of surface and field, driven by PETSc TS.

Why TS, stepped one step at a time from Python: the flow is a DAE F(t, y, ydot) = 0
(forms.flow), which is exactly TS's implicit form, so implicit Euler (the paper's scheme),
BDF2 and error-based step adaptivity come from PETSc and are chosen with options
(``-gf_ts_type``, ``-gf_ts_adapt_type``, ...). PETSc retries a step whose Newton solve fails
with a smaller step. We call ``TSStep`` ourselves (not ``TSSolve``) to land exactly on
snapshot times and to check every accepted step (energy law, orientation, finiteness) before
going on.

A Newton iterate that folds the surface (negative oriented area) is turned into a failed
nonlinear solve (NaN residual), so PETSc retries with a smaller step instead of converging to
a folded surface: sqrt(det g) cannot see the fold by itself.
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
from .errors import RunStopped

PREFIX = "gf_"

DEFAULT_PETSC = {
    "snes_type": "newtonls",
    # backtracking: a Newton step that folds the surface (NaN residual, see _ifunction) or
    # does not decrease |F| is shortened instead of failing the whole time step
    "snes_linesearch_type": "bt",
    "snes_rtol": 1e-9,
    "snes_atol": 1e-10,
    "snes_stol": 1e-10,  # stagnation at round-off (e.g. strongly compressed cells) is convergence
    "snes_max_it": 25,
    # Linear solver (run.bench profile, docs/performance.md): GMRES preconditioned by an LU
    # factorization (MUMPS) of a Jacobian that is refreshed only every few Newton iterations
    # (solver.reuse_preconditioner), after a failed solve, or when the step changes a lot.
    # The factorization dominates the cost in 2D; reusing it is 2-3x faster than plain LU,
    # and unlike ILU-preconditioned GMRES it stays robust at the large steps of an adaptive
    # run. solver.reuse_preconditioner = 1 gives plain LU (KSP preonly).
    "ksp_type": "gmres",
    "ksp_rtol": 1e-8,
    "ksp_max_it": 200,
    "pc_type": "lu",
    "ts_max_snes_failures": -1,
    "ts_max_reject": 12,
    "ts_error_if_step_fails": False,
}


_COMMAND_LINE_OPTIONS: dict | None = None


def command_line_options() -> dict:
    """The PETSc options the user gave (taken before we set any of ours)."""
    global _COMMAND_LINE_OPTIONS
    if _COMMAND_LINE_OPTIONS is None:
        _COMMAND_LINE_OPTIONS = dict(PETSc.Options().getAll())
    return _COMMAND_LINE_OPTIONS


def _set_default_options(prefix: str, values: dict, override: dict | None = None):
    """Our settings under the prefix; ``override`` (a scene's [petsc] table) wins over them,
    and the command line wins over both. Settings of an earlier problem in the same process
    are overwritten, so runs do not leak options into each other."""
    user = command_line_options()
    opts = PETSc.Options()
    merged = dict(values)
    merged.update(override or {})
    names = []
    for k, v in merged.items():
        name = prefix + k
        if name in user:
            continue
        opts[name] = v if not isinstance(v, bool) else str(v).lower()
        names.append(name)
    return names


def _clear_options(names):
    """Remove settings once the objects have read them (no leaks into later problems)."""
    opts = PETSc.Options()
    for n in names:
        opts.delValue(n)


def _lu_solver_type() -> str | None:
    return "mumps" if PETSc.Sys.hasExternalPackage("mumps") else None


def _quadrature_points(mesh, degree: int) -> np.ndarray:
    import basix
    cell = {1: basix.CellType.interval, 2: basix.CellType.triangle}[mesh.topology.dim]
    pts, _ = basix.make_quadrature(cell, degree)
    return pts


class GradientFlow:
    """Spaces, forms, TS and measurements of one gradient-flow problem."""

    def __init__(self, surface, energy, gauge, time_derivative, degree: int,
                 quadrature_degree: int, mobility: float, petsc_options: dict | None = None,
                 prefix: str = PREFIX, reuse_preconditioner: int = 5):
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
        self._since, self._failures_seen, self._built_shift = 0, 0, None
        self.preconditioner_builds = 0
        command_line_options()  # snapshot before any of our settings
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
        for i, name in enumerate(("u", "q", "mu")):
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
        self._E = compat.compile_form(self.flow.energy)
        self._E_terms = {k: compat.compile_form(a) for k, a in self.flow.energy_terms.items()}
        self._mass = compat.compile_form(mass)
        self._L_V = compat.compile_form(L_V)
        self._L_mu = compat.compile_form(L_mu)
        self._rates = {k: compat.compile_form(a) for k, a in rates.items() if a is not None}
        self._orient = compat.expression(self.geo.orientation,
                                         _quadrature_points(mesh, quadrature_degree))
        self.compile_time = time.perf_counter() - t0

        self._cells = np.arange(compat.num_cells_local(mesh), dtype=np.int32)
        self._Fvec = fem_petsc.create_vector(self._F)
        self._Jmat = fem_petsc.create_matrix(self._J)
        self._Mmat = fem_petsc.create_matrix(self._mass)
        self._bvec = fem_petsc.create_vector(self._L_V)
        self._mass_ksp = self._make_mass_ksp()
        self.tangled_iterates = 0
        self.ts = None
        self.timings = {"assemble_F": 0.0, "assemble_J": 0.0, "measure": 0.0}

    # -- unknowns and terms, for the start-up report and summary.json -------------------------
    def describe(self) -> dict:
        ndofs = self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs
        comps = {"u": "displacement X - Y", "q": "field (Cartesian components)",
                 "mu": "molecular field ~ dE/dq"}
        return {
            "unknowns": [f"{n}: P{self.degree}^{self.m} ({comps[n]})" for n in ("u", "q", "mu")],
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
        data = {n: self.block(n)[nodes] for n in ("u", "q", "mu")}
        return pts, data

    # -- consistent molecular field and semi-discrete velocity ---------------------------------
    def _make_mass_ksp(self):
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(self.prefix + "mass_")
        mass_opts = {"ksp_type": "preonly", "pc_type": "lu"}
        if _lu_solver_type():
            mass_opts["pc_factor_mat_solver_type"] = _lu_solver_type()
        names = _set_default_options(self.prefix + "mass_", mass_opts)
        ksp.setFromOptions()
        _clear_options(names)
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

    # -- PETSc TS -------------------------------------------------------------------------------
    def _load(self, x, xdot=None):
        x.copy(compat.petsc_vec(self.y))
        self.y.x.scatter_forward()
        if xdot is not None:
            xdot.copy(compat.petsc_vec(self.ydot))
            self.ydot.x.scatter_forward()

    def _ifunction(self, ts, t, x, xdot, F):
        t0 = time.perf_counter()
        self._load(x, xdot)
        if self.orientation_min()[0] <= 0.0:
            # Folded iterate: fail this nonlinear solve so TS retries with a smaller step.
            self.tangled_iterates += 1
            F.set(np.nan)
            return
        with F.localForm() as f:
            f.set(0.0)
        fem_petsc.assemble_vector(F, self._F)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.timings["assemble_F"] += time.perf_counter() - t0

    def _ijacobian(self, ts, t, x, xdot, shift, J, P):
        t0 = time.perf_counter()
        self._load(x, xdot)
        self.shift.value = shift
        J.zeroEntries()
        fem_petsc.assemble_matrix(J, self._J)
        J.assemble()
        if P != J and self._refresh_preconditioner(ts, shift):
            # re-assembling bumps P's state, so PETSc refactors it; otherwise the factorization
            # of the old P is reused as the preconditioner of GMRES on the exact Jacobian J
            P.zeroEntries()
            fem_petsc.assemble_matrix(P, self._J)
            P.assemble()
        self.timings["assemble_J"] += time.perf_counter() - t0
        return True

    def _refresh_preconditioner(self, ts, shift) -> bool:
        """Rebuild the reused preconditioner every ``reuse`` Jacobians, after a failed nonlinear
        solve (a stale factorization that made GMRES fail would make the retries fail too),
        and when the shift 1/dt changed by more than a factor 2 since it was built."""
        failures = ts.getSNESFailures()
        self._since += 1
        stale = (self._since >= self.reuse or failures != self._failures_seen
                 or self._built_shift is None
                 or not 0.5 <= shift / self._built_shift <= 2.0)
        if stale:
            self._since = 0
            self._failures_seen = failures
            self._built_shift = shift
            self.preconditioner_builds += 1
        return stale

    def make_ts(self, scheme, dt: float, adaptive: bool, rtol: float, atol: float,
                dt_min: float, dt_max: float):
        ts = PETSc.TS().create(self.comm)
        ts.setOptionsPrefix(self.prefix)
        defaults = dict(DEFAULT_PETSC)
        solver = _lu_solver_type()
        if self.reuse == 1:
            defaults["ksp_type"] = "preonly"
        chosen_pc = command_line_options().get(self.prefix + "pc_type",
                                                self.petsc_options.get("pc_type", "lu"))
        if solver and chosen_pc in ("lu", "cholesky"):
            defaults["pc_factor_mat_solver_type"] = solver
        defaults.update(scheme.options)
        defaults["ts_adapt_type"] = "basic" if adaptive else "none"
        defaults["ts_adapt_dt_min"] = dt_min
        defaults["ts_adapt_dt_max"] = dt_max
        names = _set_default_options(self.prefix, defaults, self.petsc_options)
        ts.setProblemType(PETSc.TS.ProblemType.NONLINEAR)
        ts.setEquationType(PETSc.TS.EquationType.IMPLICIT)
        ts.setIFunction(self._ifunction, self._Fvec)
        if self.reuse > 1:
            self._Pmat = fem_petsc.create_matrix(self._J)   # same sparsity, own values
            ts.setIJacobian(self._ijacobian, self._Jmat, self._Pmat)
        else:
            ts.setIJacobian(self._ijacobian, self._Jmat, self._Jmat)
        ts.setTime(0.0)
        ts.setTimeStep(dt)
        ts.setMaxTime(1e300)
        ts.setMaxSteps(10**9)
        ts.setTolerances(rtol=rtol, atol=atol)
        self.x = compat.petsc_vec(self.y).copy()
        ts.setSolution(self.x)
        try:
            ts.setFromOptions()
            ts.setUp()
        except PETSc.Error as e:
            from .errors import InputError
            raise InputError(f"the PETSc solver options under the prefix {self.prefix} do not "
                             f"work together (PETSc error {e.ierr}; see its message above); "
                             "check -gf_ksp_type/-gf_pc_type/-gf_ts_type or the scene's "
                             "[petsc] table") from None
        finally:
            _clear_options(names)
        self.ts = ts
        return ts

    def step(self):
        """One accepted TS step (PETSc retries failed solves with smaller steps)."""
        self.ts.step()
        reason = self.ts.getConvergedReason()
        self._load(self.x)
        return reason

    def remember(self):
        """Keep the current (accepted, checked) state to return to if the run stops."""
        if getattr(self, "_good", None) is None:
            self._good = self.x.duplicate()
        self.x.copy(self._good)

    def restore(self):
        if getattr(self, "_good", None) is not None:
            self._good.copy(self.x)
        self._load(self.x)

    def counters(self) -> dict:
        ts = self.ts
        return {"steps": ts.getStepNumber(), "newton_iterations": ts.getSNESIterations(),
                "linear_iterations": ts.getKSPIterations(),
                "rejected_steps": ts.getStepRejections(),
                "failed_nonlinear_solves": ts.getSNESFailures(),
                "folded_newton_iterates": self.tangled_iterates,
                "preconditioner_builds": self.preconditioner_builds}

    def check_state(self, t: float, tangle_tol: float):
        """Raise RunStopped if the accepted state is not finite or (nearly) folded."""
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
