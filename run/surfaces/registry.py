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
    schema's; ``from_file``: the mesh comes from surface.file (checked when the scene is)."""

    name: str
    description: str
    build: Callable
    nodes: Callable
    cells: Callable
    flat: bool = False
    own_keys: tuple = ()
    defaults: dict = field(default_factory=dict)
    from_file: bool = False


# -- the periodic rectangle -----------------------------------------------------------------
def _rect_cells(s) -> int:
    nx, ny = s.cells
    return ny if s.symmetry == "y1" else 2 * nx * ny


def _rect_nodes(s, degree: int) -> int:
    nx, ny = s.cells
    # periodic: P1 has a node per vertex, P2 adds one per edge (1D: per cell; 2D: 3 per square)
    return degree * ny if s.symmetry == "y1" else (1 + 3 * (degree - 1)) * nx * ny


def _rect_build(comm, s):
    from run.surfaces.periodic import periodic_rectangle
    return periodic_rectangle(comm, s.size, s.cells, s.symmetry)


# -- closed surfaces ----------------------------------------------------------------------------
def _closed_build(generator):
    def build(comm, s):
        from run.surfaces.closed import closed_surface
        pts = cells = None
        if comm.rank == 0:
            pts, cells = generator(s, s.geometry_degree)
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


def _mesh_gen(s, degree):
    from run.surfaces import meshes
    p, c = meshes.read_msh(s.file)
    if degree == 2 and c.shape[1] != 6:
        raise meshes.MeshError(f"surface.geometry_degree = 2 needs 6-node triangles in "
                               f"{s.file} (it has 3-node ones); use geometry_degree = 1")
    levels = s.refinement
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


_MESH_SIZES: dict = {}


def _mesh_size(s):
    """Vertices and cells of a mesh file (read once, cached), after refinement."""
    key = (str(s.file), s.refinement)
    if key not in _MESH_SIZES:
        from run.surfaces import meshes
        p, c = meshes.read_msh(s.file)
        nv, nc = len(np.unique(c[:, :3])), len(c)
        for _ in range(s.refinement):
            nv, nc = nv + 3 * nc // 2, 4 * nc
        _MESH_SIZES[key] = (nv, nc)
    return _MESH_SIZES[key]


def _closed_kind(name, description, generator, size, **kw):
    return SurfaceKind(name, description, _closed_build(generator),
                       nodes=lambda s, degree: _p_nodes(*size(s), degree),
                       cells=lambda s: size(s)[1], **kw)


SURFACES = Registry("surface kind")
SURFACES.register(SurfaceKind("periodic-rectangle", "flat periodic rectangle [0, Lx) x [0, Ly)",
                              _rect_build, _rect_nodes, _rect_cells, flat=True))
SURFACES.register(_closed_kind("sphere", "sphere of surface.radius (icosphere)", _sphere_gen,
                               _icosphere_size, own_keys=("radius",)))
SURFACES.register(_closed_kind("ellipsoid", "ellipsoid with semi-axes surface.axes",
                               _ellipsoid_gen, _icosphere_size, own_keys=("axes",)))
SURFACES.register(_closed_kind("torus", "ring torus with surface.radii = [R, r]", _torus_gen,
                               _torus_size, own_keys=("radii",)))
# a mesh file is used as it is: its refinements are flat subdivisions, no smoother than it
SURFACES.register(_closed_kind("mesh", "closed triangle mesh from a gmsh file (surface.file)",
                               _mesh_gen, _mesh_size, own_keys=("file",),
                               defaults={"refinement": 0}, from_file=True))
