"""Every DOLFINx 0.5.2 (Debian 12) <-> 0.9.0 (Debian 13) difference the project touches.

Nothing else in the project branches on the DOLFINx version: meshes, elements, function
spaces, PETSc views of functions, form compilation options, geometry dofmaps and
``fem.Expression`` go through here. The differences themselves are listed, with the tests
that established them, in ``shared/docs/dolfinx-versions.md``.
"""
from __future__ import annotations

import numpy as np
import ufl
import dolfinx
from dolfinx import fem
from mpi4py import MPI

DFX = tuple(int(v) for v in dolfinx.__version__.split(".")[:2])
OLD = DFX < (0, 7)  # 0.5.x API (Debian 12)

if not OLD:
    import basix.ufl


def create_mesh(comm: MPI.Comm, cells: np.ndarray, x: np.ndarray, cell_name: str, gdim: int,
                degree: int = 1, ghosts: bool = False):
    """Distributed mesh from rank-0 arrays (other ranks pass nothing), with a Lagrange
    coordinate element of ``degree`` (1: affine cells, 2: curved triangles, nodes in
    DOLFINx's order). ``ghosts``: a layer of ghost cells (shared facets), as interior-facet
    integrals and the vertex 1-rings of the defect detection need in parallel.

    ``cells`` (num_cells, nodes) int64 and ``x`` (num_points, gdim) are read on rank 0 only.
    """
    nv = {("interval", 1): 2, ("interval", 2): 3, ("triangle", 1): 3,
          ("triangle", 2): 6}[(cell_name, degree)]
    if comm.rank != 0:
        cells = np.empty((0, nv), dtype=np.int64)
        x = np.empty((0, gdim), dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    kw = {}
    if ghosts and not OLD:   # (0.5 always has shared-facet ghosts; 0.9 has none by default)
        kw["partitioner"] = dolfinx.mesh.create_cell_partitioner(
            dolfinx.mesh.GhostMode.shared_facet)
    if OLD:
        cell = ufl.Cell(cell_name, geometric_dimension=gdim)
        # variant="equispaced" from the start, although the geometry is the same without it:
        # FFCx 0.5 compiles every coordinate element as equispaced and, on a cache miss,
        # writes that variant into the mesh's shared ufl.Mesh (ffcx/analysis.py) after the
        # form's module name was computed. Every form signed after a miss then has another
        # signature than in a process where that form was a hit, so each later process on
        # the same cache compiled again the first form behind its last miss
        # (FEniCS/dolfinx#2352; FFCx 0.6 no longer mutates the mesh, FFCx#538). With the
        # variant already there, FFCx changes nothing and signatures do not depend on the
        # cache's history (tests/test_compile_once.py).
        domain = ufl.Mesh(ufl.VectorElement("Lagrange", cell, degree, variant="equispaced"))
        return dolfinx.mesh.create_mesh(comm, cells, x, domain)
    domain = ufl.Mesh(basix.ufl.element("Lagrange", cell_name, degree, shape=(gdim,)))
    return dolfinx.mesh.create_mesh(comm, cells, x, domain, **kw)


def element(mesh, family: str, degree: int, shape: tuple[int, ...] = ()):
    """A (blocked) finite element on the mesh's cell, manifold meshes included."""
    if OLD:
        cell = mesh.ufl_cell()
        if shape == ():
            return ufl.FiniteElement(family, cell, degree)
        if len(shape) == 1:
            return ufl.VectorElement(family, cell, degree, dim=shape[0])
        return ufl.TensorElement(family, cell, degree, shape=shape)
    return basix.ufl.element(family, mesh.basix_cell(), degree, shape=shape if shape else None)


def dof_coordinates(V):
    """V.tabulate_dof_coordinates(), also for a blocked space of one component (which
    DOLFINx 0.5 calls mixed and refuses): the scalar Lagrange space of the same degree
    numbers its nodes alike."""
    try:
        return V.tabulate_dof_coordinates()
    except RuntimeError:
        el = V.ufl_element()
        deg = el.degree() if callable(getattr(el, "degree", None)) else el.degree
        return function_space(V.mesh, element(V.mesh, "Lagrange", deg)).tabulate_dof_coordinates()




def function_space(mesh, el):
    if OLD:
        return fem.FunctionSpace(mesh, el)
    return fem.functionspace(mesh, el)


def petsc_vec(f: fem.Function):
    """The ghosted PETSc Vec sharing memory with ``f`` (keep ``f`` alive while it is used)."""
    return f.vector if OLD else f.x.petsc_vec


def _comm_of(ufl_object):
    """The communicator of the mesh a form or expression lives on."""
    try:
        domains = ufl_object.ufl_domains() if isinstance(ufl_object, ufl.Form) else \
            ufl.domain.extract_domains(ufl_object)
        return domains[0].ufl_cargo().comm
    except Exception:
        return MPI.COMM_WORLD


def compile_form(a, jit_options: dict | None = None):
    """``fem.form`` with the keyword names of the installed version, compiled into
    gaugeflow's own JIT cache under its lock (run.process.jitcache: safe against interruption)."""
    from run.process import jitcache
    jit = jitcache.jit_options()
    jit.update(jit_options or {})
    with jitcache.compiling(_comm_of(a)):
        if OLD:
            return fem.form(a, jit_params=jit)
        return fem.form(a, jit_options=jit)


def quadrature_points(mesh, degree: int) -> np.ndarray:
    """basix's quadrature points of the mesh's reference cell (the same call on both
    versions), for fem.Expression at quadrature points."""
    import basix
    cell = {1: basix.CellType.interval, 2: basix.CellType.triangle}[mesh.topology.dim]
    pts, _ = basix.make_quadrature(cell, degree)
    return pts


def geometry_dofmap(mesh) -> np.ndarray:
    """(num_cells_local + ghosts, nodes_per_cell) array of geometry node indices."""
    dm = mesh.geometry.dofmap
    if OLD:
        n = dm.num_nodes
        return np.asarray(dm.array, dtype=np.int32).reshape(n, -1)
    return np.asarray(dm)


def cell_dofs(V, c: int) -> np.ndarray:
    return V.dofmap.cell_dofs(c)


def interpolation_points(V) -> np.ndarray:
    ip = V.element.interpolation_points
    return ip() if callable(ip) else ip




def num_cells_local(mesh, ghosts: bool = False) -> int:
    tdim = mesh.topology.dim
    im = mesh.topology.index_map(tdim)
    return im.size_local + (im.num_ghosts if ghosts else 0)


def original_cell_index(mesh) -> np.ndarray:
    return np.asarray(mesh.topology.original_cell_index)


def expression(expr, points: np.ndarray):
    """``fem.Expression`` compiled like compile_form (own cache, under its lock)."""
    from run.process import jitcache
    jit = jitcache.jit_options()
    with jitcache.compiling(_comm_of(expr)):
        if OLD:
            return fem.Expression(expr, points, jit_params=jit)
        return fem.Expression(expr, points, jit_options=jit)


def eval_expression(e, mesh, cells: np.ndarray) -> np.ndarray:
    if OLD:
        return e.eval(cells)
    return e.eval(mesh, cells)


def versions() -> dict:
    """Versions of everything the numbers depend on, for summary.json."""
    import sys
    import petsc4py
    from petsc4py import PETSc
    import mpi4py
    out = {
        "python": sys.version.split()[0],
        "dolfinx": dolfinx.__version__,
        "ufl": getattr(ufl, "__version__", "?"),
        "petsc": ".".join(str(v) for v in PETSc.Sys.getVersion()),
        "petsc4py": petsc4py.__version__,
        "mpi4py": mpi4py.__version__,
        "numpy": np.__version__,
    }
    for mod in ("basix", "ffcx"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover - informational only
            pass
    try:
        with open("/etc/debian_version") as fh:
            out["debian"] = fh.read().strip()
    except OSError:
        pass
    return out
