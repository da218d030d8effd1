"""Small synthetic surface meshes and their gmsh text (MSH 2.2 and 4.1), for the mesh-file
checks (tests/test_mesh_checks.py) and the fault cases (tests/test_faults.py). Nothing here
imports dolfinx."""
from __future__ import annotations

import numpy as np

# a regular tetrahedron, outward-oriented: (X1 - X0) x (X2 - X0) points away from the centre
TET_P = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
TET_C = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])

# the octahedron (6 vertices, 8 faces), outward
OCT_P = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
OCT_C = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def msh2(points, cells, tags=None, etype=None) -> str:
    """MSH 2.2 ASCII text; node tags 1..n (or ``tags``), 3-node (type 2) or 6-node (type 9)
    triangles, the latter in gmsh's order v0 v1 v2 m01 m12 m20."""
    points, cells = np.asarray(points), np.asarray(cells)
    tags = np.arange(1, len(points) + 1) if tags is None else np.asarray(tags)
    etype = etype or (9 if cells.shape[1] == 6 else 2)
    out = ["$MeshFormat", "2.2 0 8", "$EndMeshFormat", "$Nodes", str(len(points))]
    out += [f"{t} " + " ".join(repr(float(v)) for v in x) for t, x in zip(tags, points)]
    out += ["$EndNodes", "$Elements", str(len(cells))]
    out += [f"{k + 1} {etype} 2 1 1 " + " ".join(str(int(tags[i])) for i in c)
            for k, c in enumerate(cells)]
    out += ["$EndElements", ""]
    return "\n".join(out)


def msh4(points, cells) -> str:
    """MSH 4.1 ASCII text: one node block, one element block."""
    points, cells = np.asarray(points), np.asarray(cells)
    n, m = len(points), len(cells)
    etype = 9 if cells.shape[1] == 6 else 2
    out = ["$MeshFormat", "4.1 0 8", "$EndMeshFormat", "$Nodes", f"1 {n} 1 {n}",
           f"2 1 0 {n}"]
    out += [str(i + 1) for i in range(n)]
    out += [" ".join(repr(float(v)) for v in x) for x in points]
    out += ["$EndNodes", "$Elements", f"1 {m} 1 {m}", f"2 1 {etype} {m}"]
    out += [f"{k + 1} " + " ".join(str(int(i) + 1) for i in c) for k, c in enumerate(cells)]
    out += ["$EndElements", ""]
    return "\n".join(out)


def flipped(cells, k):
    c = np.array(cells)
    c[k, [1, 2]] = c[k, [2, 1]]
    return c


def two_tets(shift=(5.0, 0.0, 0.0)):
    """Two disjoint tetrahedra: two closed components."""
    return np.vstack([TET_P, TET_P + np.asarray(shift)]), np.vstack([TET_C, TET_C + 4])


def bowtie():
    """Two tetrahedra that share one vertex (a non-manifold vertex): node 0 of the second is
    node 0 of the first."""
    q = 2.0 * TET_P[0] - TET_P        # the first reflected through its vertex 0
    p = np.vstack([TET_P, q[1:]])
    c2 = TET_C.copy()
    c2 = np.where(c2 == 0, 0, c2 + 3)
    c2[:, [1, 2]] = c2[:, [2, 1]]     # the point reflection flips the orientation
    return p, np.vstack([TET_C, c2])


def fin():
    """The octahedron with a closed fin (a tetrahedron) glued along its edge (0, 2): that
    edge is in four triangles, every other edge in two."""
    p = np.vstack([OCT_P, [[1.5, 1.5, 0.3], [1.4, 1.6, -0.3]]])
    return p, np.vstack([OCT_C, [[0, 2, 6], [2, 0, 7], [0, 6, 7], [2, 7, 6]]])


def sliver_octahedron(L=200.0):
    """A valid closed octahedron stretched along x: its smallest angle is ~ 1/L rad."""
    p = OCT_P.copy()
    p[:2, 0] *= L
    return p, OCT_C


def icosphere_p2_gmsh_order(level=1):
    """A curved (6-node) unit icosphere in gmsh's node order."""
    from run.surfaces import meshes
    p, c = meshes.icosphere(level, 2)
    inv = np.argsort(meshes.GMSH_TO_DOLFINX_P2)
    return p, c[:, inv]
