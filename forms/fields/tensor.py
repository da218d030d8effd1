r"""Order 2: tangential 2-tensor fields (paper §sec:tangential_tensor_fields), the general
``tensor`` and the symmetric trace-free ``qtensor`` (Landau-de Gennes), with the director and
scalar order of their symmetric trace-free part."""
from __future__ import annotations

import numpy as np
import ufl

from .base import _WORDS, Batched, FieldKind, FieldView, pad3


class TensorView(FieldView):
    r"""The director d (the unit eigenvector of the largest eigenvalue of the tangential
    symmetric trace-free part) and the order S = 2 lambda_max, so that Q = S (d (x) d - P/2)
    has order S and director d; |q| the Frobenius norm. Pictures draw headless director lines
    of length ~ S, coloured by S; defects are those of the line field d, of charge k/2."""

    label = "order S"
    headless = True

    def __init__(self, values, normals):
        super().__init__(values, normals)
        self.director, self.order = director_and_order(values, normals)

    def _Q9(self):
        Q = self.values
        m = Q.shape[1]
        Q3 = np.zeros((len(Q), 3, 3))
        Q3[:, :m, :m] = Q
        return Q3.reshape(len(Q), 9)

    def point_data(self):
        Q = self.values
        return {"Q": self._Q9(), "director": pad3(self.director), "order": self.order,
                "q_norm": np.sqrt(np.sum(Q.reshape(len(Q), -1) ** 2, axis=1))}

    def molecular_point_data(self):
        return {"mu_Q": self._Q9()}

    @property
    def colour(self):
        return self.order

    @property
    def glyphs(self):
        return self.director * np.maximum(self.order, 0.0)[:, None]

    @property
    def defect_field(self):
        return self.values


class Tensor(FieldKind):
    name, order = "tensor", 2
    description = "tangential 2-tensor field q (order 2, general)"
    view_class = TensorView
    energy_keys = ("L", "a", "c")
    default_initial = {2: ("1", "0", "0", "-1"),
                       3: ("y*y", "-x*y", "0", "-x*y", "x*x", "0", "0", "0", "0")}
    frozen_geometry_preconditioner = True
    ill_posed_reason = "the transport of the time derivative against the gauge's"
    symbol_basis = np.eye(4)

    def energy_terms(self, coefficient, flat):
        """One-constant L/2 |grad_S q|^2 (the intrinsic and the extrinsic part) and the Landau
        bulk terms a/2 tr q^2 + c/4 (tr q^2)^2."""
        from ..energies import Elastic, Landau, SurfaceElastic
        L = coefficient("L")
        return [Elastic(L) if flat else SurfaceElastic(L),
                Landau(coefficient("a"), coefficient("c"))]

    def initial_description(self, m):
        return (f"{_WORDS[m * m]} expressions (the {m}x{m} Cartesian components, row by row, "
                "or a list of rows)")

    def size(self, m):
        return m * m

    def shape(self, m):
        return (m, m)

    def value(self, block, m):
        return ufl.as_matrix([[block[m * i + j] for j in range(m)] for i in range(m)])

    def tangential(self, geo, q):
        return geo.tangential_both(q)

    def project(self, geo, T):
        return T if geo.codim == 0 else geo.P_field * T * geo.P_field

    def tangency_correction(self, q, n, ndot):
        return ufl.outer(ufl.dot(q, ndot), n) + ufl.outer(n, ufl.dot(q.T, ndot))

    def d_xi(self, geo, T):
        m = T.ufl_shape[0]
        rows = [geo.d_xi(ufl.as_vector([T[i, j] for j in range(m)])) for i in range(m)]
        dim = rows[0].ufl_shape[1]
        return ufl.as_tensor([[[rows[i][j, a] for a in range(dim)] for j in range(m)]
                              for i in range(m)])

    def gradient_norm2(self, geo, q):
        i, j, k, l, a, b = ufl.indices(6)
        D = self.d_xi(geo, self.tangential(geo, q))
        if geo.codim != 0:
            P = geo.P_field
            D = ufl.as_tensor(P[i, k] * P[j, l] * D[k, l, a], (i, j, a))
        return D[i, j, a] * geo.g_inv[a, b] * D[i, j, b]

    def surface_gradient_norm2(self, geo, q):
        r"""|grad_S (P_h q P_h)|^2 of the Cartesian components: |nabla q|^2 plus the
        extrinsic part, in one expression (no projections of the 3-tensor: the cheapest form
        of the one-constant energy L/2 ||grad_S q||^2, by far the smallest kernels)."""
        i, j, a, b = ufl.indices(4)
        D = self.d_xi(geo, self.tangential(geo, q))
        return D[i, j, a] * geo.g_inv[a, b] * D[i, j, b]

    def extrinsic_norm2(self, geo, q):
        # the slots of d_xi(P q P) along n_h: n_h^T d_xi q and d_xi q n_h, i.e. |II q|^2 +
        # |q II|^2 for a tangential q (n.(d_a q) = -(d_a n) q); the normal-normal slot
        # n^T d_a q n = 0 vanishes for tangential q
        i, j, a, b = ufl.indices(4)
        D = self.d_xi(geo, self.tangential(geo, q))
        n = geo.n_field
        left = ufl.as_tensor(n[i] * D[i, j, a], (j, a))
        right = ufl.as_tensor(D[j, i, a] * n[i], (j, a))
        return (left[j, a] * geo.g_inv[a, b] * left[j, b]
                + right[j, a] * geo.g_inv[a, b] * right[j, b])

    def n_initial(self, m):
        return m * m

    def _tangential_np(self, T, normals):
        T = np.asarray(T, float)
        if normals is None:
            return T
        P = np.eye(T.shape[1])[None] - np.einsum("pi,pj->pij", normals, normals)
        return P @ T @ P

    def from_cartesian(self, T, normals):
        T = self._tangential_np(T, normals)
        return T.reshape(len(T), -1)

    def to_cartesian(self, block, m):
        return np.asarray(block).reshape(-1, m, m)

    def in_frame(self, q, F):
        return np.einsum("pia,pij,pjb->pab", F, q, F)

    def transport_columns(self, transport, G, q):
        t = transport.apply(G, np.asarray(q).view(Batched))
        if t is None:
            return np.zeros((len(q), q.shape[1] * q.shape[2]))
        return np.asarray(t).reshape(len(q), -1)


class QTensor(Tensor):
    r"""q in Q^2 S: symmetric, trace-free, tangential. Unknowns: flat (m = 2)
    q = [[a, b], [b, -a]]; curved (m = 3) the five components of a symmetric trace-free 3x3
    matrix [[a0, a1, a2], [a1, a3, a4], [a2, a4, -a0 - a3]], kept tangential by the flow."""

    name, order = "qtensor", 2
    description = "Q-tensor: symmetric trace-free tangential 2-tensor (order 2)"
    default_director = {2: ("1", "0"), 3: ("-y", "x", "0")}
    default_order = "1"
    ill_posed_reason = ("on Q-tensors the upper-upper and lower-lower transports differ by "
                        "the area dilation, +-(div V) q, and their product feeds -|q|^2 back")
    #: Sym_0(R^2): [[1, 0], [0, -1]] / sqrt 2 and [[0, 1], [1, 0]] / sqrt 2
    symbol_basis = np.array([[1, 0], [0, 1], [0, 1], [-1, 0]], float) / np.sqrt(2.0)

    def initial_block(self, values, m, normals, director=False):
        """With ``director``: Q = S (d (x) d - P/2) from m director components and S."""
        if not director:
            return super().initial_block(values, m, normals)
        return self.from_cartesian(qtensor_from_director(values[:, :m], values[:, m], normals),
                                   normals)

    def size(self, m):
        return {2: 2, 3: 5}[m]

    def value(self, block, m):
        c = [block[i] for i in range(self.size(m))]
        if m == 2:
            return ufl.as_matrix([[c[0], c[1]], [c[1], -c[0]]])
        return ufl.as_matrix([[c[0], c[1], c[2]], [c[1], c[3], c[4]],
                              [c[2], c[4], -c[0] - c[3]]])

    def project(self, geo, T):
        r"""Pi_Q T = B sym(T) B - (1/2) <B^2, T> B with B = P_h (the symmetric trace-free
        tangential part for an exact projector B = P)."""
        if geo.codim == 0:
            S = ufl.sym(T)
            return S - 0.5 * ufl.tr(S) * ufl.Identity(T.ufl_shape[0])
        B = geo.P_field
        return B * ufl.sym(T) * B - 0.5 * ufl.inner(B * B, T) * B

    def project_adjoint(self, geo, T):
        r"""Pi_Q^* R = B sym(R) B - (1/2) tr(B R) B^2."""
        if geo.codim == 0:
            return self.project(geo, T)
        B = geo.P_field
        return B * ufl.sym(T) * B - 0.5 * ufl.tr(B * T) * (B * B)

    def n_initial(self, m):
        return m * m

    def from_cartesian(self, T, normals):
        T = self._tangential_np(T, normals)
        S = 0.5 * (T + np.swapaxes(T, 1, 2))
        m = S.shape[1]
        # trace-free in the tangent plane: subtract tr(S)/2 P (P = I in the flat plane)
        P = np.eye(m)[None] if normals is None else \
            np.eye(m)[None] - np.einsum("pi,pj->pij", normals, normals)
        S = S - 0.5 * np.trace(S, axis1=1, axis2=2)[:, None, None] * P
        if m == 2:
            return np.stack([S[:, 0, 0], S[:, 0, 1]], axis=1)
        return np.stack([S[:, 0, 0], S[:, 0, 1], S[:, 0, 2], S[:, 1, 1], S[:, 1, 2]], axis=1)

    def to_cartesian(self, block, m):
        c = np.asarray(block).reshape(-1, self.size(m))
        if m == 2:
            return np.stack([np.stack([c[:, 0], c[:, 1]], 1),
                             np.stack([c[:, 1], -c[:, 0]], 1)], 1)
        return np.stack([np.stack([c[:, 0], c[:, 1], c[:, 2]], 1),
                         np.stack([c[:, 1], c[:, 3], c[:, 4]], 1),
                         np.stack([c[:, 2], c[:, 4], -c[:, 0] - c[:, 3]], 1)], 1)


def qtensor_from_director(d: np.ndarray, S: np.ndarray, normals: np.ndarray | None):
    r"""Q = S (d (x) d - P/2) with d projected onto the tangent plane and normalized (where
    d has a tangential part; Q = 0 elsewhere)."""
    d = np.asarray(d, float)
    m = d.shape[1]
    if normals is not None:
        d = d - np.einsum("ij,ij->i", d, normals)[:, None] * normals
        P = np.eye(m)[None] - np.einsum("pi,pj->pij", normals, normals)
    else:
        P = np.broadcast_to(np.eye(m), (len(d), m, m))
    L = np.linalg.norm(d, axis=1)
    d = d / np.maximum(L, 1e-300)[:, None]
    Q = np.asarray(S, float)[:, None, None] * (np.einsum("pi,pj->pij", d, d) - 0.5 * P)
    Q[L < 1e-12] = 0.0
    return Q


def director_and_order(T: np.ndarray, normals: np.ndarray | None):
    r"""Director (unit eigenvector of the largest eigenvalue of the tangential symmetric
    trace-free part) and scalar order S = 2 lambda_max, so that Q = S (d (x) d - P/2) gives
    back S and d; for a general 2-tensor the same of its symmetric trace-free part. Rows of
    T: (n, m, m)."""
    T = np.asarray(T, float)
    m = T.shape[1]
    Sym = 0.5 * (T + np.swapaxes(T, 1, 2))
    if normals is not None:
        P = np.eye(m)[None] - np.einsum("pi,pj->pij", normals, normals)
        Sym = P @ Sym @ P
        # remove the normal eigenvector from competition: shift it far down
        Sym = Sym - 0.5 * np.trace(Sym, axis1=1, axis2=2)[:, None, None] * P \
            - 1e6 * np.einsum("pi,pj->pij", normals, normals)
    else:
        Sym = Sym - 0.5 * np.trace(Sym, axis1=1, axis2=2)[:, None, None] * np.eye(m)[None]
    w, v = np.linalg.eigh(Sym)
    d = v[:, :, -1]
    return d, 2.0 * w[:, -1]
