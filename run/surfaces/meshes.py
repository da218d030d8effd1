"""Triangle meshes of closed surfaces, built in numpy (no gmsh needed at run time).

Every generator returns ``(points, cells)`` with ``points`` (n, 3) and ``cells`` (m, 3) or,
for curved (P2) triangles, (m, 6) in DOLFINx's node order v0, v1, v2, mid(v1, v2),
mid(v0, v2), mid(v0, v1). Cells are oriented consistently, with the normal
(X_1 - X_0) x (X_2 - X_0) pointing outwards, and mid-edge nodes of curved triangles lie on
the exact surface.

* ``icosphere(level)``: an icosahedron subdivided ``level`` times (10 * 4^level + 2 vertices),
  vertices projected to the unit sphere; ``ellipsoid`` maps it by (x, y, z) -> (a x, b y, c z).
* ``torus(R, r, n_major, n_minor)``: a structured grid in the two angles.
* ``read_msh(path)``: a gmsh file (MSH 2.2 or 4.1, ASCII), 3- or 6-node triangles.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

GMSH_TO_DOLFINX_P2 = [0, 1, 2, 4, 5, 3]   # gmsh: v0 v1 v2 m01 m12 m20


class MeshError(ValueError):
    """A mesh (file) that cannot be used; the message says why."""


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


def check_closed(p, c, name="the mesh"):
    """A closed, consistently oriented 2-manifold: every edge in exactly two triangles, once
    in each direction. Returns the Euler characteristic."""
    if c.ndim != 2 or c.shape[1] not in (3, 6) or len(c) == 0:
        raise MeshError(f"{name} has no triangles")
    if c.min() < 0 or c.max() >= len(p):
        raise MeshError(f"{name} refers to nodes that do not exist")
    tri = c[:, :3]
    a, b, d = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, d - a), axis=1)
    if np.any(area <= 1e-14 * max(area.max(), 1e-300)):
        raise MeshError(f"{name} has {int(np.sum(area <= 1e-14 * area.max()))} degenerate "
                        "triangles")
    directed = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    uniq, counts = np.unique(und, axis=0, return_counts=True)
    if np.any(counts != 2):
        nb = int(np.sum(counts == 1))
        raise MeshError(f"{name} is not a closed surface ({nb} boundary edges, "
                        f"{int(np.sum(counts > 2))} edges in more than two triangles); "
                        "gaugeflow needs closed surfaces")
    d_uniq = np.unique(directed, axis=0)
    if len(d_uniq) != len(directed):
        raise MeshError(f"{name} is not consistently oriented (some edge is traversed twice "
                        "in the same direction)")
    nverts = len(np.unique(tri))
    return nverts - len(uniq) + len(tri)


def orient_outward(p, c):
    """Flip all triangles if the enclosed volume comes out negative."""
    if signed_volume(p, c) < 0:
        c = c.copy()
        c[:, [1, 2]] = c[:, [2, 1]]
        if c.shape[1] == 6:   # mid nodes: (m12, m02, m01) -> (m21, m01, m02)
            c[:, [4, 5]] = c[:, [5, 4]]
    return p, c


# -- gmsh files -----------------------------------------------------------------------------------
def read_msh(path: Path):
    """(points, cells) of the triangles in a gmsh ASCII file (MSH 2.2 or 4.1). Mid-edge
    nodes of 6-node triangles are reordered for DOLFINx. Unused nodes are dropped."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise MeshError(f"cannot read mesh file {str(path)!r}: "
                        f"{getattr(e, 'strerror', None) or e}") from None
    sections = {}
    lines = text.splitlines()
    k = 0
    while k < len(lines):
        line = lines[k].strip()
        if line.startswith("$") and not line.startswith("$End"):
            name = line[1:]
            end = f"$End{name}"
            j = k + 1
            while j < len(lines) and lines[j].strip() != end:
                j += 1
            sections[name] = lines[k + 1:j]
            k = j
        k += 1
    if "MeshFormat" not in sections or "Nodes" not in sections or "Elements" not in sections:
        raise MeshError(f"{path} is not a gmsh ASCII mesh ($MeshFormat, $Nodes, $Elements)")
    try:
        version, binary = sections["MeshFormat"][0].split()[:2]
        if binary != "0":
            raise MeshError(f"{path} is a binary gmsh file; save it as ASCII "
                            "(gmsh -save_all -format msh41 with Mesh.Binary = 0)")
        if version.startswith("4"):
            tags, xyz, tri = _msh4(sections)
        elif version.startswith("2"):
            tags, xyz, tri = _msh2(sections)
        else:
            raise MeshError(f"{path}: MSH format {version} is not supported (2.2 or 4.1)")
    except (ValueError, IndexError) as e:
        if isinstance(e, MeshError):
            raise
        raise MeshError(f"{path}: malformed gmsh file ({e})") from None
    if not tri:
        raise MeshError(f"{path} has no triangles (element types 2 or 9)")
    kinds = {len(t) for t in tri}
    if len(kinds) != 1:
        raise MeshError(f"{path} mixes 3-node and 6-node triangles")
    index = {t: i for i, t in enumerate(tags)}
    cells = np.array([[index[n] for n in t] for t in tri], dtype=np.int64)
    if cells.shape[1] == 6:
        cells = cells[:, GMSH_TO_DOLFINX_P2]
    used = np.unique(cells)
    remap = -np.ones(len(xyz), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(xyz, float)[used], remap[cells]


def _msh4(s):
    head = s["Nodes"][0].split()
    nblocks = int(head[0])
    tags, xyz = [], []
    k = 1
    for _ in range(nblocks):
        _, _, parametric, n = (int(x) for x in s["Nodes"][k].split())
        k += 1
        block_tags = [int(s["Nodes"][k + i]) for i in range(n)]
        k += n
        for i in range(n):
            vals = [float(x) for x in s["Nodes"][k + i].split()]
            xyz.append(vals[:3])
        k += n
        tags += block_tags
    tri = []
    head = s["Elements"][0].split()
    nblocks = int(head[0])
    k = 1
    for _ in range(nblocks):
        _, _, etype, n = (int(x) for x in s["Elements"][k].split())
        k += 1
        for i in range(n):
            vals = [int(x) for x in s["Elements"][k + i].split()]
            if etype in (2, 9):
                tri.append(vals[1:])
        k += n
    return tags, xyz, tri


def _msh2(s):
    n = int(s["Nodes"][0])
    tags, xyz = [], []
    for line in s["Nodes"][1:1 + n]:
        v = line.split()
        tags.append(int(v[0]))
        xyz.append([float(x) for x in v[1:4]])
    m = int(s["Elements"][0])
    tri = []
    for line in s["Elements"][1:1 + m]:
        v = [int(x) for x in line.split()]
        etype, ntags = v[1], v[2]
        if etype in (2, 9):
            tri.append(v[3 + ntags:])
    return tags, xyz, tri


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
