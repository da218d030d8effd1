"""Triangle meshes of closed surfaces, built in numpy (no gmsh needed at run time).

Every generator returns ``(points, cells)`` with ``points`` (n, 3) and ``cells`` (m, 3) or,
for curved (P2) triangles, (m, 6) in DOLFINx's node order v0, v1, v2, mid(v1, v2),
mid(v0, v2), mid(v0, v1). Cells are oriented consistently, with the normal
(X_1 - X_0) x (X_2 - X_0) pointing outwards, and mid-edge nodes of curved triangles lie on
the exact surface.

* ``icosphere(level)``: an icosahedron subdivided ``level`` times (10 * 4^level + 2 vertices),
  vertices projected to the unit sphere; ``ellipsoid`` maps it by (x, y, z) -> (a x, b y, c z).
* ``torus(R, r, n_major, n_minor)``: a structured grid in the two angles.
* ``read_msh(path)``: a gmsh file (MSH 2.2 or 4.1, ASCII; run.surfaces.gmsh), 3- or 6-node
  triangles, checked (run.surfaces.meshcheck).
"""
from __future__ import annotations

import math
import os
import stat

import numpy as np

from run.surfaces import gmsh, meshcheck
from run.surfaces.meshcheck import MeshError  # noqa: F401  (raised by the readers and checks)

GMSH_TO_DOLFINX_P2 = [0, 1, 2, 4, 5, 3]   # gmsh: v0 v1 v2 m01 m12 m20


# -- subdivision and curved triangles ---------------------------------------------------------
def _edges(cells):
    """Unique undirected edges and, per cell, the index of its edges (e0 = (v1, v2),
    e1 = (v0, v2), e2 = (v0, v1), DOLFINx's local edge order)."""
    local = [(1, 2), (0, 2), (0, 1)]
    e = np.concatenate([np.sort(cells[:, list(p)], axis=1) for p in local])
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    return uniq, inv.reshape(3, -1).T


def subdivide(points, cells, project=None):
    """Split every triangle into four at its edge midpoints (optionally projected)."""
    edges, cell_edges = _edges(cells)
    mid = 0.5 * (points[edges[:, 0]] + points[edges[:, 1]])
    if project is not None:
        mid = project(mid)
    n = len(points)
    pts = np.vstack([points, mid])
    m0, m1, m2 = (n + cell_edges[:, k] for k in range(3))   # opposite v0, v1, v2
    v0, v1, v2 = cells.T
    new = np.concatenate([np.column_stack(c) for c in (
        (v0, m2, m1), (m2, v1, m0), (m1, m0, v2), (m0, m1, m2))])
    return pts, new


def curved(points, cells, mid_points):
    """P2 triangles: append mid-edge nodes ``mid_points(edges)`` (on the exact surface)."""
    edges, cell_edges = _edges(cells)
    mids = mid_points(edges)
    n = len(points)
    return np.vstack([points, mids]), np.column_stack([cells, n + cell_edges])


def _unit(p):
    return p / np.linalg.norm(p, axis=1)[:, None]


# -- the surfaces -------------------------------------------------------------------------------
def icosahedron():
    t = (1.0 + math.sqrt(5.0)) / 2.0
    p = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                 dtype=float)
    c = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    return _unit(p), c


def icosphere(level: int, degree: int = 1):
    """Unit sphere: the icosahedron subdivided ``level`` times, projected."""
    p, c = icosahedron()
    for _ in range(level):
        p, c = subdivide(p, c, project=_unit)
    if degree == 2:
        p, c = curved(p, c, lambda e: _unit(0.5 * (p[e[:, 0]] + p[e[:, 1]])))
    return orient_outward(p, c)


def ellipsoid(axes, level: int, degree: int = 1):
    """(x/a)^2 + (y/b)^2 + (z/c)^2 = 1 from the unit icosphere (nodes on the surface)."""
    p, c = icosphere(level, degree)
    return orient_outward(p * np.asarray(axes, float)[None, :], c)


def sphere(radius, level: int, degree: int = 1):
    p, c = icosphere(level, degree)
    return p * float(radius), c


def torus(R: float, r: float, n_major: int, n_minor: int, degree: int = 1):
    """Ring torus with radii R > r, a structured grid of 2 n_major n_minor triangles."""
    def point(theta, phi):
        return np.column_stack([(R + r * np.cos(phi)) * np.cos(theta),
                                (R + r * np.cos(phi)) * np.sin(theta), r * np.sin(phi)])
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    i, j = i.ravel(), j.ravel()
    angles = np.column_stack([2 * np.pi * i / n_major, 2 * np.pi * j / n_minor])
    p = point(angles[:, 0], angles[:, 1])
    v = lambda a, b: (a % n_major) * n_minor + (b % n_minor)  # noqa: E731
    c = np.vstack([np.column_stack([v(i, j), v(i + 1, j), v(i + 1, j + 1)]),
                   np.column_stack([v(i, j), v(i + 1, j + 1), v(i, j + 1)])])
    if degree == 2:
        def mids(e):
            a, b = angles[e[:, 0]], angles[e[:, 1]]
            d = b - a
            d = d - 2 * np.pi * np.round(d / (2 * np.pi))   # periodic differences
            m = a + 0.5 * d
            return point(m[:, 0], m[:, 1])
        p, c = curved(p, c, mids)
    return orient_outward(p, c)


# -- checks and orientation ---------------------------------------------------------------------
def signed_volume(p, c) -> float:
    a, b, d = p[c[:, 0]], p[c[:, 1]], p[c[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0)


def check_closed(p, c, name="the mesh") -> int:
    """A closed connected consistently oriented 2-manifold (run.surfaces.meshcheck): returns
    the Euler characteristic."""
    try:
        return meshcheck.check_surface(p, c).euler_characteristic
    except MeshError as e:
        raise MeshError(f"{name} {e}") from None


def orient_outward(p, c):
    """Flip all triangles if the enclosed volume comes out negative."""
    if signed_volume(p, c) < 0:
        c = c.copy()
        c[:, [1, 2]] = c[:, [2, 1]]
        if c.shape[1] == 6:   # mid nodes: (m12, m02, m01) -> (m21, m01, m02)
            c[:, [4, 5]] = c[:, [5, 4]]
    return p, c


# -- gmsh files -----------------------------------------------------------------------------------
_CHECKED: dict = {}      # (path, inode, size, mtime) -> checked (points, cells), a few files


def read_msh(path, max_bytes: int | None = None, name: str | None = None):
    """(points, cells) of the triangles in a gmsh ASCII file (MSH 2.2 or 4.1), checked
    (run.surfaces.meshcheck: a bounded regular text file, one closed connected oriented
    2-manifold...). Mid-edge nodes of 6-node triangles are reordered for DOLFINx; unused
    nodes are dropped. A MeshError says "mesh file NAME: what is wrong, where". The checked
    arrays are kept for the same unchanged file (the scene's checks, its size and the build
    read it once; ``max_bytes`` None: the bound it was checked with, else
    limits.max_mesh_bytes's default)."""
    name = str(path) if name is None else name
    key = _file_key(path)
    if key is not None and key in _CHECKED and (max_bytes is None or key[2] <= max_bytes):
        p, c = _CHECKED[key]
        return p.copy(), c.copy()
    if max_bytes is None:
        max_bytes = meshcheck.DEFAULT_MAX_BYTES
    try:
        mesh = gmsh.parse(meshcheck.read_text(path, max_bytes))
        cells = gmsh.cells_of(mesh)
        if cells.shape[1] == 6:
            cells = cells[:, GMSH_TO_DOLFINX_P2]
        xyz = meshcheck.check_points(mesh.xyz, mesh.tags)
        meshcheck.check_scale(meshcheck.check_surface(xyz, cells, mesh.tags, mesh.elements))
    except MeshError as e:
        raise MeshError(f"mesh file {name}: {e}") from None
    used = np.unique(cells)
    remap = -np.ones(len(xyz), dtype=np.int64)
    remap[used] = np.arange(len(used))
    p, c = xyz[used], remap[cells]
    if key is not None:
        while len(_CHECKED) >= 4:
            _CHECKED.pop(next(iter(_CHECKED)))
        _CHECKED[key] = (p.copy(), c.copy())
    return p, c


def _file_key(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    return (os.path.realpath(path), st.st_ino, st.st_size, st.st_mtime_ns)


def refine_linear(p, c, levels: int):
    """Uniform refinement of a file mesh (3-node triangles: flat midpoints; 6-node: the
    mid-edge nodes become vertices, so the curved geometry of the file is kept)."""
    for _ in range(levels):
        if c.shape[1] == 6:
            v0, v1, v2, m12, m02, m01 = c.T
            tris = np.concatenate([np.column_stack(t) for t in (
                (v0, m01, m02), (m01, v1, m12), (m02, m12, v2), (m12, m02, m01))])
            used = np.unique(tris)
            remap = -np.ones(len(p), dtype=np.int64)
            remap[used] = np.arange(len(used))
            p, c = p[used], remap[tris]
        else:
            p, c = subdivide(p, c)
    return p, c


def edge_length(p, c) -> float:
    tri = c[:, :3]
    e = np.concatenate([p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 1]],
                        p[tri[:, 0]] - p[tri[:, 2]]])
    return float(np.mean(np.linalg.norm(e, axis=1)))
