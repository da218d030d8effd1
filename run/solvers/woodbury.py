r"""The factorization of a Jacobian with the dense low-rank part of the global constraints.

A penalty constraint (forms.constraints: area, volume; E_c = k (Q - Q0)^2 / (2 Q0)) puts
lambda c_i'(Q) dQ_i (x) dQ_i into the Jacobian of the momentum row: with k = s E0 / Q0 and
s = 1e6, a rank-one term far larger than the sparse part, with no sparsity. It is not
assembled (run.solvers.jacobian.RankOne applies it on top of the assembled Jacobian A),
so an LU of A alone misses the stiffest direction of the system and GMRES needs a few
iterations more per Newton step.

The Woodbury identity gives the exact inverse of A + B C A_c^T from the LU of A and k extra
triangular solves per Jacobian (k = number of constraints, B = [b_i] the rows' vectors dQ_i,
A_c = [a_i] the columns', C = diag(c_i)):

    (A + B C A_c^T)^-1 x = y0 - Z S^-1 (A_c^T y0),   y0 = A^-1 x,   Z = A^-1 B,
    S = C^-1 + A_c^T Z   (k x k).

``Woodbury`` is a PETSc python PC around the solver's own LU (whatever its options: MUMPS,
block low rank), so the factorization is still reused across Newton iterations and steps;
the vectors b_i, a_i and the coefficients c_i are those of the current Jacobian evaluation
(RankOne.update, which bumps its ``version``), and Z is recomputed lazily at the first
application after an update or a refactorization. The stepper uses it with the assembled operator only (run.solvers.stepper:
under the matrix-free operator with inexact Newton it made the Newton iterations worse).
"""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc


class Woodbury:
    """PETSc python-PC context: ``inner`` is the LU preconditioner of the assembled part,
    ``rank_one`` the run.solvers.jacobian.RankOne whose vectors and coefficients describe
    the low-rank part (updated by the stepper's Jacobian callback)."""

    def __init__(self, inner: PETSc.PC, rank_one):
        self.inner = inner
        self.rank_one = rank_one
        self._Z = None          # A^-1 b_i of the current vectors and factorization
        self._S_inv = None
        self._inner_state = None
        self._version = None    # rank_one.version Z was built for (None: build it again)

    # -- PETSc PC interface ----------------------------------------------------------------
    def setUp(self, pc):
        A, P = pc.getOperators()
        self.inner.setOperators(A, P)
        self.inner.setUp()
        state = P.stateGet()
        if state != self._inner_state:      # P was reassembled: PETSc refactored it
            self._inner_state = state
            self._version = None

    def _build(self):
        r = self.rank_one
        B, Ac, c = r.vecs, r.cols, np.asarray(r.coefs, dtype=float)
        if self._Z is None or len(self._Z) != len(B):
            self._Z = [b.duplicate() for b in B]     # (kept: rebuilt in place afterwards)
        for b, z in zip(B, self._Z):
            self.inner.apply(b, z)
        # (apply builds only with a non-zero coefficient: the constraints are active)
        S = np.diag(1.0 / c) + np.array([[a.dot(z) for z in self._Z] for a in Ac])
        self._S_inv = np.linalg.inv(S)

    def apply(self, pc, x, y):
        self.inner.apply(x, y)
        if not any(self.rank_one.coefs):
            return
        if self._version != self.rank_one.version:
            self._build()
            self._version = self.rank_one.version
        w = np.array([a.dot(y) for a in self.rank_one.cols])
        coef = self._S_inv @ w
        for z, s in zip(self._Z, coef):
            y.axpy(-s, z)

    def view(self, pc, viewer):
        viewer.printfASCII("Woodbury correction of the constraints' rank-one part around:\n")
        self.inner.view(viewer)


def wrap(ksp: PETSc.KSP, rank_one) -> Woodbury:
    """Put a Woodbury PC around the KSP's configured (LU) PC; returns its context."""
    inner = ksp.getPC()
    pc = PETSc.PC().create(ksp.getComm())
    pc.setType(PETSc.PC.Type.PYTHON)
    ctx = Woodbury(inner, rank_one)
    pc.setPythonContext(ctx)
    ksp.setPC(pc)
    return ctx
