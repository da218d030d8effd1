"""The text of a gmsh mesh file (MSH 2.2 or 4.1, ASCII): its nodes and its 3- or 6-node
triangles, with the line of the file that is wrong in every refusal.

Only the sections $MeshFormat, $Nodes and $Elements are read (each must end with its $End
line); other sections ($PhysicalNames, $Entities, ...) are skipped. Elements other than
triangles of gmsh type 2 (3 nodes) or 9 (6 nodes: v0 v1 v2 m01 m12 m20) are ignored where they
are points, lines or volumes, and refused where they are other surface elements (quadrangles,
higher-order triangles), which would leave holes. Every node an element refers to must be in
$Nodes, node and element numbers are integers, node tags are unique; the geometry is checked
by run.surfaces.meshcheck.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from run.surfaces.meshcheck import ASCII_REQUEST, MeshError, other_text_format

TRIANGLES = {2: 3, 9: 6}
MAX_INT = 10 ** 15                # node and element numbers (and counts) of a file
OTHER_SURFACE_ELEMENTS = {3: "4-node quadrangles", 10: "9-node quadrangles",
                          16: "8-node quadrangles", 20: "9-node triangles",
                          21: "10-node triangles", 22: "12-node triangles",
                          23: "15-node triangles", 24: "15-node triangles",
                          25: "21-node triangles"}


@dataclass
class GmshMesh:
    """Nodes (tags, (n, 3) coordinates as read) and triangles (element tags, (m, 3|6) node
    tags in gmsh's order)."""

    tags: np.ndarray
    xyz: list
    elements: np.ndarray
    triangles: list


class _Section:
    """The lines of one section, read one by one with their line numbers in the file."""

    def __init__(self, name, lines, first):
        self.name, self.lines, self.first, self.k = name, lines, first, 0

    def line(self, what) -> tuple[list, int]:
        if self.k >= len(self.lines):
            raise MeshError(f"${self.name} ends (line {self.first + self.k}) before its "
                            f"{what}: the section is shorter than its counts say")
        toks, n = self.lines[self.k].split(), self.first + self.k + 1
        self.k += 1
        return toks, n

    def ints(self, what, count=None) -> tuple[list, int]:
        toks, n = self.line(what)
        if count is not None and len(toks) < count:
            raise MeshError(f"line {n} ({what}) has {len(toks)} numbers, expected {count}")
        try:
            vals = [int(t) for t in toks]
        except ValueError:
            bad = next(t for t in toks if not _is_int(t))
            raise MeshError(f"line {n} ({what}): {bad!r} is not an integer") from None
        big = next((v for v in vals if not -MAX_INT < v < MAX_INT), None)
        if big is not None:
            raise MeshError(f"line {n} ({what}): {str(big)[:30]} is too large a number "
                            f"(at most {MAX_INT:.0e})")
        return vals, n


def _is_int(t):
    try:
        int(t)
        return True
    except ValueError:
        return False


def _floats(toks, n, what):
    try:
        return [float(t) for t in toks]
    except ValueError:
        bad = next(t for t in toks if not _is_float(t))
        raise MeshError(f"line {n} ({what}): {bad!r} is not a number") from None


def _is_float(t):
    try:
        float(t)
        return True
    except ValueError:
        return False


def sections(text: str) -> dict:
    """{name: _Section} of the $Name ... $EndName blocks."""
    out = {}
    lines = text.splitlines()
    k = 0
    while k < len(lines):
        line = lines[k].strip()
        if line.startswith("$") and not line.startswith("$End"):
            name = line[1:].split()[0] if line[1:].split() else ""
            end = f"$End{name}"
            j = k + 1
            while j < len(lines) and lines[j].strip() != end:
                j += 1
            if j == len(lines) and name in ("MeshFormat", "Nodes", "Elements"):
                raise MeshError(f"${name} (line {k + 1}) has no {end} line: the file is cut "
                                "short or malformed")
            out[name] = _Section(name, lines[k + 1:j], k + 1)
            k = j
        k += 1
    return out


def parse(text: str) -> GmshMesh:
    """The nodes and triangles of a gmsh ASCII file."""
    s = sections(text)
    missing = [n for n in ("MeshFormat", "Nodes", "Elements") if n not in s]
    if missing and other_text_format(text):
        raise MeshError(f"is {other_text_format(text)}, not a gmsh mesh; {ASCII_REQUEST}")
    if missing:
        raise MeshError(f"is not a gmsh ASCII mesh: no ${missing[0]} section (a .msh file has "
                        "$MeshFormat, $Nodes and $Elements)")
    toks, n = s["MeshFormat"].line("version line")
    if len(toks) < 2:
        raise MeshError(f"line {n}: the $MeshFormat line {' '.join(toks)!r} should be "
                        "'VERSION 0 8'")
    version, filetype = toks[0], toks[1]
    if filetype != "0":
        raise MeshError("is a binary gmsh file; save it as ASCII (Mesh.Binary = 0, "
                        "gmsh -2 FILE.geo -format msh41)")
    if version.startswith("4"):
        tags, xyz = _nodes4(s["Nodes"])
        elements, tri, other = _elements4(s["Elements"])
    elif version.startswith("2"):
        tags, xyz = _nodes2(s["Nodes"])
        elements, tri, other = _elements2(s["Elements"])
    else:
        raise MeshError(f"MSH format {version} is not supported (2.2 or 4.1)")
    if other:
        etype, count = next(iter(other.items()))
        raise MeshError(f"has {count} surface element{'s' if count > 1 else ''} of gmsh type "
                        f"{etype} ({OTHER_SURFACE_ELEMENTS[etype]}): gaugeflow uses 3- and 6-node triangles only (types 2 and 9; "
                        "gmsh: Mesh.RecombineAll = 0, Mesh.ElementOrder = 1 or 2)")
    if not tri:
        raise MeshError("has no triangles (gmsh element types 2 or 9)")
    if not tags:
        raise MeshError("has no nodes ($Nodes is empty)")
    if len({len(t) for t in tri}) != 1:
        raise MeshError("mixes 3-node and 6-node triangles")
    tags = np.asarray(tags, dtype=np.int64)
    uniq, counts = np.unique(tags, return_counts=True)
    if np.any(counts > 1):
        raise MeshError(f"defines node {int(uniq[np.argmax(counts > 1)])} twice in $Nodes")
    return GmshMesh(tags, xyz, np.asarray(elements, dtype=np.int64), tri)


def cells_of(mesh: GmshMesh) -> np.ndarray:
    """(m, 3|6) positions of the triangles' nodes in ``mesh.xyz`` (gmsh's node order): every
    node an element names must be in $Nodes."""
    order = np.argsort(mesh.tags)
    sorted_tags = mesh.tags[order]
    t = np.asarray(mesh.triangles, dtype=np.int64)
    pos = np.searchsorted(sorted_tags, t)
    pos = np.minimum(pos, len(sorted_tags) - 1)
    found = sorted_tags[pos] == t
    if not found.all():
        k, j = np.argwhere(~found)[0]
        raise MeshError(f"element {int(mesh.elements[k])} refers to node {int(t[k, j])}, which "
                        f"$Nodes does not define (references to missing nodes: "
                        f"{int(np.sum(~found))})")
    return order[pos]


def _nodes4(sec):
    (nblocks, *_), _ = sec.ints("header (blocks, nodes, min tag, max tag)", 4)
    tags, xyz = [], []
    for _ in range(nblocks):
        (dim, _, parametric, n), line = sec.ints("node block header (dim, entity, parametric, "
                                                 "count)", 4)
        for _ in range(n):
            (tag,), _ = sec.ints("a node tag", 1)
            tags.append(tag)
        extra = dim if parametric else 0
        for i in range(n):
            toks, ln = sec.line("node coordinates")
            vals = _floats(toks, ln, "node coordinates")
            if len(vals) != 3 + extra:
                raise MeshError(f"line {ln}: node {tags[len(tags) - n + i]} has "
                                f"{len(vals) - extra} coordinates, not three (x, y, z): a "
                                "surface in R^3")
            xyz.append(vals[:3])
    return tags, xyz


def _elements4(sec):
    (nblocks, *_), _ = sec.ints("header (blocks, elements, min tag, max tag)", 4)
    elements, tri, other = [], [], {}
    for _ in range(nblocks):
        (_, _, etype, n), _ = sec.ints("element block header (dim, entity, type, count)", 4)
        for _ in range(n):
            vals, ln = sec.ints("an element")
            if etype in TRIANGLES:
                if len(vals) != 1 + TRIANGLES[etype]:
                    raise MeshError(f"line {ln}: a triangle of type {etype} has "
                                    f"{len(vals) - 1} nodes, not {TRIANGLES[etype]}")
                elements.append(vals[0])
                tri.append(vals[1:])
            elif etype in OTHER_SURFACE_ELEMENTS:
                other[etype] = other.get(etype, 0) + 1
    return elements, tri, other


def _nodes2(sec):
    (n,), _ = sec.ints("the number of nodes", 1)
    tags, xyz = [], []
    for _ in range(n):
        toks, ln = sec.line("a node")
        if len(toks) != 4:
            raise MeshError(f"line {ln}: a node line is 'tag x y z', this one has "
                            f"{len(toks) - 1} coordinates, not three (x, y, z)")
        if not _is_int(toks[0]) or not -MAX_INT < int(toks[0]) < MAX_INT:
            raise MeshError(f"line {ln} (a node): {toks[0][:30]!r} is not a node number")
        tags.append(int(toks[0]))
        xyz.append(_floats(toks[1:], ln, "node coordinates"))
    return tags, xyz


def _elements2(sec):
    (m,), _ = sec.ints("the number of elements", 1)
    elements, tri, other = [], [], {}
    for _ in range(m):
        v, ln = sec.ints("an element", 3)
        etype, ntags = v[1], v[2]
        if etype in TRIANGLES:
            nodes = v[3 + ntags:]
            if len(nodes) != TRIANGLES[etype]:
                raise MeshError(f"line {ln}: a triangle of type {etype} has {len(nodes)} "
                                f"nodes, not {TRIANGLES[etype]}")
            elements.append(v[0])
            tri.append(nodes)
        elif etype in OTHER_SURFACE_ELEMENTS:
            other[etype] = other.get(etype, 0) + 1
    return elements, tri, other
