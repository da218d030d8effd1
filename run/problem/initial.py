"""The initial state of a problem from the scene's expressions: the displacement, the field
(projected onto the kind's tangential fields and perturbed by field.noise), then every
algebraic block consistently (a consistent DAE start). Non-periodic, non-finite or folding
initial data are InputErrors that name the key."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from run.process.errors import InputError
from run.scene.expressions import Expression
from run.scene.tomltext import show


def _splitmix(x: np.ndarray) -> np.ndarray:
    """A 64-bit integer hash (splitmix64), vectorized."""
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return x ^ (x >> np.uint64(31))


def point_noise(points: np.ndarray, seed: int, ncomp: int) -> np.ndarray:
    """Uniform random numbers in [-1, 1] per point and component, a function of the point's
    coordinates and the seed only: the same on every number of ranks and dof numbering."""
    key = np.round(np.asarray(points, float) * 1e9).astype(np.int64).view(np.uint64)
    h = _splitmix(np.full(len(points), np.uint64(seed & 0xFFFFFFFFFFFFFFFF)))
    for k in range(key.shape[1]):
        h = _splitmix(h ^ key[:, k])
    out = np.empty((len(points), ncomp))
    for c in range(ncomp):
        h = _splitmix(h + np.uint64(c + 1))
        out[:, c] = (h >> np.uint64(11)).astype(np.float64) / float(1 << 53) * 2.0 - 1.0
    return out


def _expr_fn(exprs, scene):
    """points (n, 2 or 3) -> values (n, len(exprs)) of the scene's expressions."""
    fns = [Expression(e) for e in exprs]
    if scene.flat:
        Lx, Ly = scene.surface.size
        return lambda p: np.column_stack([e(p[:, 0], p[:, 1], Lx, Ly) for e in fns])
    return lambda p: np.column_stack([e(p[:, 0], p[:, 1], z=p[:, 2]) for e in fns])


def _check_block(problem, block, name, given, mismatch, scene):
    if not problem.finite():
        raise InputError(f"{name} = {show(given)} evaluates to NaN or inf on the mesh")
    scale = max(1.0, float(problem.comm.allreduce(
        np.max(np.abs(problem.block(block)), initial=0.0), op=MPI.MAX)))
    if mismatch > 1e-9 * scale:
        Lx, Ly = scene.surface.size
        raise InputError(f"{name} = {show(given)} is not periodic on the "
                         f"{Lx:g} x {Ly:g} rectangle (values differ by {mismatch:.3g} "
                         "across the identified sides)")


#: a tangential part below this fraction of the given field is the projection's round-off
ROUND_OFF = 1e-12


def _tangential_part(name, given, qn: float, size: float):
    """A field on a closed surface whose tangential part is zero, or round-off of its size
    (a normal field, e.g. (x, y, z) on the sphere: 6e-16 at refinement 1), is refused. q = 0
    is a critical point of every field energy that is even in q (all built-in ones: dE/dq = 0
    there), so such a run would evolve its round-off only: amplified by the instability of
    q = 0 for a double well or a < 0, which depends on the ranks and the BLAS and is not a
    result; and with a stable q = 0 (a > 0) nothing of the field would happen at all."""
    if qn > ROUND_OFF * size and qn > 0.0:
        return
    what = "is zero on this surface" if size == 0.0 else (
        f"has no tangential part on this surface (it is normal everywhere: its tangential "
        f"part, {qn:.2g}, is round-off of its size {size:.3g})")
    raise InputError(f"{name} = {show(given)} {what}; q = 0 is a critical point of the "
                     "energy and the run would evolve round-off only: give a field with a "
                     "tangential part, or field.noise > 0 for a seeded perturbation")


def _with_noise(fn, fld, n: int, director: bool, width: int):
    """fn plus field.noise on the Cartesian components (the director's, not on S)."""
    if fld.noise <= 0:
        return fn
    amp, seed = fld.noise, fld.seed
    nd = n - 1 if director else n

    def noisy(p):
        v = fn(p)
        noise = point_noise(p, seed, max(width, nd))
        v[:, :nd] += amp * noise[:, :nd]
        return v
    return noisy


def set_initial_state(problem, scene):
    """u0, q0 from the scene's expressions, then the algebraic blocks (consistent_start) and
    the constraints' targets."""
    if problem.has("u"):
        given = list(scene.surface.displacement)
        with np.errstate(all="ignore"):   # non-finite values are reported below, in words
            mismatch = problem.set_block_from_points("u", _expr_fn(given, scene))
        _check_block(problem, "u", "surface.displacement", given, mismatch, scene)
    if problem.has("q"):
        fld = scene.field
        if problem.has("nh"):
            problem.project_normal()      # the field's tangent space comes from the surface
        director = bool(fld.director) and not fld.initial
        if director:
            given = {"director": list(fld.director), "order": fld.order}
            name = "field.director with field.order"
            exprs = list(fld.director) + [fld.order]
        else:
            given, name = list(fld.initial), "field.initial"
            exprs = list(fld.initial)
        fn = _with_noise(_expr_fn(exprs, scene), fld, len(exprs), director, scene.m)
        seen = [0.0]     # the largest Cartesian value given (before the projection)

        def measured(pts):
            v = fn(pts)
            with np.errstate(all="ignore"):
                seen[0] = max(seen[0], float(np.nanmax(np.abs(v), initial=0.0)))
            return v
        with np.errstate(all="ignore"):
            mismatch = problem.set_field_from_points(measured, len(exprs), director=director)
        _check_block(problem, "q", name, given, mismatch, scene)
        qc = problem.field_cartesian("q")
        qn = problem.comm.allreduce(float(np.max(np.abs(qc), initial=0.0)), op=MPI.MAX)
        size = problem.comm.allreduce(seen[0], op=MPI.MAX)
        if scene.closed:
            _tangential_part(name, given, qn, size)
    omin, where = problem.orientation_min()
    if omin <= 0:
        at = ", ".join(f"{w:.3g}" for w in where)
        raise InputError(f"surface.displacement folds the initial surface: det(dX/dY) = "
                         f"{omin:.3g} near ({at})")
    problem.consistent_start()
    problem.set_constraint_targets()
