r"""Field kinds by tensor order: how a field's unknowns make a UFL field, its tangential part,
its surface derivatives, and how it is kept tangential (the registry ``KINDS``).

The state block ``q`` holds k numbers per node; ``kind.value(block)`` is the field:

    scalar   f                                    k = 1                (order 0)
    vector   q = (q^I)                            k = m                (order 1)
    tensor   q = (q^{IJ}), any 2-tensor           k = m^2, row-major   (order 2)
    qtensor  q in Sym_0(R^m): symmetric and       k = 2 (m = 2), 5 (m = 3)
             trace-free by construction           (order 2)

(Cartesian components, paper §sec:tangential_tensor_fields: q = q^{IJ} e_I (x) e_J.) The
molecular field mu ~ dE/dq is a block of the same kind, and every field equation is tested
with directions of the kind: for Q-tensors that is the Galerkin projection onto symmetric
trace-free tensors, so q stays symmetric and trace-free to round-off whatever the transport
(gauges.tensor explains why that keeps consistent pairs dissipative).

On a curved surface the field lives in the tangent space of the continuous normal n_h
(forms.auxiliary): the energy reads it through P_h (``tangential``), and the Cartesian rate is
completed by ``tangency_correction`` so that d/dt (q . n_h) = 0 (vectors) or
d/dt (q n_h) = d/dt (n_h^T q) = 0 (2-tensors) holds with the flow (forms.flow):

    vector   qdot + (q . ndot) n
    2-tensor qdot + (q ndot) (x) n + n (x) (q^T ndot)

whose tangential part is P_h qdot (P_h): the material time derivative.
"""
from __future__ import annotations

import numpy as np
import ufl

from gauges import FAMILIES
from gauges.registry import Registry


_WORDS = {2: "two", 3: "three", 4: "four", 9: "nine"}


def _vec(block):
    return ufl.as_vector([block[i] for i in range(block.ufl_shape[0])])


class FieldKind:
    """Interface of one kind; see the module docstring."""

    name = ""
    order = 1
    description = ""
    #: the [energy] keys of the kind's own energy (energy_terms)
    energy_keys: tuple = ()
    #: field.initial when a scene does not give it, by ambient dimension m (2 flat, 3 closed)
    default_initial: dict = {}
    #: kinds that can start from field.director and field.order instead: the director by m
    default_director: dict | None = None
    default_order = ""
    #: solver.preconditioner = "auto" takes the geometry-frozen Jacobian on moving surfaces:
    #: the exact Jacobian of the kind's energy in the geometry compiles for tens of minutes
    frozen_geometry_preconditioner = False

    def energy_terms(self, coefficient, flat: bool) -> list:
        """The kind's own energy, a list of forms.energies terms; ``coefficient(key)`` is the
        value of energy.<key> (one of energy_keys)."""
        raise NotImplementedError

    def initial_description(self, m: int) -> str:
        """What field.initial must hold, in words (for the message of a wrong count)."""
        raise NotImplementedError

    @property
    def family(self):
        """The gauge family of the kind's tensor order (gauges.FAMILIES)."""
        return FAMILIES[self.order]

    def size(self, m: int) -> int:
        raise NotImplementedError

    def value(self, block, m: int):
        raise NotImplementedError

    # -- the tangent space -----------------------------------------------------------------
    def tangential(self, geo, q):
        """The field as the energy reads it: its tangential part (P_h q, P_h q P_h)."""
        raise NotImplementedError

    def project(self, geo, T):
        """Pi: the orthogonal projection onto the kind's tangential fields (with P_h)."""
        return self.tangential(geo, T)

    def project_adjoint(self, geo, T):
        """Pi^*, so that <Pi^* Pi mu, mu> = ||Pi mu||^2 exactly even though P_h is a
        projector only up to O(h^2) (forms.flow)."""
        return self.project(geo, T)

    def tangency_correction(self, q, n, ndot):
        return None

    # -- derivatives ---------------------------------------------------------------------------
    def d_xi(self, geo, f):
        """Reference derivatives of a field of this kind (shape + (dim,))."""
        raise NotImplementedError

    def gradient_norm2(self, geo, q):
        r"""|nabla q|^2, the covariant derivative of the tangential field (P_h on every
        slot of grad_S(P_h q ...)); on flat in-plane scenes |grad q|^2."""
        raise NotImplementedError

    def extrinsic_norm2(self, geo, q):
        r"""|grad_S q|^2 - |nabla q|^2: the normal parts of the surface derivative of the
        Cartesian components, written with n_h (None if there are none)."""
        return None

    def norm2(self, geo, q):
        t = self.tangential(geo, q)
        return ufl.inner(t, t)

    # -- nodal data (numpy) ---------------------------------------------------------------------
    def from_cartesian(self, T: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
        """Block values (n, k) from Cartesian values (n, m) / (n, m, m) / (n,), projected
        onto the tangent space of the unit ``normals`` (None on flat in-plane scenes)."""
        raise NotImplementedError

    def to_cartesian(self, block: np.ndarray, m: int) -> np.ndarray:
        raise NotImplementedError

    def n_initial(self, m: int) -> int:
        """Number of expressions of field.initial (Cartesian components)."""
        return self.size(m)


# -- order 0 ---------------------------------------------------------------------------------
class Scalar(FieldKind):
    name, order = "scalar", 0
    description = "scalar field f (order 0)"
    energy_keys = ("K", "omega")
    default_initial = {2: ("cos(2*pi*y)",), 3: ("z",)}

    def energy_terms(self, coefficient, flat):
        """Ginzburg-Landau K/2 |grad f|^2 + omega/4 (f^2 - 1)^2 (a scalar has no extrinsic
        part: grad_S f is tangential, and no tangent space)."""
        from .energies import DoubleWell, Gradient
        return [Gradient(coefficient("K")), DoubleWell(coefficient("omega"), tangential=False)]

    def initial_description(self, m):
        return "one expression (the scalar field)"

    def size(self, m):
        return 1

    def value(self, block, m):
        return block[0]

    def tangential(self, geo, q):
        return q

    def d_xi(self, geo, f):
        return geo.d_xi(ufl.as_vector([f]))[0, :]

    def gradient_norm2(self, geo, q):
        a = self.d_xi(geo, q)
        return ufl.dot(a, ufl.dot(geo.g_inv, a))

    def from_cartesian(self, T, normals):
        return np.asarray(T, float).reshape(-1, 1)

    def to_cartesian(self, block, m):
        return np.asarray(block).reshape(-1)


# -- order 1 ---------------------------------------------------------------------------------
class Vector(FieldKind):
    name, order = "vector", 1
    description = "tangential vector field q (order 1)"
    energy_keys = ("K", "omega")
    default_initial = {2: ("1", "0"), 3: ("-y", "x", "0")}

    def energy_terms(self, coefficient, flat):
        """Frank-Oseen K/2 |nabla q|^2 (+ K/2 |II q|^2 on curved surfaces) + omega/4
        (|q|^2 - 1)^2 (eq:FOModel)."""
        from .energies import DoubleWell, ExtrinsicCurvature, FrankOseenElastic
        K = coefficient("K")
        return ([FrankOseenElastic(K)] + ([] if flat else [ExtrinsicCurvature(K)])
                + [DoubleWell(coefficient("omega"))])

    def initial_description(self, m):
        return f"{_WORDS[m]} expressions (one per Cartesian component)"

    def size(self, m):
        return m

    def value(self, block, m):
        return _vec(block)

    def tangential(self, geo, q):
        return geo.tangential(q)

    def project(self, geo, T):
        return T if geo.codim == 0 else geo.P_field * T

    def tangency_correction(self, q, n, ndot):
        return ufl.dot(q, ndot) * n

    def d_xi(self, geo, f):
        return geo.d_xi(f)

    def gradient_norm2(self, geo, q):
        if geo.codim == 0:
            Dq = geo.grad_S(q)
            return ufl.inner(Dq, Dq)
        else:
            A = geo.tangential_left(geo.d_xi(geo.tangential(q)))
        return geo.gradient_inner(A, A)

    def extrinsic_norm2(self, geo, q):
        # n_h^T d_xi(P_h q): |II q|^2 for a tangential field (n . d_i q = -q . d_i n)
        a = ufl.dot(geo.n_field, geo.d_xi(geo.tangential(q)))
        return ufl.dot(ufl.dot(a, geo.g_inv), a)

    def from_cartesian(self, T, normals):
        v = np.asarray(T, float)
        if normals is not None:
            v = v - np.einsum("ij,ij->i", v, normals)[:, None] * normals
        return v

    def to_cartesian(self, block, m):
        return np.asarray(block).reshape(-1, m)


# -- order 2 ---------------------------------------------------------------------------------
class Tensor(FieldKind):
    name, order = "tensor", 2
    description = "tangential 2-tensor field q (order 2, general)"
    energy_keys = ("L", "a", "c")
    default_initial = {2: ("1", "0", "0", "-1"),
                       3: ("y*y", "-x*y", "0", "-x*y", "x*x", "0", "0", "0", "0")}
    frozen_geometry_preconditioner = True

    def energy_terms(self, coefficient, flat):
        """One-constant L/2 |grad_S q|^2 (the intrinsic and the extrinsic part) and the Landau
        bulk terms a/2 tr q^2 + c/4 (tr q^2)^2."""
        from .energies import Elastic, Landau, SurfaceElastic
        L = coefficient("L")
        return [Elastic(L) if flat else SurfaceElastic(L),
                Landau(coefficient("a"), coefficient("c"))]

    def initial_description(self, m):
        return (f"{_WORDS[m * m]} expressions (the {m}x{m} Cartesian components, row by row, "
                "or a list of rows)")

    def size(self, m):
        return m * m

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


class QTensor(Tensor):
    r"""q in Q^2 S: symmetric, trace-free, tangential. Unknowns: flat (m = 2)
    q = [[a, b], [b, -a]]; curved (m = 3) the five components of a symmetric trace-free 3x3
    matrix [[a0, a1, a2], [a1, a3, a4], [a2, a4, -a0 - a3]], kept tangential by the flow."""

    name, order = "qtensor", 2
    description = "Q-tensor: symmetric trace-free tangential 2-tensor (order 2)"
    default_director = {2: ("1", "0"), 3: ("-y", "x", "0")}
    default_order = "1"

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


KINDS = Registry("field kind")
for _k in (Scalar(), Vector(), Tensor(), QTensor()):
    KINDS.register(_k)


def of(geo) -> FieldKind:
    """The field kind the geometry's forms are built for (vector unless flow_forms set one)."""
    return getattr(geo, "field_kind", None) or KINDS["vector"]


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
