r"""Errors against a y1-invariant reference solution.

The flat twist is y1-invariant, so one fine 1D (P2) solution is the reference for 1D and 2D
runs alike: ``Reference1D`` evaluates its u, q at any y2 with the reference's own quadratic
interpolation, and ``l2_errors`` integrates |u_h - u_ref|^2 and |q_h - q_ref|^2 over the
reference rectangle (in the material coordinates Y, cell by cell, with the run's own Lagrange
basis), in parallel.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from run.process import compat


def _basis(cell: str, degree: int, X: np.ndarray) -> np.ndarray:
    """Lagrange basis (basix dof order) at reference points X (npts, tdim) -> (npts, ndofs)."""
    if cell == "interval":
        x = X[:, 0]
        l0, l1 = 1 - x, x
        if degree == 1:
            return np.column_stack([l0, l1])
        return np.column_stack([l0 * (2 * l0 - 1), l1 * (2 * l1 - 1), 4 * l0 * l1])
    l1, l2 = X[:, 0], X[:, 1]
    l0 = 1 - l1 - l2
    if degree == 1:
        return np.column_stack([l0, l1, l2])
    return np.column_stack([l0 * (2 * l0 - 1), l1 * (2 * l1 - 1), l2 * (2 * l2 - 1),
                            4 * l1 * l2, 4 * l0 * l2, 4 * l0 * l1])


class Reference1D:
    """Per-cell P2 data of a 1D run at one time, evaluated at any y2 (all ranks hold it)."""

    def __init__(self, problem, t: float, energy: float | None = None):
        if problem.surface.tdim != 1 or problem.degree != 2:
            raise ValueError("the reference is a 1D P2 run")
        self.t, self.energy = t, energy
        pts, data = problem.cell_values()
        comm = problem.comm
        Y = np.concatenate(comm.allgather(pts[:, :, 1]))           # (ncell, 3): v0, v1, mid
        vals = {k: np.concatenate(comm.allgather(data[k])) for k in ("u", "q")}
        self.Ly = problem.surface.size[1]
        self.y0, self.h = Y[:, 0], Y[:, 1] - Y[:, 0]
        lo = np.minimum(self.y0, self.y0 + self.h)
        neg = lo < 0                     # the seam cell, written as [-h, 0]: move it to the end
        self.y0 = np.where(neg, self.y0 + self.Ly, self.y0)
        lo = np.where(neg, lo + self.Ly, lo)
        order = np.argsort(lo)
        self.lo = lo[order]
        self.y0, self.h = self.y0[order], self.h[order]
        self.vals = {k: v[order] for k, v in vals.items()}

    def __call__(self, y2: np.ndarray) -> dict:
        y = np.mod(np.asarray(y2, float), self.Ly)
        idx = np.searchsorted(self.lo, y, side="right") - 1
        wrap = idx < 0
        idx[wrap] = len(self.lo) - 1
        y = np.where(wrap, y + self.Ly, y)
        xi = (y - self.y0[idx]) / self.h[idx]
        # the last cell may start near Ly and wrap: points below its start belong to it + Ly
        B = _basis("interval", 2, xi[:, None])                    # (n, 3)
        return {k: np.einsum("nd,ndc->nc", B, v[idx]) for k, v in self.vals.items()}


def l2_errors(problem, ref: Reference1D, quadrature_degree: int = 8) -> dict:
    """{'u': ||u_h - u_ref||_L2(Y), 'q': ...} over the whole rectangle, and the norms."""
    import basix
    surf = problem.surface
    cell = "interval" if surf.tdim == 1 else "triangle"
    bcell = basix.CellType.interval if cell == "interval" else basix.CellType.triangle
    X, w = basix.make_quadrature(bcell, quadrature_degree)
    B = _basis(cell, problem.degree, X)                            # (nq, nd)
    ncell = len(problem.blocks.cells)
    nodes = np.array([compat.cell_dofs(problem.Vc, c) for c in problem.blocks.cells])
    Yq = surf.Y0[:ncell, None, :] + np.einsum("cij,qj->cqi", surf.JY[:ncell], X)
    if cell == "interval":
        jac = np.abs(surf.JY[:ncell, 1, 0]) * surf.size[0]
    else:
        J = surf.JY[:ncell]
        jac = np.abs(J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0])
    r = ref(Yq[..., 1].ravel())
    out = {}
    for k in ("u", "q"):
        vh = np.einsum("qd,cdm->cqm", B, problem.block(k)[nodes])
        vr = r[k].reshape(vh.shape)
        err = np.einsum("cqm,q,c->", (vh - vr) ** 2, w, jac)
        nrm = np.einsum("cqm,q,c->", vr ** 2, w, jac)
        err, nrm = (problem.comm.allreduce(float(a), op=MPI.SUM) for a in (err, nrm))
        out[k] = float(np.sqrt(err))
        out[k + "_norm"] = float(np.sqrt(nrm))
    return out
