"""The Jacobian of a Newton step and its reuse.

``Refresh`` decides when the reused preconditioner (an LU factorization, or the assembled
Jacobian under a matrix-free operator) is rebuilt; ``RankOne`` applies the dense rank-one
parts of the global constraints' Jacobian (forms.constraints) on top of the assembled one.
"""
from __future__ import annotations

import dolfinx.fem.petsc as fem_petsc
from petsc4py import PETSc

#: matrix-free operator: rebuild the preconditioner after a linear solve with more iterations
MF_REBUILD_ITERATIONS = 15
#: assembled operator with a reused factorization: rebuild it after a linear solve with more
#: (a fresh LU needs 1-5)
LU_REBUILD_ITERATIONS = 20


def reuse_interval(requested: int, linear, tdim: int) -> int:
    """Newton iterations between preconditioner builds: solver.reuse_preconditioner, or
    where it is 0 (automatic) the linear solver's own (run.solvers.linear), else 1 in 1D
    (plain LU is cheap there) and 5 in 2D (the factorization dominates)."""
    if requested:
        return int(requested)
    if linear is not None and linear.reuse is not None:
        return linear.reuse
    return 1 if tdim == 1 else 5


class Refresh:
    """When to rebuild the reused preconditioner: every ``reuse`` Jacobians, after a failed
    nonlinear solve (a stale factorization that made GMRES fail would make the retries fail
    too), when the last linear solve needed many iterations (at large steps the Jacobian
    changes within a Newton solve), and when the shift 1/dt changed by more than a factor 2
    since it was built. Under a matrix-free operator a stale preconditioner costs only GMRES
    iterations (one residual each): rebuild on the iterations and 10x shift changes only."""

    def __init__(self, reuse: int, matrix_free: bool):
        self.reuse, self.matrix_free = reuse, matrix_free
        self._since, self._failures_seen, self._built_shift = 0, 0, None
        self.builds = 0
        #: after a restart: the last linear solve's iterations before the checkpoint (the
        #: new KSP has done none yet)
        self.last_iterations: int | None = None

    def state(self, its: int) -> list:
        """For a checkpoint: the counters, and ``its``, the last linear solve's iterations
        at the boundary."""
        if self.last_iterations is not None:
            its = self.last_iterations
        return [self._since, self._failures_seen, self._built_shift, self.builds, its]

    def set_state(self, s: list):
        self._since, self._failures_seen, self._built_shift, self.builds, \
            self.last_iterations = s

    def __call__(self, ts, shift) -> bool:
        failures = ts.getSNESFailures()
        self._since += 1
        its = ts.getSNES().getKSP().getIterationNumber()   # of the last linear solve
        if self.last_iterations is not None:
            its, self.last_iterations = self.last_iterations, None
        if self.matrix_free:
            stale = (its > MF_REBUILD_ITERATIONS or failures != self._failures_seen
                     or self._built_shift is None
                     or not 0.1 <= shift / self._built_shift <= 10.0)
        else:
            stale = (self._since >= self.reuse or failures != self._failures_seen
                     or self._built_shift is None or its > LU_REBUILD_ITERATIONS
                     or not 0.5 <= shift / self._built_shift <= 2.0)
        if stale:
            self._since = 0
            self._failures_seen = failures
            self._built_shift = shift
            self.builds += 1
        return stale


class RankOne:
    """MatPython context: A x + sum_i c_i b_i (b_i . x), the Jacobian of a residual with
    global penalty terms c(Q) dQ/dX (forms.constraints) whose dense rank-one parts are not
    assembled; the assembled A preconditions it (GMRES needs a couple more iterations).
    ``dQ``: the compiled variations dQ_i/dX[W] in the momentum row's test function (the
    vectors b_i), ``dQ_cols`` those in the displacement's (the columns a_i; None: a_i = b_i,
    the material observer, whose momentum row is the displacement's)."""

    def __init__(self, A, dQ: list, dQ_cols: list | None = None):
        self.A = A
        self.forms = dQ
        self.col_forms = dQ_cols
        self.vecs = [fem_petsc.create_vector(f) for f in dQ]
        self.cols = self.vecs if dQ_cols is None else \
            [fem_petsc.create_vector(f) for f in dQ_cols]
        self.coefs = []
        #: bumped by every update (the Woodbury preconditioner rebuilds what it derived)
        self.version = 0

    def mult(self, mat, x, y):
        self.A.mult(x, y)
        for b, a, c in zip(self.vecs, self.cols, self.coefs):
            y.axpy(c * a.dot(x), b)

    def update(self, mobility: float, constraints):
        """b_i = dQ_i/du assembled at the state, c_i = lambda k_i / Q0_i."""
        self.coefs = [mobility * cst.modulus / cst.target for cst in constraints]
        self.version += 1
        pairs = list(zip(self.vecs, self.forms))
        if self.col_forms is not None:
            pairs += list(zip(self.cols, self.col_forms))
        for b, form in pairs:
            with b.localForm() as loc:
                loc.set(0.0)
            fem_petsc.assemble_vector(b, form)
            b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
