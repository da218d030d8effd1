"""Reference surfaces: meshes with the topology of the parameter domain and a chart.

DOLFINx has no periodic meshes. The periodic rectangle [0, Lx) x [0, Ly) is built with the
*topology* of a torus (vertices on opposite sides identified) and embedded as a ring torus in
R^3; its y^1-invariant reduction is a periodic interval embedded as a circle in R^2. The
embedding is irrelevant to the model: the chart Jacobian J_Y = dY/dxi of the flat
parameterization is given per cell (DG0), and the geometry (forms.geometry) only uses
reference-cell derivatives. The flat coordinates of every cell are recovered from the
embedded vertices (angles), so no assumption is made on how DOLFINx orders or distributes
cells.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forms.geometry import Chart
from gauges.registry import Registry

# dolfinx (and run.compat) are imported where meshes are built, so that the registry (sizes
# of a scene's mesh, for the input limits) is available before PETSc and dolfinx start.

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

    def interpolate(self, f: fem.Function, fn) -> float:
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


# -- closed surfaces in R^3 ----------------------------------------------------------------------
@dataclass
class ClosedSurface:
    """A closed reference surface in R^3: the mesh is the surface itself, so the chart is
    the mesh's own Jacobian (forms.geometry: J_Y = Jacobian(mesh)) and the reference point of a
    node is its position. Cells are oriented with outward normals (run.meshes)."""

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
    import ufl
    from run.process import compat
    from run.surfaces import meshes
    h = chi = 0
    if comm.rank == 0:
        chi = meshes.check_closed(points, cells)
        h = meshes.edge_length(points, cells)
    h, chi = comm.bcast((h, chi), root=0)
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
    if comm.allreduce(int(flipped.any()), op=__import__("mpi4py").MPI.MAX):
        raise RuntimeError("DOLFINx reordered the nodes of some cells: the orientation of the "
                           "surface would be lost (a bug to report)")
    chart = Chart(J=ufl.Jacobian(mesh), m=3)
    return ClosedSurface(mesh=mesh, chart=chart, kind=kind, geometry_degree=degree, h=h,
                         euler_characteristic=chi, Y0=x[:, 0, :].copy())


def _closed_build(generator):
    def build(comm, scene):
        s = scene["surface"]
        pts = cells = None
        if comm.rank == 0:
            pts, cells = generator(s, s["geometry_degree"])
        return closed_surface(comm, s["kind"], pts, cells, s["geometry_degree"])
    return build


def _icosphere_size(scene):
    lv = scene["surface"]["refinement"]
    return 10 * 4 ** lv + 2, 20 * 4 ** lv


def _torus_grid(s):
    R, r = s["radii"]
    n_minor = 6 * 2 ** s["refinement"]
    return max(3, int(round(n_minor * R / r))), n_minor


def _p_nodes(vertices, cells, degree):
    """Lagrange nodes of degree 1 or 2 on a closed triangulation (edges = 3/2 cells)."""
    return vertices if degree == 1 else vertices + 3 * cells // 2


def _sphere_gen(s, degree):
    from run.surfaces import meshes
    return meshes.sphere(s["radius"], s["refinement"], degree)


def _ellipsoid_gen(s, degree):
    from run.surfaces import meshes
    return meshes.ellipsoid(s["axes"], s["refinement"], degree)


def _torus_gen(s, degree):
    from run.surfaces import meshes
    R, r = s["radii"]
    n_major, n_minor = _torus_grid(s)
    return meshes.torus(R, r, n_major, n_minor, degree)


def _mesh_gen(s, degree):
    from run.surfaces import meshes
    p, c = meshes.read_msh(s["file"])
    if degree == 2 and c.shape[1] != 6:
        raise meshes.MeshError(f"surface.geometry_degree = 2 needs 6-node triangles in "
                               f"{s['file']} (it has 3-node ones); use geometry_degree = 1")
    levels = s["refinement"]
    if degree == 1 and c.shape[1] == 6 and levels == 0:
        c = c[:, :3]
        used = np.unique(c)
        remap = -np.ones(len(p), dtype=np.int64)
        remap[used] = np.arange(len(used))
        p, c = p[used], remap[c]
    elif levels:
        if degree == 2:
            raise meshes.MeshError("surface.refinement of a mesh file gives flat triangles: "
                                   "use geometry_degree = 1 with refinement > 0")
        p, c = meshes.refine_linear(p, c, levels)
    return meshes.orient_outward(p, c)


def _mesh_size(scene):
    """Vertices and cells of a mesh file (read once, cached), after refinement."""
    s = scene["surface"]
    key = (str(s["file"]), s["refinement"])
    if key not in _MESH_SIZES:
        from run.surfaces import meshes
        p, c = meshes.read_msh(s["file"])
        nv, nc = len(np.unique(c[:, :3])), len(c)
        for _ in range(s["refinement"]):
            nv, nc = nv + 3 * nc // 2, 4 * nc
        _MESH_SIZES[key] = (nv, nc)
    return _MESH_SIZES[key]


_MESH_SIZES: dict = {}


# -- the surface registry: scene's surface.kind -> how to build it and how big it is ----------
@dataclass(frozen=True)
class SurfaceKind:
    """One entry of the surface registry.

    ``build(comm, scene)`` returns the ReferenceSurface; ``nodes(scene)`` the number of
    Lagrange nodes of degree ``discretization.degree`` and ``cells(scene)`` the number of
    cells, computed from the scene alone (before anything is allocated, for limits)."""

    name: str
    description: str
    build: object
    nodes: object
    cells: object


def _rect_cells(scene) -> int:
    s = scene["surface"]
    nx, ny = s["cells"]
    return ny if s["symmetry"] == "y1" else 2 * nx * ny


def _rect_nodes(scene) -> int:
    s, k = scene["surface"], scene["discretization"]["degree"]
    nx, ny = s["cells"]
    # periodic: P1 has a node per vertex, P2 adds one per edge (1D: per cell; 2D: 3 per square)
    return k * ny if s["symmetry"] == "y1" else (1 + 3 * (k - 1)) * nx * ny


def _rect_build(comm, scene):
    s = scene["surface"]
    return periodic_rectangle(comm, s["size"], s["cells"], s["symmetry"])


def _closed_kind(name, description, generator, size):
    return SurfaceKind(
        name, description, _closed_build(generator),
        nodes=lambda sc: _p_nodes(*size(sc), sc["discretization"]["degree"]),
        cells=lambda sc: size(sc)[1])


SURFACES = Registry("surface kind")
SURFACES.register(SurfaceKind("periodic-rectangle", "flat periodic rectangle [0, Lx) x [0, Ly)",
                              _rect_build, _rect_nodes, _rect_cells))
SURFACES.register(_closed_kind("sphere", "sphere of surface.radius (icosphere)", _sphere_gen,
                               _icosphere_size))
SURFACES.register(_closed_kind("ellipsoid", "ellipsoid with semi-axes surface.axes",
                               _ellipsoid_gen, _icosphere_size))
SURFACES.register(_closed_kind(
    "torus", "ring torus with surface.radii = [R, r]", _torus_gen,
    lambda sc: (lambda g: (g[0] * g[1], 2 * g[0] * g[1]))(_torus_grid(sc["surface"]))))
SURFACES.register(_closed_kind("mesh", "closed triangle mesh from a gmsh file (surface.file)",
                               _mesh_gen, _mesh_size))
