r"""Gauges of surface independence and time derivatives for tangential 2-tensor fields.

A gauge enters the total variation through (eq:deformation_transport_tensor, the weak
L2-gradient of §sec:tangential_tensor_fields)

    <dE/dX, W> = <dE/dX|_partial, W> + <dE/dq, Psi_1[X, W] q + q Psi_2^T[X, W]>,

and the time derivative of the flow is

    D_t q = qdot - Phi_1[X, V] q - q Phi_2^T[X, V],      qdot = P (d/dt q) P  (material),

with G = G[X, W] (or G[X, V]) and A = skew G (tab:gradients_of_W). The tables of the paper
(the gauges' Psi after eq:deformation_derivative_natural_tensor and in the weak L2-gradient;
the time derivatives' Phi in §"Consequences for L2-Gradient Flows", Nitschke-Voigt 2022):

    name          gauge                          Psi_1 = Phi_1   Psi_2 = Phi_2
    material      eth_S q = 0 (def:goi_tensor)   0               0
    upper-upper   eth^{##} q = 0  (q^{ij})       G               G
    lower-lower   eth^{bb} q = 0  (q_{ij})       -G^T            -G^T
    upper-lower   eth^{#b} q = 0  (q^i_j)        G               -G^T
    lower-upper   eth^{b#} q = 0  (q_i^j)        -G^T            G
    jaumann       eth_J q = 0 (def:jauman_goi)   A               A

so that the injected term is T[G] q := Psi_1 q + q Psi_2^T. Jaumann is the average of the
fully-upper and fully-lower transports and of the two mixed ones
(eq:jaumann_deformation_derivativ_relation_to_convected_tensor):
A q - q A = (1/2)(G q + q G^T - G^T q - q G) = (1/2)(G q - q G - G^T q + q G^T).

The energy rate along the flow (eq:dissipation_tensor) is

    dE/dt = -lambda ||grad_L2 E||^2 + <dE/dq, (Phi_1 - Psi_1) q + q (Phi_2 - Psi_2)^T>,

so a gauge and a time derivative of the same name (a consistent pair) dissipate.

**Q-tensors (Q^2 S, symmetric and trace-free).** With S = sym G, A = skew G, q in Q^2 S:

    material       0                                    in Q^2 S
    jaumann        A q - q A                            in Q^2 S (a commutator with a skew
                                                        matrix keeps symmetry and trace)
    upper-upper    S q + q S + (A q - q A)              symmetric, trace 2 tr(S q) != 0
    lower-lower    -(S q + q S) + (A q - q A)           symmetric, trace -2 tr(S q) != 0
    upper-lower    (S q - q S) + (A q - q A)            trace-free, S q - q S skew != 0
    lower-upper    -(S q - q S) + (A q - q A)           trace-free, S q - q S skew != 0

so only material and Jaumann preserve Q^2 S. gaugeflow keeps a Q-tensor in Q^2 S by
construction (forms.fields.QTensor: the unknowns are the components of a symmetric trace-free
matrix, and every field equation is tested with Q^2 S directions only), which is the
Galerkin projection Pi_Q of each transport onto Q^2 S. Because dE/dq is itself in Q^2 S,
<dE/dq, T q> = <dE/dq, Pi_Q T q>: the projection changes neither the injected term nor the
energy rate, and consistent pairs stay dissipative. In two tangent dimensions
S q + q S = tr(S) q + tr(S q) P for q in Q^2 S, hence

    Pi_Q T_{upper-upper} = jaumann + (div) q,   Pi_Q T_{lower-lower} = jaumann - (div) q,
    Pi_Q T_{upper-lower} = Pi_Q T_{lower-upper} = jaumann,       div = tr S = tr G,

i.e. on Q-tensors the two mixed transports coincide with Jaumann, and the fully upper/lower
ones add or remove the area dilation. (Tested in tests/test_tensor.py.)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import ufl

from .registry import Registry
from .transport import (consistent, convective_term, identity, injected_gauge_term,  # noqa: F401
                        minus_transpose, skew, zero)


@dataclass(frozen=True)
class TensorTransport:
    """One column of the tables: G -> (Psi_1, Psi_2) (or (Phi_1, Phi_2)); None for 0.

    The operators are plain matrix algebra (UFL tensors and numpy arrays alike)."""

    name: str
    symbol: str
    label: str
    left: Callable[[object], Optional[object]]
    right: Callable[[object], Optional[object]]

    def operator(self, G):
        """(Psi_1, Psi_2) at G; None for the zero transport."""
        a, b = self.left(G), self.right(G)
        return None if a is None and b is None else (a, b)

    def apply(self, G, q):
        """Psi_1 q + q Psi_2^T (None for the material transport)."""
        ops = self.operator(G)
        if ops is None:
            return None
        a, b = ops
        out = None if a is None else _mm(a, q)
        if b is not None:
            t = _mm(q, b.T)
            out = t if out is None else out + t
        return out


def _mm(a, b):
    """Matrix product of UFL tensors (ufl.dot) or numpy arrays (batched matmul)."""
    if isinstance(a, ufl.core.expr.Expr) or isinstance(b, ufl.core.expr.Expr):
        return ufl.dot(a, b)
    import numpy as np
    return np.matmul(a, b)


_ROWS = [
    ("material", "eth_S", "material", zero, zero),
    ("upper-upper", "eth^##", "upper-upper-convected", identity, identity),
    ("lower-lower", "eth^bb", "lower-lower-convected", minus_transpose, minus_transpose),
    ("upper-lower", "eth^#b", "upper-lower-convected", identity, minus_transpose),
    ("lower-upper", "eth^b#", "lower-upper-convected", minus_transpose, identity),
    ("jaumann", "eth_J", "Jaumann", skew, skew),
]

#: Gauges of surface independence of tangential 2-tensors.
GAUGES = Registry("2-tensor gauge")
#: Time derivatives D_t q = qdot - Phi_1 q - q Phi_2^T.
TIME_DERIVATIVES = Registry("2-tensor time derivative")
for _name, _sym, _label, _l, _r in _ROWS:
    GAUGES.register(TensorTransport(_name, _sym, f"{_label} gauge", _l, _r))
    TIME_DERIVATIVES.register(TensorTransport(_name, f"D_{_sym}", f"{_label} time derivative",
                                              _l, _r))

#: The transports that keep symmetric trace-free tensors symmetric and trace-free.
PRESERVE_Q = ("material", "jaumann")


def rate_mismatch(gauge: TensorTransport, time_derivative: TensorTransport, geo, q, V):
    r"""(Phi_1 - Psi_1) q + q (Phi_2 - Psi_2)^T (eq:dissipation_tensor), None if consistent."""
    if consistent(gauge, time_derivative):
        return None
    G = geo.G(V)
    a, b = time_derivative.apply(G, q), gauge.apply(G, q)
    if a is None:
        return -b
    if b is None:
        return a
    return a - b


#: The convected gauges as transports with fixed proxy components (for the gauge identity,
#: eq:deformation_transport_tensor; run.verify.gauge_identity): for a deformation gradient X
#: (and its inverse Xi), (the components of q, q from given components). Jaumann is the
#: average of the fully upper and fully lower transports
#: (eq:jaumann_deformation_derivativ_relation_to_convected_tensor).
PROXIES = {
    "upper-upper": (lambda X, Xi, q: Xi * q * Xi.T, lambda X, Xi, C: X * C * X.T),  # q^{ij}
    "lower-lower": (lambda X, Xi, q: X.T * q * X, lambda X, Xi, C: Xi.T * C * Xi),  # q_{ij}
    "upper-lower": (lambda X, Xi, q: Xi * q * X, lambda X, Xi, C: X * C * Xi),      # q^i_j
    "lower-upper": (lambda X, Xi, q: X.T * q * Xi.T, lambda X, Xi, C: Xi.T * C * X.T),  # q_i^j
}
JAUMANN_AVERAGE = ("upper-upper", "lower-lower")
