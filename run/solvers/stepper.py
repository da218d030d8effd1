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
run.process.signals) is turned into failed solves the same way, so that every rank leaves the step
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
from run.process.errors import InputError, RunStopped
from run.solvers.jacobian import RankOne, Refresh, reuse_interval
from run.solvers.linear import DIFFERENTIAL
from run.solvers import stepstate
from run.solvers.options import overridden_option, scheme_used, stepper_options
from run.solvers import woodbury


class TimeStepper(stepstate.Checkpointable):
    """PETSc TS on the residual and Jacobian of a GradientFlow (run.problem): ``scheme``
    (run.solvers.schemes), the first step ``dt``, adaptivity with its tolerances and step
    bounds, ``matrix_free`` (GMRES on finite differences of the residual, preconditioned by
    the reused assembled Jacobian), ``error_control`` (time.error_control), the ``linear``
    solver (run.solvers.linear), ``reuse`` Newton iterations between preconditioner builds
    (run.solvers.jacobian.reuse_interval; None: its default) and the scene's [petsc] table."""

    def __init__(self, problem, scheme, dt: float, adaptive: bool, rtol: float, atol: float,
                 dt_min: float, dt_max: float, matrix_free: bool = False,
                 error_control: str = "all", linear=None, reuse: int | None = None,
                 petsc_table: dict | None = None):
        self.p = p = problem
        self.reuse = reuse or reuse_interval(0, None, p.surface.tdim)
        self.petsc_table = dict(petsc_table or {})
        # on closed surfaces a Jacobian costs hundreds of residuals and GMRES needs a handful;
        # an inexact compiled Jacobian (the geometry-frozen preconditioner) is only ever a
        # preconditioner: the Newton operator is then matrix-free
        self.matrix_free = (bool(matrix_free) and self.reuse > 1) or not p.exact_jacobian
        self.prefix = p.prefix
        self.refresh = Refresh(self.reuse, self.matrix_free)
        self.tangled_iterates = 0
        self.timings = {"assemble_F": 0.0, "assemble_J": 0.0}
        self.F_vec = fem_petsc.create_vector(p.F)
        self.J_mat = p.create_jacobian()
        # the reused (or geometry-frozen) preconditioner: the Jacobian's sparsity, own values
        self.P_mat = p.create_jacobian() if self.reuse > 1 or self.matrix_free else None
        self._good = None
        self.init_boundary()
        # the constraints' dense rank-one part, applied on top of the assembled Jacobian and
        # put into its LU preconditioner by the Woodbury identity (the matrix-free operator
        # differences the whole residual, constraints included)
        self.rank_one = RankOne(
            self.J_mat, [compat.compile_form(dQ) for dQ in p.dQ_forms],
            None if p.dQ_cols is p.dQ_forms else [compat.compile_form(a) for a in p.dQ_cols]) \
            if p.constraints and not self.matrix_free else None
        self.woodbury = None
        refused = overridden_option(self.prefix, self.petsc_table, scheme)
        if refused:
            raise InputError(refused)
        defaults, persistent = stepper_options(
            p, scheme, adaptive, dt_min, dt_max, linear, self.matrix_free,
            plain_lu=self.reuse == 1 and self.rank_one is None, petsc_table=self.petsc_table)
        names = petsc_options.set_defaults(self.prefix, defaults)
        # the scene's [petsc] table (wins over our defaults) stays in the database until the
        # first step, so that unused_options() can tell which of its entries nothing read
        self._scene_names = petsc_options.set_defaults(self.prefix, self.petsc_table)
        names = [n for n in names if n not in self._scene_names]
        self._persistent_names = petsc_options.set_defaults(self.prefix, persistent,
                                                            self.petsc_table)
        ts = PETSc.TS().create(p.comm)
        ts.setOptionsPrefix(self.prefix)
        ts.setProblemType(PETSc.TS.ProblemType.NONLINEAR)
        ts.setEquationType(PETSc.TS.EquationType.IMPLICIT)
        ts.setIFunction(self._ifunction, self.F_vec)
        ts.setIJacobian(self._ijacobian, *self._operators())
        ts.setTime(0.0)
        ts.setTimeStep(dt)
        ts.setMaxTime(1e300)
        ts.setMaxSteps(10**9)
        self.x = compat.petsc_vec(p.y).copy()
        self._set_tolerances(ts, rtol, atol, error_control)
        ts.setSolution(self.x)
        try:
            ts.setFromOptions()
            if scheme.iterations:
                ts.getSNES().setConvergenceTest(_FixedIterations(scheme.iterations))
            if linear is not None and linear.configure is not None:
                linear.configure(self, ts.getSNES().getKSP().getPC())
            ksp = ts.getSNES().getKSP()
            # the Woodbury correction makes the LU of the assembled part exact for the shell
            # operator (one Krylov iteration per Newton step). Not under the matrix-free
            # operator: with inexact (EW) Newton the first Krylov iterate then already meets
            # the forcing term and Newton takes the stale factorization's steps (FO-Helfrich
            # sphere, t = 0 to 0.3: 671 Newton iterations and 8 failed solves, against 464
            # and 1 without it; docs/linear_implicit.md)
            if (self.rank_one is not None
                    and ksp.getPC().getType() in ("lu", "cholesky")):
                self.woodbury = woodbury.wrap(ksp, self.rank_one)
            ts.setUp()
            #: what PETSc steps with (summary.json's scheme; a -gf_ts_type override shows here)
            self.scheme_used = scheme_used(ts, self.prefix, scheme)
            self._start_up_scheme(ts, adaptive)
        except PETSc.Error as e:
            self.release_options()
            given = {k: v for k, v in petsc_options.command_line_options().items()
                     if k.startswith(self.prefix)}
            given.update({self.prefix + k: v for k, v in self.petsc_table.items()})
            raise InputError(
                f"PETSc rejects the solver options ({petsc_options.blame(e, given)}): "
                f"{petsc_options.error_message(e)}; check the -{self.prefix}... options or the "
                "scene's [petsc] table") from None
        finally:
            petsc_options.clear(names)
        self.ts = ts

    def _operators(self):
        """(J, P) of the Newton steps: the MFFD operator (PETSc's, from -snes_mf_operator)
        with our P; the rank-one shell around the assembled Jacobian; the Jacobian with a
        reused P; or the Jacobian alone."""
        P = self.P_mat if self.P_mat is not None else self.J_mat
        if self.matrix_free:
            # -snes_mf_operator: J v ~ (F(x + h v) - F(x)) / h of the SNES function (TS's
            # shifted residual, constraints included); P is ours
            return self.P_mat, self.P_mat
        if self.rank_one is not None:
            self.shell = PETSc.Mat().createPython(self.J_mat.getSizes(), comm=self.p.comm)
            self.shell.setPythonContext(self.rank_one)
            self.shell.setUp()
            return self.shell, P
        return self.J_mat, P

    def _set_tolerances(self, ts, rtol: float, atol: float, error_control: str):
        """time.error_control: which blocks the local error estimate measures.

        "all" (the material observer's default): every block. mu ~ dE/dq is algebraic (index
        1) and fixed by the state, so its error is the state's error in a stronger norm; measuring it makes the
        step control stricter (and the energy law hold better, docs/schemes.md).
        "differential" (the default of an observer on a closed surface and of atol below
        Newton's, run.scene.Scene.error_control): u and q only (IDA's suppressalg). For very tight tolerances: Newton's
        error in mu (~ M^-1 F, the residual over the mass matrix) does not shrink with the
        step, and measured on mu it can hold the estimate above the tolerance at any step and
        drive the step to dt_min. A tolerance of 1e300 removes a component from PETSc's
        weighted norm.
        With "all", the first step of a multistep scheme measures u and q only
        (_start_up_scheme)."""
        self._tols = (rtol, atol)
        self._start_up = False
        if len({n in DIFFERENTIAL for n in self.p.names}) < 2:
            ts.setTolerances(rtol=rtol, atol=atol)
            return
        self._tolerance_vecs = (self.x.duplicate(), self.x.duplicate())
        self._measure(every_block=error_control == "all")
        ts.setTolerances(rtol=self._tolerance_vecs[0], atol=self._tolerance_vecs[1])
        self._start_up = error_control == "all"

    def _measure(self, every_block: bool):
        vr, va = self._tolerance_vecs
        rtol, atol = self._tols
        if every_block:
            vr.set(rtol)
            va.set(atol)
            return
        differential = self.p.owned_entries(True)
        a, r = va.getArray(), vr.getArray()
        a[:], r[:] = 1e300, 0.0
        a[differential], r[differential] = atol, rtol
        del a, r

    def _start_up_scheme(self, ts, adaptive: bool):
        """"all", adaptive steps and a multistep scheme (TSBDF): the first step measures u and
        q only, and the scheme restarts from its result (step), so that no estimate of the
        algebraic blocks involves the initial state (TSBDF of order k would estimate its
        first k + 1 steps from histories that contain t = 0; TSBEULER has no estimate for its
        first step; fixed steps use no estimate). The interpolated initial data carry a
        grid-scale part in the stiffest modes (decay rates ~ h^-4 for the convected gauges),
        which the first implicit step damps below the tolerance in u and q; mu, a
        second-order operator of q, sees it amplified by ~ h^-2, and its estimate stays at
        that part's size until dt ~ 1/rate, which can be below dt_min."""
        self._start_up = self._start_up and adaptive and ts.getType() == PETSc.TS.Type.BDF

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
        fem_petsc.assemble_vector(F, self.p.F)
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
            if self.refresh(ts, shift):
                self.p.assemble_jacobian(P)
                self._P_built(x, xdot, shift)
            self.timings["assemble_J"] += time.perf_counter() - t0
            return True
        A = self.J_mat
        self.p.assemble_jacobian(A)
        if P == A and self._P_first is None:
            self._P_first = (x.copy(), xdot.copy(), float(shift))   # (the LU's analysis)
        if self.rank_one is not None:
            self.rank_one.update(self.p.mobility_value, self.p.constraints)
            J.assemble()   # (the shell: bumps its state so that the solver sees the new A)
        if P != A and self.refresh(ts, shift):
            # re-assembling bumps P's state, so PETSc refactors it; otherwise the factorization
            # of the old P is reused as the preconditioner of GMRES on the exact Jacobian J
            self.p.assemble_jacobian(P)
            self._P_built(x, xdot, shift)
        self.timings["assemble_J"] += time.perf_counter() - t0
        return True

    # -- stepping -----------------------------------------------------------------------------
    def step(self, t: float):
        """One accepted TS step (PETSc retries failed solves with smaller steps); returns
        TS's converged reason (< 0: no step could be taken)."""
        self._stepped = True
        first = self._start_up and self.ts.getStepNumber() == 0    # (again after a rollback)
        if first:
            self._measure(every_block=False)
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
        if first and self.ts.getStepNumber() >= 1:
            self._measure(every_block=True)
            self.ts.restartStep()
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
                "preconditioner_builds": self.refresh.builds}


class _FixedIterations:
    """SNES convergence test of a linearly implicit step (run.solvers.schemes): converged
    after ``m`` iterations on the step's one Jacobian, or earlier at the SNES's absolute
    tolerance; a non-finite residual (a folded iterate, a stop request) fails the solve, so
    TS retries with a smaller step."""

    def __init__(self, m: int):
        self.m = m

    def __call__(self, snes, its, norms):
        fnorm = norms[2]
        reason = PETSc.SNES.ConvergedReason
        if not np.isfinite(fnorm):
            return reason.DIVERGED_FNORM_NAN
        if fnorm <= snes.getTolerances()[1]:
            return reason.CONVERGED_FNORM_ABS
        if its >= self.m:
            return reason.CONVERGED_ITS
        return reason.ITERATING
