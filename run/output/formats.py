"""The file formats of a run's output: CSV rows, markdown tables, JSON, and the deformed
surface with the field for ParaView (VTK XML .vtu with a .pvd collection).

Output is written by rank 0 only, from data gathered over all ranks. The ParaView files are
written on a seam-duplicated flat mesh of the reference rectangle whose points are the
Lagrange dof points (a P2 triangle is drawn as 4 linear ones), placed at X = Y + u; the
1D reduction is drawn as the strip it represents (extruded along y1).
"""
from __future__ import annotations

import base64
import csv
import io
import json
import math

import numpy as np

from forms.fields.base import pad3  # noqa: F401  (ParaView's three components)

VTK_LINE, VTK_TRIANGLE, VTK_QUAD = 3, 5, 9

# Linear sub-cells of a Lagrange cell, in basix's dof order (vertices, then edge midpoints:
# triangle edges e0 = (v1, v2), e1 = (v0, v2), e2 = (v0, v1)).
SUBCELLS = {
    ("interval", 1): [(0, 1)],
    ("interval", 2): [(0, 2), (2, 1)],
    ("triangle", 1): [(0, 1, 2)],
    ("triangle", 2): [(0, 5, 4), (5, 1, 3), (4, 3, 2), (5, 3, 4)],
}


def snapshot_energies(summary: dict) -> dict[float, float | None]:
    """{snapshot time (rounded to 1e-12): energy} from a summary.json."""
    return {round(sn["t"], 12): sn.get("energy") for sn in summary.get("snapshots", [])}


def md_table(rows: list[dict], cols: list[str], fmt=None, float_fmt: str = ".3g") -> str:
    """A markdown table of ``rows`` (dicts) in the column order ``cols``; ``fmt`` maps a
    column to a formatter, other floats use ``float_fmt``, None and "" print as empty."""
    fmt = fmt or {}

    def f(c, v):
        if v is None or v == "":
            return ""
        if c in fmt:
            return fmt[c](v)
        if isinstance(v, float):
            return format(v, float_fmt)
        return str(v)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(f(c, r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines)

def read_energy_csv(path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    out = {}
    for k in rows[0]:
        vals = []
        for r in rows:
            try:
                vals.append(float(r[k]) if r[k] != "" else math.nan)
            except ValueError:
                vals.append(math.nan)
        out[k] = np.array(vals)
    return out


def json_text(data: dict) -> str:
    return json.dumps(data, indent=2, default=_json_default) + "\n"


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# ---------------------------------------------------------------------------------------------
def gather_cells(comm, pts, data):
    """Gather per-cell arrays to rank 0 (None elsewhere)."""
    allp = comm.gather(pts, root=0)
    alld = comm.gather(data, root=0)
    if comm.rank != 0:
        return None, None
    P = np.concatenate(allp, axis=0)
    D = {k: np.concatenate([d[k] for d in alld], axis=0) for k in alld[0]}
    return P, D


class FlatMesh:
    """Seam-duplicated output mesh of the reference rectangle, built from per-cell dof points.

    Points are merged by their flat coordinates (cells at the seam carry coordinates = L, so
    the seam is duplicated as it should be for a picture of the rectangle).
    """

    def __init__(self, P: np.ndarray, cell_type: str, degree: int, size, extrude: int = 0):
        ncell, nd, _ = P.shape
        flat = P.reshape(-1, 2)
        scale = max(size)
        key = np.round(flat / scale * 1e9).astype(np.int64)
        uniq, inverse = np.unique(key, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        self.first = np.zeros(len(uniq), dtype=np.int64)
        self.first[inverse[::-1]] = np.arange(len(inverse))[::-1]
        self.Y = flat[self.first]
        conn = inverse.reshape(ncell, nd)
        sub = SUBCELLS[(cell_type, degree)]
        cells = np.concatenate([conn[:, list(s)] for s in sub], axis=0)
        self.cell_type = cell_type
        self.extrude = extrude
        self.size = size
        if cell_type == "interval" and extrude:
            # strip: points (y1_k, y2) for k = 0..extrude, quads between neighbours
            n = len(self.Y)
            y1 = np.linspace(0.0, size[0], extrude + 1)
            self.layers = y1
            quads = []
            for k in range(extrude):
                a, b = cells[:, 0] + k * n, cells[:, 1] + k * n
                quads.append(np.column_stack([a, b, b + n, a + n]))
            self.cells = np.concatenate(quads)
            self.vtk_type = VTK_QUAD
            self.npts = n * (extrude + 1)
        else:
            self.cells = cells
            self.vtk_type = VTK_LINE if cell_type == "interval" else VTK_TRIANGLE
            self.npts = len(self.Y)

    def point_values(self, D: np.ndarray) -> np.ndarray:
        """Per-cell dof values (ncell, nd, k) -> per output point (npts, k)."""
        v = D.reshape(-1, D.shape[-1])[self.first]
        if self.cell_type == "interval" and self.extrude:
            v = np.tile(v, (self.extrude + 1, 1))
        return v

    def reference_points(self) -> np.ndarray:
        if self.cell_type == "interval" and self.extrude:
            n = len(self.Y)
            y1 = np.repeat(self.layers, n)
            y2 = np.tile(self.Y[:, 1], self.extrude + 1)
            return np.column_stack([y1, y2])
        return self.Y


def _b64(arr: np.ndarray) -> str:
    raw = np.ascontiguousarray(arr).tobytes()
    return base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")


def _data_array(name, arr, ncomp):
    dt = {np.dtype(np.float64): "Float64", np.dtype(np.int64): "Int64",
          np.dtype(np.uint8): "UInt8"}[arr.dtype]
    return (f'<DataArray type="{dt}" Name="{name}" NumberOfComponents="{ncomp}" '
            f'format="binary">{_b64(arr)}</DataArray>\n')


def vtu_text(points3: np.ndarray, cells: np.ndarray, vtk_type: int,
             point_data: dict[str, np.ndarray]) -> str:
    """A VTK XML UnstructuredGrid (binary, base64), readable by ParaView and VTK."""
    npts, ncell = len(points3), len(cells)
    nv = cells.shape[1]
    offsets = np.arange(1, ncell + 1, dtype=np.int64) * nv
    parts = ['<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0" '
             'byte_order="LittleEndian" header_type="UInt64">\n<UnstructuredGrid>\n'
             f'<Piece NumberOfPoints="{npts}" NumberOfCells="{ncell}">\n<PointData>\n']
    for name, arr in point_data.items():
        arr = np.asarray(arr, dtype=np.float64)
        parts.append(_data_array(name, arr, 1 if arr.ndim == 1 else arr.shape[1]))
    parts.append("</PointData>\n<Points>\n")
    parts.append(_data_array("Points", np.asarray(points3, np.float64), 3))
    parts.append("</Points>\n<Cells>\n")
    parts.append(_data_array("connectivity", cells.astype(np.int64).ravel(), 1))
    parts.append(_data_array("offsets", offsets, 1))
    parts.append(_data_array("types", np.full(ncell, vtk_type, dtype=np.uint8), 1))
    parts.append("</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n")
    return "".join(parts)


def pvd_text(entries: list[tuple[float, str]]) -> str:
    lines = ['<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n']
    for t, f in entries:
        lines.append(f'<DataSet timestep="{t!r}" part="0" file="{f}"/>\n')
    lines.append("</Collection>\n</VTKFile>\n")
    return "".join(lines)


def csv_line(columns: list[str], row: dict) -> str:
    """One CSV line of ``row`` in the order of ``columns`` (floats with all their digits,
    None empty)."""
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=columns).writerow({k: _fmt(row.get(k)) for k in columns})
    return buf.getvalue()


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return v
