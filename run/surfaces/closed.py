"""Closed reference surfaces in R^3 (sphere, ellipsoid, torus, gmsh meshes): the mesh is the
surface itself, distributed from rank 0's arrays with its orientation checked."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forms.geometry import Chart

@dataclass
class ClosedSurface:
    """A closed reference surface in R^3: the mesh is the surface itself, so the chart is
    the mesh's own Jacobian (forms.geometry: J_Y = Jacobian(mesh)) and the reference point of a
    node is its position. Cells are oriented with outward normals (run.surfaces.meshes)."""

    mesh: object
    chart: Chart
    kind: str
    geometry_degree: int
    h: float                           # mean edge length of the reference mesh
    euler_characteristic: int
    Y0: np.ndarray                     # (ncells_local+ghosts, 3) first node of each cell
    symmetry: str = "none"
    reduced: bool = False

    @property
    def tdim(self) -> int:
        return 2

    def dof_points(self, V) -> np.ndarray:
        """Reference (Cartesian) coordinates of the dof points of V (owned + ghost)."""
        from run.process import compat
        return compat.dof_coordinates(V)[:, :3]

    def interpolate(self, f, fn) -> float:
        """Set a (blocked) Lagrange function from ``fn(points (n, 3)) -> (n, bs)`` at its dof
        points; returns 0 (there is no periodic identification to check)."""
        V = f.function_space
        bs = V.dofmap.index_map_bs
        vals = np.asarray(fn(self.dof_points(V)), dtype=float).reshape(-1, bs)
        f.x.array[:] = vals.reshape(-1)
        f.x.scatter_forward()
        return 0.0


def closed_surface(comm, kind: str, points, cells, degree: int) -> ClosedSurface:
    """Distribute a closed mesh (rank 0's arrays) and check that DOLFINx kept each cell's
    orientation (the normal (X_1 - X_0) x (X_2 - X_0) outwards)."""
    from mpi4py import MPI
    from run.process import compat
    from run.surfaces import meshes
    h = chi = 0
    err = None
    if comm.rank == 0:
        try:
            chi = meshes.check_closed(points, cells, f"the {kind} mesh")
            h = meshes.edge_length(points, cells)
        except meshes.MeshError as e:
            err = str(e)
    h, chi, err = comm.bcast((h, chi, err), root=0)
    if err is not None:         # every rank stops with rank 0's refusal
        raise meshes.MeshError(err)
    mesh = compat.create_mesh(comm, cells, points, "triangle", 3, degree=degree, ghosts=True)
    ncell = compat.num_cells_local(mesh, ghosts=True)
    gdm = compat.geometry_dofmap(mesh)[:ncell]
    x = mesh.geometry.x[gdm]                 # (ncell, nodes, 3)
    # orientation against the input cell (DOLFINx may reorder the nodes of a cell)
    orig = compat.original_cell_index(mesh)[:ncell]
    mine = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    allcells = comm.bcast(np.asarray(cells[:, :3]) if comm.rank == 0 else None, root=0)
    allpts = comm.bcast(np.asarray(points) if comm.rank == 0 else None, root=0)
    ref = allpts[allcells[orig]]
    theirs = np.cross(ref[:, 1] - ref[:, 0], ref[:, 2] - ref[:, 0])
    flipped = np.einsum("ij,ij->i", mine, theirs) < 0
    if comm.allreduce(int(flipped.any()), op=MPI.MAX):
        raise RuntimeError("DOLFINx reordered the nodes of some cells: the orientation of the "
                           "surface would be lost (a bug to report)")
    chart = Chart.of_mesh(mesh, 3)
    return ClosedSurface(mesh=mesh, chart=chart, kind=kind, geometry_degree=degree, h=h,
                         euler_characteristic=chi, Y0=x[:, 0, :].copy())


