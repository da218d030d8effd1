r"""What the gauge families share: the four linear maps of G[X, W] their tables are made of,
and how a transport enters the forms. A transport object has ``apply(G, q)`` (Psi[G] q for
vectors, Psi_1 q + q Psi_2^T for 2-tensors; None for the zero transport)."""
from __future__ import annotations

import ufl


def zero(G):
    return None


def identity(G):
    return G


def minus_transpose(G):
    return -G.T


def skew(G):
    return 0.5 * (G - G.T)  # the skew part A; written so that numpy matrices work too


def injected_gauge_term(gauge, geo, mu, q, W):
    r"""<mu, Psi[X, W] q> per unit area (mu ~ dE/dq), or None for the material gauge
    (eq:deformation_transport_vector, eq:deformation_transport_tensor)."""
    t = gauge.apply(geo.G(W), q)
    return None if t is None else ufl.inner(mu, t)


def convective_term(time_derivative, geo, q, V):
    r"""Phi[X, V] q (Phi_1 q + q Phi_2^T for 2-tensors), or None for the material time
    derivative."""
    return time_derivative.apply(geo.G(V), q)


def consistent(gauge, time_derivative) -> bool:
    """A consistent pair: the time derivative matches the gauge (Phi = Psi), so that the flow
    dissipates (eq:dissipation); the registries pair them by name."""
    return gauge.name == time_derivative.name
