"""The flat periodic rectangle [0, Lx) x [0, Ly) and its y^1-invariant reduction.

DOLFINx has no periodic meshes. The rectangle is built with the *topology* of a torus
(vertices on opposite sides identified) and embedded as a ring torus in R^3; its
y^1-invariant reduction is a periodic interval embedded as a circle in R^2. The embedding is
irrelevant to the model: the chart Jacobian J_Y = dY/dxi of the flat parameterization is
given per cell (DG0), and the geometry (forms.geometry) only uses reference-cell
derivatives. The flat coordinates of every cell are recovered from the embedded vertices
(angles), so no assumption is made on how DOLFINx orders or distributes cells.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forms.geometry import Chart

R_TORUS, r_TORUS = 2.0, 1.0  # embedding radii; any values with R > r work

@dataclass
class ReferenceSurface:
    """A reference mesh, its chart, and the flat geometry of each local cell."""

    mesh: object
    chart: Chart
    size: tuple[float, float]          # (Lx, Ly)
    cells: tuple[int, int]             # (nx, ny); nx is the picture resolution in 1D
    symmetry: str                      # "y1" (1D reduction) or "none"
    Y0: np.ndarray                     # (ncells_local+ghosts, 2) flat coords of local vertex 0
    JY: np.ndarray                     # (ncells_local+ghosts, 2, tdim) chart Jacobian per cell
    J_function: object                 # DG0 field (dolfinx Function) holding JY

    @property
    def tdim(self) -> int:
        return self.mesh.topology.dim

    @property
    def reduced(self) -> bool:
        return self.symmetry == "y1"

    def flat_points(self, V) -> np.ndarray:
        """Flat coordinates (y1, y2) of the dof points of V on every local cell.

        Shape (ncells_local+ghosts, ndofs_per_cell, 2). For the 1D reduction y1 = 0.
        """
        from run.process import compat
        X_ref = compat.interpolation_points(V)[:, : self.tdim]
        return self.Y0[:, None, :] + np.einsum("cij,pj->cpi", self.JY, X_ref)

    def interpolate(self, f, fn) -> float:
        """Set a (blocked) Lagrange function from ``fn(points (n, 2)) -> (n, bs)`` evaluated
        at the flat coordinates of its dof points, cell by cell.

        Returns the largest disagreement between the values that neighbouring cells give a
        shared dof, over all ranks: non-zero means ``fn`` is not periodic.
        """
        from mpi4py import MPI
        from run.process import compat
        V = f.function_space
        bs = V.dofmap.index_map_bs
        pts = self.flat_points(V)
        ncell, nd, _ = pts.shape
        vals = np.asarray(fn(pts.reshape(-1, 2)), dtype=float).reshape(ncell * nd, bs)
        nodes = np.concatenate([compat.cell_dofs(V, c) for c in range(ncell)])
        arr = f.x.array.reshape(-1, bs)
        arr[nodes] = vals
        mismatch = float(np.max(np.abs(arr[nodes] - vals), initial=0.0))
        f.x.scatter_forward()
        return self.mesh.comm.allreduce(mismatch, op=MPI.MAX)


def _wrap(d, L):
    """Periodic difference in (-L/2, L/2]."""
    return d - L * np.round(d / L)


def _snap(y, L):
    """Coordinates in [0, L), with round-off near L mapped to 0."""
    y = np.mod(y, L)
    y[np.isclose(y, L, rtol=0, atol=1e-12 * L)] = 0.0
    return y


def periodic_rectangle(comm, size, cells, symmetry: str = "none") -> ReferenceSurface:
    """Periodic rectangle [0, Lx) x [0, Ly) with nx x ny cells (squares cut into 2 triangles).

    symmetry = "y1": the y^1-invariant reduction, a periodic interval of ny cells along y^2.
    """
    from dolfinx import fem
    from run.process import compat
    Lx, Ly = (float(s) for s in size)
    nx, ny = (int(n) for n in cells)
    if symmetry == "y1":
        phi = 2 * np.pi * np.arange(ny) / ny
        x = np.column_stack([R_TORUS * np.cos(phi), R_TORUS * np.sin(phi)])
        topo = np.column_stack([np.arange(ny), (np.arange(ny) + 1) % ny])
        mesh = compat.create_mesh(comm, topo, x, "interval", 2)
    else:
        i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
        i, j = i.ravel(), j.ravel()
        th, ph = 2 * np.pi * i / nx, 2 * np.pi * j / ny
        x = np.column_stack([(R_TORUS + r_TORUS * np.cos(ph)) * np.cos(th),
                             (R_TORUS + r_TORUS * np.cos(ph)) * np.sin(th),
                             r_TORUS * np.sin(ph)])
        v = lambda a, b: (b % ny) * nx + (a % nx)  # noqa: E731
        ci, cj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
        ci, cj = ci.ravel(), cj.ravel()
        lower = np.column_stack([v(ci, cj), v(ci + 1, cj), v(ci + 1, cj + 1)])
        upper = np.column_stack([v(ci, cj), v(ci + 1, cj + 1), v(ci, cj + 1)])
        topo = np.vstack([lower, upper])
        mesh = compat.create_mesh(comm, topo, x, "triangle", 3)

    # Flat coordinates of every local cell's vertices, from the embedding.
    tdim = mesh.topology.dim
    ncell = compat.num_cells_local(mesh, ghosts=True)
    gdm = compat.geometry_dofmap(mesh)[:ncell]
    p = mesh.geometry.x[gdm]  # (ncell, nv, 3)
    if symmetry == "y1":
        phi = np.arctan2(p[..., 1], p[..., 0])
        Y = np.stack([np.zeros_like(phi), phi / (2 * np.pi) * Ly], axis=-1)
        L = np.array([np.inf, Ly])
    else:
        th = np.arctan2(p[..., 1], p[..., 0])
        ph = np.arctan2(p[..., 2], np.hypot(p[..., 0], p[..., 1]) - R_TORUS)
        Y = np.stack([th / (2 * np.pi) * Lx, ph / (2 * np.pi) * Ly], axis=-1)
        L = np.array([Lx, Ly])
    Y0 = Y[:, 0, :].copy()
    dY = Y[:, 1:, :] - Y[:, :1, :]
    for k in range(2):
        if np.isfinite(L[k]):
            dY[..., k] = _wrap(dY[..., k], L[k])
            Y0[:, k] = _snap(Y0[:, k], L[k])
    JY = np.transpose(dY, (0, 2, 1))  # (ncell, 2, tdim): columns are edge vectors

    el = compat.element(mesh, "DG", 0, shape=(2, tdim))
    VJ = compat.function_space(mesh, el)
    J = fem.Function(VJ, name="J_Y")
    bs = 2 * tdim
    for c in range(ncell):
        d = compat.cell_dofs(VJ, c)[0]
        J.x.array[d * bs:(d + 1) * bs] = JY[c].ravel()
    J.x.scatter_forward()

    if symmetry == "y1":
        chart = Chart(J=J, m=2, fixed=((1.0, 0.0),), weight=Lx)
    else:
        chart = Chart(J=J, m=2)
    return ReferenceSurface(mesh=mesh, chart=chart, size=(Lx, Ly), cells=(nx, ny),
                            symmetry=symmetry, Y0=Y0, JY=JY, J_function=J)


