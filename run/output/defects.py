"""Topological defects of a tangential vector field on a triangulated surface.

The charge of a triangle is the winding number of q along its boundary, measured with a
discrete Levi-Civita connection (vertex frames and parallel transport along edges): with the
field's angle theta_v in a tangent frame at every vertex (vertex normals n_v), the transport
angle rho_ij of frame i carried to vertex j along the edge (the smallest rotation taking n_i
to n_j), and the field's rotation along the edge d_ij = wrap(theta_j - theta_i - rho_ij) in
(-pi, pi], the charge of triangle (a, b, c) is

    k = round( (d_ab + d_bc + d_ca + K_abc) / 2 pi ),   K_abc = wrap(rho_ab + rho_bc + rho_ca),

K the holonomy of the loop (the curvature inside it). d_ji = -d_ij exactly, so a zero of the
field on an edge (symmetric data put it there) is counted once, in one of the two triangles,
and the charges of all triangles add up to the Euler characteristic chi(S) (Poincare-Hopf:
2 on a sphere, 0 on a torus) whenever the field is resolved (each |d| and |K| well below pi).
Vertices where |q| is tiny make angles meaningless; the smallest |q| at a defect's triangle is
reported with it.

**Line fields (Q-tensors, 2-tensors).** A director d is defined up to sign: its angle is
measured as p theta with p = 2, from the doubled components (e1.Q e1 - e2.Q e2, 2 e1.Q e2) of
the symmetric trace-free part of q in the vertex frame, and the transport rotates it by
p rho. The winding of the doubled angle is an integer k and the charge k/p is a multiple of
1/2; they add up to chi(S) as well (four +1/2 on a sphere).
"""
from __future__ import annotations

import numpy as np


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _frames(N):
    """An orthonormal tangent frame (e1, e2) per vertex normal N (n, 3)."""
    ref = np.where(np.abs(N[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = ref - np.einsum("ij,ij->i", ref, N)[:, None] * N
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(N, e1)


def _transport(v, a, b):
    """Rotate vectors v by the smallest rotation taking unit a to unit b (row-wise)."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1)
    c = np.einsum("ij,ij->i", a, b)
    k = axis / np.maximum(s, 1e-300)[:, None]
    return (v * c[:, None] + np.cross(k, v) * s[:, None]
            + k * np.einsum("ij,ij->i", k, v)[:, None] * (1 - c)[:, None])


def _angle(q, e1, e2):
    """(p, p theta): the field's angle in the frame (e1, e2), p = 1 for vectors (n, 3), p = 2
    for 2-tensors (n, 3, 3) (the angle of the doubled components)."""
    if q.ndim == 2:
        return 1, np.arctan2(np.einsum("ij,ij->i", q, e2), np.einsum("ij,ij->i", q, e1))
    a, b = _doubled(q, e1, e2)
    return 2, np.arctan2(b, a)


def _doubled(Q, e1, e2):
    """(e1.Q e1 - e2.Q e2, e1.Q e2 + e2.Q e1): the symmetric trace-free part of Q in the
    frame, rotating with twice the director's angle."""
    Qe1, Qe2 = np.einsum("nij,nj->ni", Q, e1), np.einsum("nij,nj->ni", Q, e2)
    return (np.einsum("ni,ni->n", e1, Qe1) - np.einsum("ni,ni->n", e2, Qe2),
            np.einsum("ni,ni->n", e1, Qe2) + np.einsum("ni,ni->n", e2, Qe1))


def triangle_charges(points: np.ndarray, tris: np.ndarray, q: np.ndarray,
                     normals: np.ndarray | None = None) -> np.ndarray:
    """Charge of q around every triangle (points (n, 3), tris (m, 3), q (n, 3) or a 2-tensor
    (n, 3, 3); the vertex normals are the area-weighted face normals if not given): integers
    for vectors, multiples of 1/2 for 2-tensors (line fields)."""
    if normals is None:
        fn = np.cross(points[tris[:, 1]] - points[tris[:, 0]],
                      points[tris[:, 2]] - points[tris[:, 0]])
        normals = np.zeros_like(points)
        for k in range(3):
            np.add.at(normals, tris[:, k], fn)
    N = normals / np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
    e1, e2 = _frames(N)
    p, theta = _angle(q, e1, e2)

    def edge(i, j):
        # computed once per undirected edge (from its lower to its higher vertex index) and
        # negated for the other direction, so that d_ji = -d_ij holds exactly (at d = +-pi
        # too)
        flip = i > j
        lo, hi = np.where(flip, j, i), np.where(flip, i, j)
        t = _transport(e1[lo], N[lo], N[hi])
        rho = np.arctan2(np.einsum("ij,ij->i", t, e2[hi]), np.einsum("ij,ij->i", t, e1[hi]))
        d = _wrap(theta[hi] - theta[lo] - p * rho)
        sign = np.where(flip, -1.0, 1.0)
        return sign * d, sign * rho

    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    dab, rab = edge(a, b)
    dbc, rbc = edge(b, c)
    dca, rca = edge(c, a)
    K = _wrap(rab + rbc + rca)
    k = np.rint((dab + dbc + dca + p * K) / (2 * np.pi)).astype(int)
    return k if p == 1 else k / p


def zero_in_triangle(X: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Where the linear interpolant of q vanishes in each triangle (X, q: (m, 3, 3) vertex
    positions and field values): with q projected onto the triangle's plane, the barycentric
    lambda with sum_i lambda_i q_i = 0, sum_i lambda_i = 1. A triangle that winds has its zero
    inside up to the tangent-plane mismatch between its vertices; lambda is clipped to the
    triangle (and the centroid kept where the system is singular)."""
    n = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    e1, e2 = _frames(n)
    if q.ndim == 3:
        qt = np.stack([np.einsum("mij,mj->mi", q, e1), np.einsum("mij,mj->mi", q, e2)], axis=1)
    else:   # 2-tensors (m, 3, 3, 3): the doubled components at each vertex
        qt = np.stack([np.stack(_doubled(q[:, i], e1, e2), axis=1) for i in range(3)], axis=2)
    M = np.concatenate([qt, np.ones((len(X), 1, 3))], axis=1)      # (m, 3, 3)
    lam = np.full((len(X), 3), 1.0 / 3.0)
    ok = np.abs(np.linalg.det(M)) > 1e-14 * np.abs(M).max(axis=(1, 2)) ** 3
    if ok.any():
        rhs = np.zeros((int(ok.sum()), 3))
        rhs[:, 2] = 1.0
        sol = np.linalg.solve(M[ok], rhs[..., None])[..., 0]
        sol = np.clip(sol, 0.0, None)
        lam[ok] = sol / np.maximum(sol.sum(axis=1), 1e-300)[:, None]
    return np.einsum("mi,mij->mj", lam, X)


def find(points, tris, q, normals=None) -> list[dict]:
    """Defects as a list of {x, y, z, charge, q_min}: every triangle with a non-zero winding
    number, placed at the zero of the field's linear interpolant in it (zero_in_triangle)."""
    k = triangle_charges(points, tris, q, normals)
    idx = np.nonzero(k)[0]
    cent = zero_in_triangle(points[tris[idx]], q[tris[idx]])
    qmin = np.sqrt(np.sum(q.reshape(len(q), -1) ** 2, axis=1))[tris[idx]].min(axis=1)
    kind = int if q.ndim == 2 else float
    found = [{"x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "charge": kind(c),
              "q_min": float(m)} for p, c, m in zip(cent, k[idx], qmin)]
    # in order of position, not of the triangles (whose order depends on the partition)
    return sorted(found, key=lambda d: tuple(round(d[a], 9) for a in "xyz"))


def summarize(defects: list[dict]) -> dict:
    charges = [d["charge"] for d in defects]
    counts = {}
    for c in charges:
        key = f"{c:+d}" if isinstance(c, int) else f"{c:+g}"
        counts[key] = counts.get(key, 0) + 1
    total = sum(charges)
    return {"count": len(charges), "total_charge": total if any(
        isinstance(c, float) for c in charges) else int(total), "by_charge": counts}
