"""The surface registry: surface.kind -> how to build the reference surface from the scene's
[surface] table, how big its mesh is (from the table alone, before anything is allocated:
the input limits), and which keys and defaults belong to the kind.

dolfinx is imported only when a mesh is built, so the registry is available to the scene's
checks before PETSc and dolfinx start.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gauges.registry import Registry


@dataclass(frozen=True)
class SurfaceKind:
    """One entry of the registry.

    ``build(comm, surface)`` returns the reference surface (periodic.ReferenceSurface or
    closed.ClosedSurface) of a scene's [surface] section; ``nodes(surface, degree)`` the number
    of Lagrange nodes of that degree and ``cells(surface)`` the number of cells, from the
    section alone. ``flat``: the periodic rectangle with in-plane motion (2 Cartesian
    components) rather than a closed surface in R^3; ``own_keys``: the surface.* keys only
    this kind has; ``defaults``: surface.* defaults of this kind that differ from the
    schema's; ``from_file``: the mesh comes from surface.file (checked when the scene is);
    ``sized_by(surface)``: the keys (and values) that set the mesh's size, for the message
    of a mesh beyond the input limits."""

    name: str
    description: str
    build: Callable
    nodes: Callable
    cells: Callable
    flat: bool = False
    own_keys: tuple = ()
    defaults: dict = field(default_factory=dict)
    from_file: bool = False
    sized_by: Callable = lambda s: f"surface.refinement = {s.refinement}"


# -- the periodic rectangle -----------------------------------------------------------------
def _rect_cells(s) -> int:
    nx, ny = s.cells
    return ny if s.symmetry == "y1" else 2 * nx * ny


def _rect_nodes(s, degree: int) -> int:
    nx, ny = s.cells
    # periodic: P1 has a node per vertex, P2 adds one per edge (1D: per cell; 2D: 3 per square)
    return degree * ny if s.symmetry == "y1" else (1 + 3 * (degree - 1)) * nx * ny


def _rect_sized_by(s):
    return f"surface.cells = [{s.cells[0]}, {s.cells[1]}]"


def _rect_build(comm, s):
    from run.surfaces.periodic import periodic_rectangle
    return periodic_rectangle(comm, s.size, s.cells, s.symmetry)


# -- closed surfaces ----------------------------------------------------------------------------
def _closed_build(generator):
    def build(comm, s):
        """Rank 0 makes (or reads) the mesh; a refusal there stops every rank with it."""
        from run.surfaces.closed import closed_surface
        from run.surfaces.meshcheck import MeshError
        pts = cells = err = None
        if comm.rank == 0:
            try:
                pts, cells = generator(s, s.geometry_degree)
            except MeshError as e:
                err = str(e)
        err = comm.bcast(err, root=0)
        if err is not None:
            raise MeshError(err)
        return closed_surface(comm, s.kind, pts, cells, s.geometry_degree)
    return build


def _icosphere_size(s):
    return 10 * 4 ** s.refinement + 2, 20 * 4 ** s.refinement


def _torus_grid(s):
    R, r = s.radii
    n_minor = 6 * 2 ** s.refinement
    return max(3, int(round(n_minor * R / r))), n_minor


def _torus_size(s):
    n_major, n_minor = _torus_grid(s)
    return n_major * n_minor, 2 * n_major * n_minor


def _torus_sized_by(s):
    """The tube has 6 2^l cells around it and R/r times as many go around the axis: an
    extreme ratio, not the refinement, is what makes a torus mesh huge."""
    R, r = s.radii
    n_major, n_minor = _torus_grid(s)
    return (f"surface.radii = [{R:g}, {r:g}] (R/r = {R / r:.3g}: {n_major} cells around the "
            f"axis for {n_minor} around the tube at surface.refinement = {s.refinement})")


def _mesh_sized_by(s):
    return f"surface.refinement = {s.refinement} of a mesh file of " \
        f"{_mesh_size(s)[1] // 4 ** s.refinement} triangles"


def _p_nodes(vertices, cells, degree):
    """Lagrange nodes of degree 1 or 2 on a closed triangulation (edges = 3/2 cells)."""
    return vertices if degree == 1 else vertices + 3 * cells // 2


def _sphere_gen(s, degree):
    from run.surfaces import meshes
    return meshes.sphere(s.radius, s.refinement, degree)


def _ellipsoid_gen(s, degree):
    from run.surfaces import meshes
    return meshes.ellipsoid(s.axes, s.refinement, degree)


def _torus_gen(s, degree):
    from run.surfaces import meshes
    R, r = s.radii
    n_major, n_minor = _torus_grid(s)
    return meshes.torus(R, r, n_major, n_minor, degree)


def mesh_file_keys(name: str, degree: int, refinement: int, ncols: int):
    """surface.geometry_degree and surface.refinement against a mesh file with ``ncols``-node
    triangles: the text of the refusal, or None."""
    if degree == 2 and ncols != 6:
        return (f"surface.geometry_degree = 2 needs 6-node triangles in mesh file {name} (it "
                "has 3-node ones); use geometry_degree = 1, or a file meshed with order 2")
    if degree == 2 and refinement:
        return (f"surface.refinement = {refinement} with surface.geometry_degree = 2: the "
                "subdivided triangles of a mesh file are flat (there is no exact surface to "
                "put their new mid-edge nodes on); use surface.geometry_degree = 1 with "
                "refinement (the file's mid-edge nodes then become vertices, keeping its "
                "curved geometry), or refinement = 0")
    return None


def _mesh_gen(s, degree):
    from run.surfaces import meshes
    p, c = meshes.read_msh(s.file)
    msg = mesh_file_keys(s.file, degree, s.refinement, c.shape[1])
    if msg:
        raise meshes.MeshError(msg)
    levels = s.refinement
    if degree == 1 and c.shape[1] == 6 and levels == 0:
        c = c[:, :3]
        used = np.unique(c)
        remap = -np.ones(len(p), dtype=np.int64)
        remap[used] = np.arange(len(used))
        p, c = p[used], remap[c]
    elif levels:
        p, c = meshes.refine_linear(p, c, levels)
    return meshes.orient_outward(p, c)


def _mesh_size(s):
    """Vertices and cells of a mesh file (its checked copy: run.surfaces.meshes.read_msh),
    after refinement."""
    from run.surfaces import meshes
    p, c = meshes.read_msh(s.file)
    nv, nc = len(np.unique(c[:, :3])), len(c)
    for _ in range(s.refinement):
        nv, nc = nv + 3 * nc // 2, 4 * nc
    return nv, nc


def _closed_kind(name, description, generator, size, **kw):
    return SurfaceKind(name, description, _closed_build(generator),
                       nodes=lambda s, degree: _p_nodes(*size(s), degree),
                       cells=lambda s: size(s)[1], **kw)


SURFACES = Registry("surface kind")
SURFACES.register(SurfaceKind("periodic-rectangle", "flat periodic rectangle [0, Lx) x [0, Ly)",
                              _rect_build, _rect_nodes, _rect_cells, flat=True,
                              sized_by=_rect_sized_by))
SURFACES.register(_closed_kind("sphere", "sphere of surface.radius (icosphere)", _sphere_gen,
                               _icosphere_size, own_keys=("radius",)))
SURFACES.register(_closed_kind("ellipsoid", "ellipsoid with semi-axes surface.axes",
                               _ellipsoid_gen, _icosphere_size, own_keys=("axes",)))
SURFACES.register(_closed_kind("torus", "ring torus with surface.radii = [R, r]", _torus_gen,
                               _torus_size, own_keys=("radii",), sized_by=_torus_sized_by))
# a mesh file is used as it is: its refinements are flat subdivisions, no smoother than it
SURFACES.register(_closed_kind("mesh", "closed triangle mesh from a gmsh file (surface.file)",
                               _mesh_gen, _mesh_size, own_keys=("file",),
                               defaults={"refinement": 0}, from_file=True,
                               sized_by=_mesh_sized_by))
