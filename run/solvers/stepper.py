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
a folded surface: sqrt(det g) cannot see the fold by itself. A stop request (a signal, see
run.signals) is turned into failed solves the same way, so that every rank leaves the step
at the same point and the run can stop cleanly between steps.
"""
from __future__ import annotations

import time

import numpy as np
from petsc4py import PETSc
import dolfinx.fem.petsc as fem_petsc

from run.process import compat
from run.process import petsc_options
from run.process import signals
from run.solvers.linear import DIFFERENTIAL
from run.process.errors import InputError, RunStopped


#: matrix-free operator: rebuild the preconditioner after a linear solve with more iterations
MF_REBUILD_ITERATIONS = 15
#: assembled operator with a reused factorization: rebuild it after a linear solve with more
#: (a fresh LU needs 1-5)
LU_REBUILD_ITERATIONS = 20


class _RankOne:
    """MatPython context: A x + sum_i c_i b_i (b_i . x), the Jacobian of a residual with
    global penalty terms c(Q) dQ/dX (forms.constraints) whose dense rank-one parts are not
    assembled; the assembled A preconditions it (GMRES needs a couple more iterations)."""

    def __init__(self, A):
        self.A = A
        self.vecs, self.coefs = [], []

    def mult(self, mat, x, y):
        self.A.mult(x, y)
        for b, c in zip(self.vecs, self.coefs):
            y.axpy(c * b.dot(x), b)


class TimeStepper:
    """PETSc TS on the residual and Jacobian of a GradientFlow."""

    def __init__(self, problem, scheme, dt: float, adaptive: bool, rtol: float, atol: float,
                 dt_min: float, dt_max: float, matrix_free: bool = False,
                 error_control: str = "all", linear=None):
        self.p = p = problem
        # GMRES on finite differences of the residual, preconditioned by the reused LU of an
        # assembled Jacobian: on closed surfaces a Jacobian costs ~250 residuals (0.5 s
        # against 2 ms on the FO-Helfrich sphere at 642 vertices), GMRES needs a handful
        # (an inexact compiled Jacobian, the geometry-frozen preconditioner, is only ever a
        # preconditioner: the Newton operator is then matrix-free)
        self.matrix_free = (bool(matrix_free) and p.reuse > 1) or not p.exact_jacobian
        self.prefix = p.prefix
        self.reuse = p.reuse
        self._since, self._failures_seen, self._built_shift = 0, 0, None
        self.preconditioner_builds = 0
        self.tangled_iterates = 0
        self.timings = {"assemble_F": 0.0, "assemble_J": 0.0}
        self._Fvec = fem_petsc.create_vector(p._F)
        self._Jmat = p.create_jacobian()
        self._good = None

        ts = PETSc.TS().create(p.comm)
        ts.setOptionsPrefix(self.prefix)
        defaults = dict(petsc_options.DEFAULT_PETSC)
        solver = petsc_options.lu_solver_type()
        self.rank_one = None
        if p.constraints and not self.matrix_free:
            # (the matrix-free operator differences the whole residual, constraints included)
            self._dQ = [compat.compile_form(dQ) for dQ in p.dQ_forms]
            self.rank_one = _RankOne(self._Jmat)
            self.rank_one.vecs = [fem_petsc.create_vector(f) for f in self._dQ]
        if self.reuse == 1 and self.rank_one is None:
            defaults["ksp_type"] = "preonly"
        # solver.linear (run.linear): the preset's options over these defaults
        preset = linear.options(p) if linear is not None else {}
        defaults.update(preset)
        if p.constraints:
            # a stiff penalty dominates the residual norm: the first Newton step raises it on
            # its way to the solution, and backtracking on that norm crawls (16 damped
            # iterations instead of 4 on sphere_fo_helfrich); full Newton steps, and the time
            # step control retries with a smaller step if Newton fails
            defaults["snes_linesearch_type"] = "basic"
        persistent = {}
        chosen_pc = petsc_options.command_line_options().get(
            self.prefix + "pc_type", p.petsc_options.get("pc_type", preset.get("pc_type", "lu")))
        if solver and chosen_pc in ("lu", "cholesky"):
            defaults["pc_factor_mat_solver_type"] = solver
            if solver == "mumps":
                # MUMPS sizes its workspace from the analysis; numerical pivoting on the
                # compressed cells of a fine 1D mesh (a Q-tensor at 800 P2 cells) needed more
                # (INFOG(1) = -9) and Newton then failed with DIVERGED_LINEAR_SOLVE: allow
                # 200 % more than estimated instead of MUMPS's default 20-35 %. The factor
                # reads it at every factorization, so it stays in the database for the run
                persistent["mat_mumps_icntl_14"] = 200
        if self.matrix_free:
            defaults["snes_mf_operator"] = "true"
            # Eisenstat-Walker forcing terms: a finite-difference operator is accurate to
            # ~1e-8 relative, and GMRES asked for 1e-8 broke down near convergence (60 failed
            # solves on sphere_fo_helfrich; none with EW, 36 s instead of 120 s to t = 0.4)
            defaults["snes_ksp_ew"] = "true"
            # with inexact (EW) linear solves a small Newton update does not mean convergence:
            # judge by the residual only (the vesicle of mesh_file.toml accepted a step whose
            # energy was 5e-6 too low by the step-norm test, and no later step could follow)
            defaults["snes_stol"] = 1e-15
        # the sub-solvers of a fieldsplit preconditioner read their options when it is first
        # set up, at the first linear solve, and MUMPS reads its controls at every
        # factorization: those stay in the database for the run
        for k in [k for k in defaults if k.startswith(("fieldsplit_", "mat_mumps_"))]:
            persistent[k] = defaults.pop(k)
        defaults.update(scheme.options)
        defaults["ts_adapt_type"] = "basic" if adaptive else "none"
        defaults["ts_adapt_dt_min"] = dt_min
        defaults["ts_adapt_dt_max"] = dt_max
        names = petsc_options.set_defaults(self.prefix, defaults)
        # the scene's [petsc] table (wins over our defaults) stays in the database until the
        # first step, so that unused_options() can tell which of its entries nothing read
        self._scene_names = petsc_options.set_defaults(self.prefix, p.petsc_options)
        names = [n for n in names if n not in self._scene_names]
        self._persistent_names = petsc_options.set_defaults(self.prefix, persistent,
                                                            p.petsc_options)
        ts.setProblemType(PETSc.TS.ProblemType.NONLINEAR)
        ts.setEquationType(PETSc.TS.EquationType.IMPLICIT)
        ts.setIFunction(self._ifunction, self._Fvec)
        if self.reuse > 1:
            self._Pmat = p.create_jacobian()   # same sparsity, own values
        if self.matrix_free:
            # -snes_mf_operator: J v ~ (F(x + h v) - F(x)) / h of the SNES function (TS's
            # shifted residual, constraints included); P is ours
            ts.setIJacobian(self._ijacobian, self._Pmat, self._Pmat)
        elif self.rank_one is not None:
            self._shell = PETSc.Mat().createPython(self._Jmat.getSizes(), comm=p.comm)
            self._shell.setPythonContext(self.rank_one)
            self._shell.setUp()
            ts.setIJacobian(self._ijacobian, self._shell,
                            self._Pmat if self.reuse > 1 else self._Jmat)
        elif self.reuse > 1:
            ts.setIJacobian(self._ijacobian, self._Jmat, self._Pmat)
        else:
            ts.setIJacobian(self._ijacobian, self._Jmat, self._Jmat)
        ts.setTime(0.0)
        ts.setTimeStep(dt)
        ts.setMaxTime(1e300)
        ts.setMaxSteps(10**9)
        self.x = compat.petsc_vec(p.y).copy()
        self._set_tolerances(ts, rtol, atol, error_control)
        ts.setSolution(self.x)
        try:
            ts.setFromOptions()
            if linear is not None and linear.configure is not None:
                linear.configure(self, ts.getSNES().getKSP().getPC())
            ts.setUp()
        except PETSc.Error as e:
            self.release_options()
            given = {k: v for k, v in petsc_options.command_line_options().items()
                     if k.startswith(self.prefix)}
            given.update({self.prefix + k: v for k, v in p.petsc_options.items()})
            raise InputError(
                f"PETSc rejects the solver options ({petsc_options.blame(e, given)}): "
                f"{petsc_options.error_message(e)}; check the -{self.prefix}... options or the "
                "scene's [petsc] table") from None
        finally:
            petsc_options.clear(names)
        self.ts = ts

    def _set_tolerances(self, ts, rtol: float, atol: float, error_control: str):
        """time.error_control: which blocks the local error estimate measures.

        "all" (default): every block. mu ~ dE/dq is algebraic (index 1) and fixed by the
        state, so its error is the state's error in a stronger norm; measuring it makes the
        step control stricter (the paper scene at tolerance 1e-3: 85 steps, against 45 steps
        and an energy law off by 6 % without it).
        "differential": u and q only (IDA's suppressalg). For very tight tolerances: Newton's
        error in mu (~ M^-1 F, the residual over the mass matrix) does not shrink with the
        step, and measured on mu it held the estimate above the tolerance at any step and
        drove the step to dt_min (1D P2, 200-400 cells, rtol = atol = 1e-10, BDF4/5, at
        t ~ 0.04). A tolerance of 1e300 removes a component from PETSc's weighted norm."""
        differential = self.p.owned_entries(True)
        if error_control == "all" or len({n in DIFFERENTIAL for n in self.p.names}) < 2:
            ts.setTolerances(rtol=rtol, atol=atol)
            return
        va, vr = self.x.duplicate(), self.x.duplicate()
        a, r = va.getArray(), vr.getArray()
        a[:], r[:] = 1e300, 0.0
        a[differential], r[differential] = atol, rtol
        del a, r
        self._tolerance_vecs = (vr, va)
        ts.setTolerances(rtol=vr, atol=va)

    def unused_options(self) -> list[str]:
        """The user's options under our prefix (command line and [petsc] table) that no
        solver object has read (call after the first step: some are read only by the first
        factorization); the [petsc] entries are removed from the database afterwards."""
        left = petsc_options.unused_prefixed(self.prefix)
        petsc_options.clear(self._scene_names)     # (our persistent ones stay for the run)
        self._scene_names = []
        return left

    def release_options(self):
        petsc_options.clear(self._scene_names + self._persistent_names)
        self._scene_names = []
        self._persistent_names = []

    # -- callbacks ----------------------------------------------------------------------------
    def _load(self, x, xdot=None):
        p = self.p
        x.copy(compat.petsc_vec(p.y))
        p.y.x.scatter_forward()
        if xdot is not None:
            xdot.copy(compat.petsc_vec(p.ydot))
            p.ydot.x.scatter_forward()

    def _ifunction(self, ts, t, x, xdot, F):
        if signals.requested() is not None:
            # a stop was requested: fail this nonlinear solve (on every rank alike, through
            # the global residual norm) so that the step ends quickly and the run stops
            F.set(np.nan)
            return
        t0 = time.perf_counter()
        self._load(x, xdot)
        if self.p.orientation_min()[0] <= 0.0:
            # Folded iterate: fail this nonlinear solve so TS retries with a smaller step.
            self.tangled_iterates += 1
            F.set(np.nan)
            return
        self.p.update_constraints()
        with F.localForm() as f:
            f.set(0.0)
        fem_petsc.assemble_vector(F, self.p._F)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.timings["assemble_F"] += time.perf_counter() - t0

    def _ijacobian(self, ts, t, x, xdot, shift, J, P):
        t0 = time.perf_counter()
        self._load(x, xdot)
        self.p.shift.value = shift
        self.p.update_constraints()
        if self.matrix_free:
            if J != P:
                J.assemble()   # MFFD: takes the current state as its base point
            if self._refresh_preconditioner(ts, shift):
                self.p.assemble_jacobian(P)
            self.timings["assemble_J"] += time.perf_counter() - t0
            return True
        A = self._Jmat
        self.p.assemble_jacobian(A)
        if self.rank_one is not None:
            self._rank_one_update()
            J.assemble()   # (the shell: bumps its state so that the solver sees the new A)
            if P == A:
                return True
        if P != A and self._refresh_preconditioner(ts, shift):
            # re-assembling bumps P's state, so PETSc refactors it; otherwise the factorization
            # of the old P is reused as the preconditioner of GMRES on the exact Jacobian J
            self.p.assemble_jacobian(P)
        self.timings["assemble_J"] += time.perf_counter() - t0
        return True

    def _rank_one_update(self):
        """b_i = dQ_i/du assembled, c_i = lambda k_i / Q0_i (see _RankOne)."""
        lam = self.p.mobility_value
        ro = self.rank_one
        ro.coefs = [lam * cst.modulus / cst.target for cst in self.p.constraints]
        for b, form in zip(ro.vecs, self._dQ):
            with b.localForm() as loc:
                loc.set(0.0)
            fem_petsc.assemble_vector(b, form)
            b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def _refresh_preconditioner(self, ts, shift) -> bool:
        """Rebuild the reused preconditioner every ``reuse`` Jacobians, after a failed nonlinear
        solve (a stale factorization that made GMRES fail would make the retries fail too),
        and when the shift 1/dt changed by more than a factor 2 since it was built."""
        failures = ts.getSNESFailures()
        self._since += 1
        its = ts.getSNES().getKSP().getIterationNumber()   # of the last linear solve
        if self.matrix_free:
            # a stale preconditioner costs only GMRES iterations (one residual each): rebuild
            # when the last linear solve needed many, not on a fixed count
            stale = (its > MF_REBUILD_ITERATIONS or failures != self._failures_seen
                     or self._built_shift is None
                     or not 0.1 <= shift / self._built_shift <= 10.0)
        else:
            # ... and when the last linear solve needed many iterations: at large steps the
            # Jacobian changes within a Newton solve, and a factorization 4 iterations old
            # cost 95 GMRES iterations per Newton step (100 x 100 cells, dt = 0.1)
            stale = (self._since >= self.reuse or failures != self._failures_seen
                     or self._built_shift is None or its > LU_REBUILD_ITERATIONS
                     or not 0.5 <= shift / self._built_shift <= 2.0)
        if stale:
            self._since = 0
            self._failures_seen = failures
            self._built_shift = shift
            self.preconditioner_builds += 1
        return stale

    # -- stepping -----------------------------------------------------------------------------
    def step(self, t: float):
        """One accepted TS step (PETSc retries failed solves with smaller steps); returns
        TS's converged reason (< 0: no step could be taken)."""
        try:
            self.ts.step()
        except PETSc.Error as e:
            self.restore()
            raise RunStopped(
                "petsc-error",
                f"PETSc failed in the step after t={t:.6g}: {petsc_options.error_message(e)} "
                "(if you gave -gf_ts/-gf_snes/-gf_ksp/-gf_pc options, they may not suit this "
                "implicit DAE)", t) from None
        reason = self.ts.getConvergedReason()
        self._load(self.x)
        return reason

    def remember(self):
        """Keep the current (accepted, checked) state to return to if the run stops."""
        if self._good is None:
            self._good = self.x.duplicate()
        self.x.copy(self._good)

    def restore(self):
        if self._good is not None:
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
