"""Checks of a triangle mesh from a file, before anything is built (numpy only).

A mesh file gets the checks a scene file gets (run.scene.files.read_text) and those a surface
needs to be the reference surface of the flow: every refusal is a ``MeshError`` (an
``InputError``: one line, exit 2) that says what is wrong and where (the file's node and
element numbers, and coordinates).

* the file: a regular file (not a folder, a device or a pipe: opened without blocking and
  checked on the open descriptor), at most ``limits.max_mesh_bytes``, text; a binary file
  is named by its format where it is a known one, with a request for ASCII gmsh;
* the nodes: three finite coordinates each, every node a triangle refers to present;
* the triangles: one closed connected oriented 2-manifold,

  - closed: every edge in exactly two triangles (no boundary edge, no edge in three or more);
  - a manifold at the vertices: the triangles around each vertex form one fan (two bodies
    touching at one vertex are refused);
  - connected: one component (one enclosed volume for constraints.volume);
  - oriented: each edge traversed once in each direction (e_{ab} in one triangle, e_{ba} in
    its neighbour), so that n = (X_1 - X_0) x (X_2 - X_0) / |...| is continuous;

* no degenerate triangle (area <= DEGENERATE * (longest edge)^2, a repeated node) and no
  triangle given twice (the same three nodes);
* the scale: the mesh's size d (the largest extent of its bounding box) in
  [MIN_SIZE, MAX_SIZE] (twice surface.radius's bounds), its centre within MAX_OFFSET d of the
  origin (coordinates far out lose digits);
* curved (6-node) triangles: one mid-edge node per edge, shared by both triangles of the
  edge, not a vertex, within one edge length of the edge's midpoint.

``check_surface`` returns the mesh's ``MeshFacts`` (Euler characteristic chi = V - E + F,
mean edge length h, size, smallest angle and where); ``check_scale`` bounds a file's size
(the generated surfaces are bounded by their keys); the scene's checks compare the smallest
angle with output.min_angle at t = 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from run.process.boundedfile import Refused, read_bounded
from run.process.errors import InputError

DEFAULT_MAX_BYTES = 64 << 20      # limits.max_mesh_bytes (the shipped capsule_p2.msh: 250 kB)
DEGENERATE = 1e-12                # area / (longest edge)^2 of a zero-area triangle
MIN_SIZE, MAX_SIZE = 2e-3, 2e3    # the size of a sphere of surface.radius in [1e-3, 1e3]
MAX_OFFSET = 100.0                # |centre of the bounding box| / size

# the first bytes of binary mesh formats that are not read (gmsh's binary MSH is told by
# its $MeshFormat line)
BINARY_FORMATS = ((b"\x89HDF", "an HDF5 file (XDMF, MED or another HDF5-based format)"),
                  (b"CDF\x01", "a NetCDF file (Exodus II)"), (b"CDF\x02", "a NetCDF file "
                  "(Exodus II)"), (b"\x1f\x8b", "gzip-compressed"), (b"PK\x03\x04",
                  "a zip archive"), (b"\x7fELF", "a program, not a mesh"))
ASCII_REQUEST = ("gaugeflow reads ASCII gmsh files (MSH 2.2 or 4.1): save it from gmsh with "
                 "Mesh.Binary = 0 (gmsh -2 FILE.geo -format msh41), or convert it, e.g. "
                 "meshio convert --ascii FILE out.msh")


class MeshError(InputError):
    """A mesh (file) that cannot be used; the message says what is wrong and where."""


@dataclass(frozen=True)
class MeshFacts:
    """What the checks measured: counts, chi = V - E + F, mean edge length h, size d (the
    largest extent of the bounding box) and the centre of that box, the smallest interior
    angle (degrees) and the centroid of the triangle that has it."""

    vertices: int
    triangles: int
    euler_characteristic: int
    h: float
    size: float
    centre: tuple
    min_angle: float
    min_angle_at: tuple


# -- the file --------------------------------------------------------------------------------
def read_text(path, max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """The text of a mesh file: a regular file of at most ``max_bytes`` bytes, ASCII/UTF-8
    text. Opened with O_NONBLOCK and checked with fstat, so a FIFO or a device is refused
    without blocking and never read."""
    try:
        raw = read_bounded(path, max_bytes)
    except Refused as r:
        raise MeshError({
            "folder": "is a folder, not a mesh file",
            "special": "is not a regular file (a device, pipe or socket); give a gmsh .msh file",
            "too-large": f"has {r.size} bytes ({_size(r.size)}), more than "
                         f"limits.max_mesh_bytes = {max_bytes} ({_size(max_bytes)}); use a "
                         "coarser mesh or raise limits.max_mesh_bytes",
            "grew": f"grew beyond limits.max_mesh_bytes = {max_bytes} while it was read",
        }.get(r.kind, f"cannot be read: {r.detail}")) from None
    if not raw.strip():
        raise MeshError("is empty")
    binary = _binary_format(raw)
    if binary:
        raise MeshError(f"is {binary}; {ASCII_REQUEST}")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise MeshError(f"is not text (byte {e.start}: {raw[e.start:e.start + 1]!r}): a binary "
                        f"file; {ASCII_REQUEST}") from None


def _size(n: int) -> str:
    return f"{n / 2**20:.3g} MB" if n >= 2**20 else f"{n / 2**10:.3g} kB"


def _binary_format(raw: bytes) -> str | None:
    """The name of a binary format (None for text)."""
    for magic, name in BINARY_FORMATS:
        if raw.startswith(magic):
            return name
    head = raw[:200]
    if head.lstrip().startswith(b"$MeshFormat"):
        fields = head.split(b"\n")[1].split() if b"\n" in head else []
        if len(fields) >= 2 and fields[1] == b"1":
            return "a binary gmsh file"
    if b"\0" in raw[:4096]:
        if len(raw) >= 84 and int.from_bytes(raw[80:84], "little") * 50 + 84 == len(raw):
            return "a binary STL file"
        if head.startswith(b"ply") and b"binary" in head:
            return "a binary PLY file"
        return "a binary file"
    return None


def other_text_format(text: str) -> str | None:
    """The name of a known non-gmsh text mesh format (None if not recognized)."""
    head = text.lstrip()[:400]
    first = head.split(None, 1)[0] if head else ""
    if first == "solid":
        return "an ASCII STL file"
    if first in ("OFF", "COFF", "NOFF"):
        return "an OFF file"
    if first == "ply":
        return "a PLY file"
    if head.startswith("# vtk DataFile"):
        return "a legacy VTK file"
    if head.startswith("<?xml") or head.startswith("<VTKFile"):
        return "an XML file (VTK or XDMF)"
    if first == "MeshVersionFormatted":
        return "a Medit .mesh file"
    lines = [ln.split(None, 1)[0] for ln in head.splitlines() if ln.strip()]
    if lines and {"v", "f"} & set(lines) and set(lines) <= {"v", "f", "vn", "vt", "o", "g",
                                                            "s", "#", "mtllib", "usemtl"}:
        return "a Wavefront OBJ file"
    return None


# -- helpers ---------------------------------------------------------------------------------
def _n(k, word: str) -> str:
    """'1 edge', '3 edges'."""
    k = int(k)
    return f"{k} {word}" if k == 1 else f"{k} {word}s"


def _xyz(p) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in p) + ")"


class _Names:
    """The file's numbers of nodes (tags) and triangles (element tags), for messages."""

    def __init__(self, points, tags=None, elements=None):
        self.points = points
        self.tags = tags
        self.elements = elements

    def node(self, i) -> str:
        tag = int(self.tags[i]) if self.tags is not None else int(i)
        return f"node {tag} {_xyz(self.points[i])}"

    def element(self, k) -> str:
        return f"element {int(self.elements[k]) if self.elements is not None else int(k)}"

    def edge(self, a, b) -> str:
        return f"the edge from {self.node(a)} to {self.node(b)}"


def _components(n: int, a, b) -> np.ndarray:
    """A label per node of the graph on ``n`` nodes with edges (a[i], b[i]), the same for the
    nodes of one connected component (hooking of roots onto smaller roots, then pointer
    jumping; O(log n) rounds in practice). Where a root has several smaller neighbours, the
    assignment keeps one of them: any is a valid hook."""
    parent = np.arange(n)
    a, b = np.asarray(a), np.asarray(b)
    while True:
        pa, pb = parent[a], parent[b]
        lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
        differ = lo != hi
        if not differ.any():
            return parent
        parent[hi[differ]] = lo[differ]
        while True:
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt


def _half_edges(tri):
    """Per half-edge (3 per triangle, local edges (0,1), (1,2), (2,0)): its triangle, its
    tail and head nodes and the tail's and head's corners (3 t + local index)."""
    m = len(tri)
    t = np.tile(np.arange(m), 3)
    i = np.repeat(np.arange(3), m)
    j = (i + 1) % 3
    tail, head = tri[t, i], tri[t, j]
    return t, tail, head, 3 * t + i, 3 * t + j


def angles(points, tri) -> np.ndarray:
    """(m, 3) interior angles in degrees of the flat triangles ``tri`` (vertex nodes)."""
    x = points[tri]
    out = np.empty(tri.shape, float)
    for i in range(3):
        a = x[:, (i + 1) % 3] - x[:, i]
        b = x[:, (i + 2) % 3] - x[:, i]
        c = np.einsum("ij,ij->i", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        out[:, i] = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    return out


def min_angle(points, tri) -> tuple[float, int]:
    """The smallest interior angle (degrees) of the triangles and the triangle that has it."""
    per = angles(points, tri[:, :3]).min(axis=1)
    k = int(np.argmin(per))
    return float(per[k]), k


# -- the checks ------------------------------------------------------------------------------
def check_points(points, tags=None) -> np.ndarray:
    """(n, 3) finite coordinates (``points`` a list of coordinate lists or an array)."""
    names = _Names(None, tags)
    if isinstance(points, np.ndarray) and points.ndim == 2 and points.shape[1] == 3:
        p = points.astype(float)
    else:
        bad = next((i for i, x in enumerate(points) if len(x) != 3), None)
        if bad is not None:
            tag = int(tags[bad]) if tags is not None else bad
            raise MeshError(f"node {tag} has {len(points[bad])} coordinates, not three (x, y, "
                            "z): a surface in R^3")
        p = np.asarray(points, float).reshape(-1, 3)
    finite = np.isfinite(p).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        tag = int(names.tags[i]) if tags is not None else i
        raise MeshError(f"node {tag} has the coordinates {_xyz(p[i])}; coordinates must be "
                        f"finite (not finite: {_n(np.sum(~finite), 'node')})")
    return p


def check_surface(points, cells, tags=None, elements=None) -> MeshFacts:
    """The checks of the module docstring, in the order that gives the most specific message
    (a boundary edge before an orientation); ``tags``/``elements`` are the file's numbers of
    the nodes and triangles (their positions if None)."""
    p = check_points(points, tags)
    c = np.asarray(cells)
    if c.ndim != 2 or c.shape[1] not in (3, 6) or len(c) == 0:
        raise MeshError("has no triangles (gmsh element types 2 or 9)")
    if not np.issubdtype(c.dtype, np.integer):
        raise MeshError("has node numbers that are not integers")
    names = _Names(p, tags, elements)
    if c.min() < 0 or c.max() >= len(p):
        k = int(np.argmax(((c < 0) | (c >= len(p))).any(axis=1)))
        raise MeshError(f"{names.element(k)} refers to a node that does not exist")
    tri = c[:, :3]
    _check_triangles(p, tri, names)
    _check_closed(p, tri, names)
    if c.shape[1] == 6:
        _check_mid_nodes(p, c, names)
    return _facts(p, tri)


def _check_triangles(p, tri, names):
    """No repeated node, no zero area, no triangle given twice."""
    rep = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 0] == tri[:, 2])
    if rep.any():
        k = int(np.argmax(rep))
        raise MeshError(f"{names.element(k)} is degenerate: it uses a node twice "
                        f"({', '.join(names.node(v) for v in tri[k])}; in all "
                        f"{_n(rep.sum(), 'triangle')} with a repeated node)")
    x = p[tri]
    area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    longest = np.max([np.sum((x[:, (i + 1) % 3] - x[:, i]) ** 2, axis=1) for i in range(3)],
                     axis=0)
    flat = area <= DEGENERATE * longest
    if flat.any():
        k = int(np.argmax(flat))
        raise MeshError(f"{names.element(k)} is degenerate (zero area: its nodes "
                        f"{', '.join(names.node(v) for v in tri[k])} are on a line); "
                        f"zero-area: {_n(flat.sum(), 'triangle')}; remove or remesh them")
    key = np.sort(tri, axis=1)
    order = np.lexsort(key.T[::-1])
    repeat = (key[order[1:]] == key[order[:-1]]).all(axis=1)
    if repeat.any():
        k = int(order[np.argmax(repeat)])
        same = np.sort(np.flatnonzero((key == key[k]).all(axis=1)))
        raise MeshError(f"{names.element(same[0])} and {names.element(same[1])} are the same "
                        f"triangle ({', '.join(names.node(v) for v in tri[k])}; given twice: "
                        f"{_n(repeat.sum(), 'triangle')})")


def _check_closed(p, tri, names):
    """Edges in exactly two triangles, one fan per vertex, one component, one orientation."""
    t, tail, head, c_tail, c_head = _half_edges(tri)
    n = len(p)
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    code = lo.astype(np.int64) * n + hi
    order = np.argsort(code, kind="stable")
    uniq, start, counts = np.unique(code[order], return_index=True, return_counts=True)
    for bad, what in ((counts == 1, "in one triangle only (boundary edges: the surface is "
                       "not closed)"), (counts > 2, "in more than two triangles "
                       "(non-manifold: sheets meet along an edge)")):
        if bad.any():
            e = order[start[np.argmax(bad)]]
            hint = _duplicate_nodes_hint(p, names) if counts.min() == 1 else ""
            raise MeshError(f"has {_n(bad.sum(), 'edge')} {what}, e.g. "
                            f"{names.edge(lo[e], hi[e])} in {names.element(t[e])}{hint}; "
                            "gaugeflow needs one closed surface")
    # each edge twice: pair its two half-edges
    h1, h2 = order[0::2], order[1::2]
    # one fan per vertex: corners joined across the edges they share
    same = tail[h1] == tail[h2]
    ca1 = np.where(lo[h1] == tail[h1], c_tail[h1], c_head[h1])
    ca2 = np.where(lo[h2] == tail[h2], c_tail[h2], c_head[h2])
    cb1 = np.where(hi[h1] == tail[h1], c_tail[h1], c_head[h1])
    cb2 = np.where(hi[h2] == tail[h2], c_tail[h2], c_head[h2])
    fans = _components(3 * len(tri), np.concatenate([ca1, cb1]), np.concatenate([ca2, cb2]))
    corner_vertex = tri.reshape(-1).astype(np.int64)
    pairs = np.unique(corner_vertex * (3 * len(tri)) + fans)     # (vertex, fan) codes
    verts, nfans = np.unique(pairs // (3 * len(tri)), return_counts=True)
    if np.any(nfans > 1):
        v = verts[np.argmax(nfans > 1)]
        raise MeshError(f"is not a manifold at {names.node(v)}: {int(nfans.max())} separate "
                        f"fans of triangles meet there (sheets touching at a point; "
                        f"such nodes: {int(np.sum(nfans > 1))}); gaugeflow needs one closed "
                        "surface")
    # one component: triangles joined across their edges
    comp = _components(len(tri), t[h1], t[h2])
    labels, sizes = np.unique(comp, return_counts=True)
    if len(labels) > 1:
        second = int(np.flatnonzero(comp == labels[1])[0])
        raise MeshError(f"has {len(labels)} separate closed surfaces (connected components "
                        f"of {', '.join(str(s) for s in sizes[:5])}"
                        f"{', ...' if len(sizes) > 5 else ''} triangles; the second one "
                        f"contains {names.element(second)} at {names.node(tri[second, 0])}); "
                        "gaugeflow needs one (the volume constraint and the energies are of "
                        "one body): give each surface its own mesh file")
    # orientation: the two half-edges of an edge run in opposite directions
    if same.any():
        wrong = np.zeros(len(tri), int)
        np.add.at(wrong, t[h1[same]], 1)
        np.add.at(wrong, t[h2[same]], 1)
        e = h1[np.argmax(same)]
        flipped = np.flatnonzero(wrong == 3)
        which = (f"{names.element(flipped[0])} is flipped (all three neighbours disagree with "
                 "it)" if len(flipped) else f"{names.element(t[h1[np.argmax(same)]])} and "
                 f"{names.element(t[h2[np.argmax(same)]])} run along "
                 f"{names.edge(tail[e], head[e])} in the same direction")
        raise MeshError(f"is not consistently oriented: {which}; {_n(same.sum(), 'edge')} "
                        "traversed twice in the same direction (reorient the triangles so that "
                        "neighbours agree; a one-sided surface cannot be used)")


def _duplicate_nodes_hint(p, names) -> str:
    """' (nodes a and b are at the same place: ...)' where the file repeats a node."""
    _, first, inv, counts = np.unique(p, axis=0, return_index=True, return_inverse=True,
                                      return_counts=True)
    if not np.any(counts > 1):
        return ""
    g = int(np.argmax(counts > 1))
    two = np.flatnonzero(inv.reshape(-1) == g)[:2]
    return (f" ({names.node(two[0])} and node "
            f"{int(names.tags[two[1]]) if names.tags is not None else int(two[1])} are at "
            "the same place: duplicated nodes split the surface along a seam; merge them, "
            "e.g. gmsh's Coherence Mesh)")


def _check_mid_nodes(p, c, names):
    """Curved triangles: one mid-edge node per edge, shared, not a vertex, near the edge."""
    local = [(1, 2), (0, 2), (0, 1)]            # DOLFINx: mid(v1, v2), mid(v0, v2), mid(v0, v1)
    a = np.concatenate([c[:, i] for i, _ in local])
    b = np.concatenate([c[:, j] for _, j in local])
    mid = np.concatenate([c[:, 3 + k] for k in range(3)])
    k = np.tile(np.arange(len(c)), 3)
    if np.isin(mid, c[:, :3]).any():
        e = int(np.argmax(np.isin(mid, c[:, :3])))
        raise MeshError(f"{names.element(k[e])}: its mid-edge {names.node(mid[e])} is also a "
                        "vertex of the mesh")
    edge = np.minimum(a, b).astype(np.int64) * len(p) + np.maximum(a, b)
    order = np.lexsort((mid, edge))
    e_s, m_s = edge[order], mid[order]
    new = np.r_[True, (e_s[1:] != e_s[:-1]) | (m_s[1:] != m_s[:-1])]     # distinct pairs
    e_of, n_mids = np.unique(e_s[new], return_counts=True)
    m_of, n_edges = np.unique(m_s[new], return_counts=True)
    if np.any(n_mids > 1) or np.any(n_edges > 1):
        s = int(np.flatnonzero(edge == e_of[np.argmax(n_mids > 1)])[0]) if np.any(n_mids > 1) \
            else int(np.flatnonzero(mid == m_of[np.argmax(n_edges > 1)])[0])
        raise MeshError(f"is not a conforming curved mesh: at {names.edge(a[s], b[s])} "
                        f"({names.element(k[s])}) the triangles of an edge have different "
                        "mid-edge nodes, or one mid-edge node serves two edges")
    off = np.linalg.norm(p[mid] - 0.5 * (p[a] + p[b]), axis=1)
    far = off > np.linalg.norm(p[b] - p[a], axis=1)
    if far.any():
        e = int(np.argmax(far))
        raise MeshError(f"{names.element(k[e])}: its mid-edge {names.node(mid[e])} is farther "
                        f"from {names.edge(a[e], b[e])} than the edge is long (a folded "
                        "curved triangle)")


def check_scale(facts: MeshFacts):
    """A mesh file's size d in [MIN_SIZE, MAX_SIZE] and its centre within MAX_OFFSET d of the
    origin (the generated surfaces are bounded by their own keys)."""
    size, centre = facts.size, np.asarray(facts.centre)
    if not MIN_SIZE <= size <= MAX_SIZE:
        raise MeshError(f"measures {size:.3g} (the largest extent of its bounding box); a mesh "
                        f"file must measure between {MIN_SIZE:g} and {MAX_SIZE:g} (like a "
                        "sphere of surface.radius in [0.001, 1000]): scale its coordinates")
    if np.linalg.norm(centre) > MAX_OFFSET * size:
        raise MeshError(f"lies {np.linalg.norm(centre):.3g} from the origin, more than "
                        f"{MAX_OFFSET:g} times its size {size:.3g} (coordinates so far out lose "
                        f"digits): centre it near the origin (its centre is {_xyz(centre)})")


def _facts(p, tri) -> MeshFacts:
    """What was measured."""
    used = np.unique(tri)
    q = p[used]
    lo, hi = q.min(axis=0), q.max(axis=0)
    e = np.concatenate([p[tri[:, (i + 1) % 3]] - p[tri[:, i]] for i in range(3)])
    angle, k = min_angle(p, tri)
    nedges = 3 * len(tri) // 2
    return MeshFacts(vertices=len(used), triangles=len(tri),
                     euler_characteristic=int(len(used) - nedges + len(tri)),
                     h=float(np.mean(np.linalg.norm(e, axis=1))),
                     size=float(np.max(hi - lo)), centre=tuple(0.5 * (lo + hi)),
                     min_angle=angle,
                     min_angle_at=tuple(float(v) for v in p[tri[k]].mean(axis=0)))
