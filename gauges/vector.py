r"""Gauges of surface independence and time derivatives for tangential vector fields.

A gauge says how a field q is carried along when the surface is deformed by W; it enters the
total variation through the injected term (eq:deformation_transport_vector, eq:L2Grad_weak)

    <dE/dX, W> = <dE/dX|_partial, W> + <dE/dq, Psi[X, W] q>,

and the time derivative of the flow (eq:time_derivatives_vector) is

    D_t q = qdot - Phi[X, V] q ,          qdot = P d/dt q  (material derivative),

with G = G[X, W] (or G[X, V]), S = sym G, A = skew G (tab:gradients_of_W):

    name        gauge (def.)                Psi      time derivative       Phi
    material    eth_S q = 0  (goi_vector)   0        qdot                  0
    upper       eth^# q = 0  (upper_goi)    G        upper-convected       G
    lower       eth^b q = 0  (lower_goi)    -G^T     lower-convected       -G^T
    jaumann     eth_J q = 0  (jauman_goi)   A        Jaumann (corotational) A

The energy rate along the flow is (eq:dissipation)

    dE/dt = -lambda ||grad_L2 E||^2 + <dE/dq, (Phi - Psi)[X, V] q>,

so a gauge and a time derivative of the same name (a consistent pair) dissipate.
Zero operators are ``None``: the material gauge injects no term at all.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional


from .registry import Registry
from .transport import (consistent, convective_term, identity, injected_gauge_term,  # noqa: F401
                        minus_transpose, skew, zero)


@dataclass(frozen=True)
class VectorTransport:
    """One row of the tables: a linear map G -> Psi (or Phi), None for the zero map.

    The operators are plain matrix algebra, so they act on UFL tensors and on numpy arrays
    alike (the well-posedness check evaluates them pointwise with numpy)."""

    name: str
    symbol: str
    label: str
    operator: Callable[[object], Optional[object]]

    def apply(self, G, q):
        """Psi[G] q as a UFL vector, or None if Psi = 0."""
        M = self.operator(G)
        return None if M is None else M * q


_ROWS = [
    ("material", "eth_S", "material", zero),
    ("upper", "eth^#", "upper-convected", identity),
    ("lower", "eth^b", "lower-convected", minus_transpose),
    ("jaumann", "eth_J", "Jaumann", skew),
]

#: Gauges of surface independence (Psi in eq:L2Grad_weak).
GAUGES = Registry("vector gauge")
#: Time derivatives D_t q = qdot - Phi q (eq:time_derivatives_vector).
TIME_DERIVATIVES = Registry("vector time derivative")
for _name, _sym, _label, _op in _ROWS:
    GAUGES.register(VectorTransport(_name, _sym, f"{_label} gauge", _op))
    TIME_DERIVATIVES.register(VectorTransport(_name, f"D_{_sym}", f"{_label} time derivative", _op))


def rate_mismatch_operator(gauge: VectorTransport, time_derivative: VectorTransport, geo, V):
    r"""(Phi - Psi)[X, V] (tab:gauge_vs_time_derivative), or None if identically zero.

    Zero for every consistent pair, by construction and not by cancellation in UFL.
    """
    if consistent(gauge, time_derivative):
        return None
    G = geo.G(V)
    Phi, Psi = time_derivative.operator(G), gauge.operator(G)
    if Phi is None:
        return -Psi
    if Psi is None:
        return Phi
    return Phi - Psi


def rate_mismatch(gauge: VectorTransport, time_derivative: VectorTransport, geo, q, V):
    r"""(Phi - Psi)[X, V] q (eq:dissipation), None for consistent pairs."""
    M = rate_mismatch_operator(gauge, time_derivative, geo, V)
    return None if M is None else M * q


#: The convected gauges as transports with fixed proxy components (for the gauge identity,
#: eq:deformation_transport_vector; run.verify.gauge_identity): for a deformation gradient X
#: (and its inverse Xi), (the components of q, q from given components). Jaumann is the
#: average of the upper and lower transports (eth_J = (eth^# + eth^b)/2).
PROXIES = {
    "upper": (lambda X, Xi, q: Xi * q, lambda X, Xi, c: X * c),        # q^i fixed
    "lower": (lambda X, Xi, q: X.T * q, lambda X, Xi, c: Xi.T * c),    # q_i fixed
}
JAUMANN_AVERAGE = ("upper", "lower")
