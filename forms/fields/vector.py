"""Order 1: a tangential vector field q (paper §sec:vector_fields), in Cartesian components."""
from __future__ import annotations

import numpy as np
import ufl

from .base import _WORDS, FieldKind, FieldView, pad3


def _vec(block):
    return ufl.as_vector([block[i] for i in range(block.ufl_shape[0])])


class VectorView(FieldView):
    label = "|q|"

    def point_data(self):
        return {"q": pad3(self.values), "q_length": np.linalg.norm(self.values, axis=1)}

    def molecular_point_data(self):
        return {"mu": pad3(self.values)}

    @property
    def colour(self):
        return np.linalg.norm(self.values, axis=1)

    @property
    def glyphs(self):
        return self.values

    @property
    def defect_field(self):
        return self.values


class Vector(FieldKind):
    name, order = "vector", 1
    description = "tangential vector field q (order 1)"
    view_class = VectorView
    energy_keys = ("K", "omega")
    default_initial = {2: ("1", "0"), 3: ("-y", "x", "0")}
    ill_posed_reason = "c = (q.n)^2 for a wave along n"
    symbol_basis = np.eye(2)

    def energy_terms(self, coefficient, flat):
        """Frank-Oseen K/2 |nabla q|^2 (+ K/2 |II q|^2 on curved surfaces) + omega/4
        (|q|^2 - 1)^2 (eq:FOModel)."""
        from ..energies import DoubleWell, ExtrinsicCurvature, FrankOseenElastic
        K = coefficient("K")
        return ([FrankOseenElastic(K)] + ([] if flat else [ExtrinsicCurvature(K)])
                + [DoubleWell(coefficient("omega"))])

    def initial_description(self, m):
        return f"{_WORDS[m]} expressions (one per Cartesian component)"

    def size(self, m):
        return m

    def shape(self, m):
        return (m,)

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

    def in_frame(self, q, F):
        return np.einsum("pia,pi->pa", F, q)

    def transport_columns(self, transport, G, q):
        M = transport.operator(G)
        if M is None:
            return np.zeros_like(q)
        return np.einsum("pik,pk->pi", np.asarray(M), q)
