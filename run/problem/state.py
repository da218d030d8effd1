"""The blocks of a gradient-flow state y (one blocked Lagrange function, node-major): access
by name, setting them from the scene's data, the nodal normals of the fields' tangent space,
and gathering the surface for output."""
from __future__ import annotations

import numpy as np
from dolfinx import fem

from run.process import compat
from run.solvers.linear import DIFFERENTIAL


class StateBlocks:
    """``y``: the state Function on the blocked space (bs entries per node); ``blocks``: the
    forms.variations.Blocks of the model (names, sizes, offsets); ``Vc``: the space of one
    block of m components, numbering the nodes as y's space does (checked); ``surface``: the
    reference surface; ``kind``: the field kind (forms.fields) or None; ``fixed_normal``: n_h
    of a fixed curved surface (a Function on Vc) or None."""

    def __init__(self, y, blocks, Vc, surface, kind, m: int, degree: int, fixed_normal=None):
        self.y, self.Vc, self.surface, self.kind = y, Vc, surface, kind
        self.m, self.degree = m, degree
        self.names = list(blocks.names)
        self.sizes = dict(blocks.sizes)
        self.offsets = dict(blocks.offsets)
        self.fixed_normal = fixed_normal
        self.cells = np.arange(compat.num_cells_local(surface.mesh), dtype=np.int32)
        W = y.function_space
        bs = W.dofmap.index_map_bs
        xW, xV = W.tabulate_dof_coordinates(), Vc.tabulate_dof_coordinates()
        if xW.shape != xV.shape or not np.allclose(xW, xV, rtol=0, atol=1e-12):
            raise RuntimeError("the block space and the state space number nodes differently")
        nodes = np.arange(len(xV))[:, None]
        #: per block, the indices of its entries in y: node n's block at n*bs + offset
        self.maps = {n: (nodes * bs + self.offsets[n] + np.arange(self.sizes[n])[None, :])
                     .reshape(-1) for n in self.names}

    def has(self, name: str) -> bool:
        return name in self.maps

    def block(self, name: str) -> np.ndarray:
        """Local (owned + ghost) values of one block, shape (nnodes, k) (k = m except for
        the field of a scalar or 2-tensor kind)."""
        return self.y.x.array[self.maps[name]].reshape(-1, self.sizes[name])

    def set_block(self, name: str, values: np.ndarray):
        self.y.x.array[self.maps[name]] = np.asarray(values).reshape(-1)
        self.y.x.scatter_forward()

    def owned_entries(self, differential: bool) -> np.ndarray:
        """Sorted local indices of the owned entries of y in the differential blocks (u, q)
        or in the algebraic ones (mu, auxiliary); empty if the problem has none."""
        n_owned = compat.petsc_vec(self.y).getLocalSize()
        parts = [idx[idx < n_owned] for name, idx in self.maps.items()
                 if (name in DIFFERENTIAL) == differential]
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)

    def field_cartesian(self, name: str = "q") -> np.ndarray:
        """Nodal Cartesian values of the field (or mu): (n,), (n, m) or (n, m, m)."""
        return self.kind.to_cartesian(self.block(name), self.m)

    def nodal_normals(self):
        """Unit normals at the nodes of the fields' tangent space (None on flat scenes and
        where no normal field is needed)."""
        if "nh" in self.names:
            n = self.block("nh")
        elif self.fixed_normal is not None:
            f = fem.Function(self.Vc)
            f.interpolate(self.fixed_normal)
            n = f.x.array.reshape(-1, self.m)
        else:
            return None
        return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]

    def set_field_from_points(self, fn, ncomp: int, director=False) -> float:
        """Set q from ``fn(points) -> (npts, ncomp)`` Cartesian values (or, with
        ``director``, m director components and the order S), projected onto the kind's
        tangential fields at the nodes (kind.initial_block); returns the periodicity
        mismatch."""
        V = compat.function_space(self.surface.mesh, compat.element(
            self.surface.mesh, "Lagrange", self.degree, shape=(ncomp,)))
        tmp = fem.Function(V)
        mismatch = self.surface.interpolate(tmp, fn)
        vals = tmp.x.array.reshape(-1, ncomp)
        self.set_block("q", self.kind.initial_block(vals, self.m, self.nodal_normals(), director))
        return mismatch

    def set_block_from_points(self, name: str, fn) -> float:
        """Set a block from ``fn(points) -> (npts, m)`` at the reference coordinates of the
        dof points (see the surface's interpolate); returns the periodicity mismatch."""
        tmp = fem.Function(self.Vc)
        mismatch = self.surface.interpolate(tmp, fn)
        self.set_block(name, tmp.x.array.reshape(-1, self.m))
        return mismatch

    def cell_values(self):
        """Owned cells' reference dof points and block values (for the flat output)."""
        pts = self.surface.flat_points(self.Vc)[: len(self.cells)]
        nodes = np.array([compat.cell_dofs(self.Vc, c) for c in self.cells])
        data = {n: self.block(n)[nodes] for n in self.names if n in ("u", "q", "mu")}
        return pts, data

    def gather_surface(self, extra: dict | None = None):
        """Collective: on rank 0, the reference node positions Y (N, 3), the triangles (global
        node indices, DOLFINx's node order per cell) and the nodal values of every block and
        of ``extra`` ({name: local array (nnodes, k)}); None elsewhere."""
        comm = self.y.function_space.mesh.comm
        im = self.Vc.dofmap.index_map
        glob = np.asarray(im.local_to_global(np.arange(im.size_local + im.num_ghosts,
                                                       dtype=np.int32)))
        owned, N = im.size_local, im.size_global
        Y = self.Vc.tabulate_dof_coordinates()[:owned, :3]
        vals = {n: self.block(n)[:owned] for n in self.names}
        for k, v in (extra or {}).items():
            vals[k] = np.asarray(v)[:owned]
        cells = np.array([glob[compat.cell_dofs(self.Vc, c)] for c in self.cells])
        data = comm.gather((glob[:owned], Y, vals, cells), root=0)
        if comm.rank != 0:
            return None
        out = {"Y": np.zeros((N, 3)), "cells": np.concatenate([d[3] for d in data])}
        for idx, Yr, _, _ in data:
            out["Y"][idx] = Yr
        for k in data[0][2]:
            arr = np.zeros((N,) + data[0][2][k].shape[1:])
            for idx, _, vr, _ in data:
                arr[idx] = vr[k]
            out[k] = arr
        return out
