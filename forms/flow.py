r"""The L2-gradient flow of a surface energy with a tangential vector field, as one DAE.

State y = (u, q, mu): displacement (X = Y + u), Cartesian field components, and the molecular
field mu ~ dE/dq carried as an unknown (so the injected gauge term needs first derivatives
only). With ydot = d/dt y at a fixed reference point (so P d/dt q is the material derivative
qdot), the flow eq:L2flow, V = -lambda dE/dX, D_t q = -lambda dE/dq, with the total variation
eq:L2Grad_weak reads, for all test functions (W, r, s),

    F_u = <V, W> + lambda ( dE/dX|_partial[W] + <mu, Psi[X, W] q> )
    F_q = <P qdot - Phi[X, V] q + lambda mu, r>
    F_mu = <mu, s> - dE/dq[s]

with V = udot and all inner products over the current surface S. F(t, y, ydot) = 0 is the
implicit form of PETSc TS. Testing with W = V, r = mu and using F_mu gives the semi-discrete
energy law (eq:dissipation)

    dE/dt = -|V|^2/lambda - lambda |mu|^2 + <mu, (Phi - Psi)[X, V] q>.

Terms whose operator is zero (material gauge, material time derivative) are not built.
"""
from __future__ import annotations

from dataclasses import dataclass

import ufl

from gauges import vector as vgauges
from .geometry import SurfaceGeometry
from .variations import Blocks, partial


@dataclass
class FlowForms:
    """UFL pieces of the flow; all integrals are over the current surface."""

    geo: SurfaceGeometry
    blocks: Blocks
    F: ufl.Form                     # residual F(y, ydot; v)
    energy: ufl.Form                # E[X, q]
    energy_terms: dict              # name -> form
    active: list                    # human-readable list of the terms in F


def split_state(y, blocks: Blocks):
    b = blocks.split(y)
    return b["u"], b["q"], b["mu"]


def flow_forms(mesh, chart, energy, gauge, time_derivative, y, ydot, v, mobility,
               quadrature_degree: int) -> FlowForms:
    """Residual of the gradient flow for a vector field (see module docstring)."""
    m = chart.m
    blocks = Blocks([("u", m), ("q", m), ("mu", m)])
    u, q, mu = split_state(y, blocks)
    udot, qdot, _ = split_state(ydot, blocks)
    W, r, s = split_state(v, blocks)
    geo = SurfaceGeometry(mesh, chart, u, quadrature_degree)
    dA = geo.dA
    lam = mobility

    E = energy.form(geo, q)
    active = [f"energy {d}" for d in energy.describe()]

    # lambda dE/dX|_partial[W] - dE/dq[s], both from ufl.derivative.
    F = lam * partial(E, y, blocks, u=W) - partial(E, y, blocks, q=s)
    F += ufl.inner(udot, W) * dA
    active.append("<V, W> (L2 metric on S for the surface velocity)")

    inj = vgauges.injected_gauge_term(gauge, geo, mu, q, W)
    if inj is not None:
        F += lam * inj * dA
        active.append(f"gauge term lambda <mu, Psi[W] q>, Psi of the {gauge.label}")

    Dq = geo.tangential(qdot)
    conv = vgauges.convective_term(time_derivative, geo, q, udot)
    if conv is not None:
        Dq = Dq - conv
        active.append(f"-Phi[V] q of the {time_derivative.label}")
    F += ufl.inner(Dq + lam * mu, r) * dA
    F += ufl.inner(mu, s) * dA
    active.append("<D_t q + lambda mu, r>, <mu, s> - dE/dq[s] (mixed molecular field)")
    return FlowForms(geo=geo, blocks=blocks, F=F, energy=E,
                     energy_terms=energy.term_forms(geo, q), active=active)


def velocity_functional(flow: FlowForms, energy, gauge, y, W, mobility):
    r"""-lambda ( dE/dX|_partial[W] + <mu, Psi[W] q> ): the right-hand side of <V, W> for the
    semi-discrete velocity V = -lambda grad_L2 E at the state y (W a test function of the
    displacement space)."""
    geo = flow.geo
    u, q, mu = split_state(y, flow.blocks)
    L = -mobility * partial(flow.energy, y, flow.blocks, u=W)
    inj = vgauges.injected_gauge_term(gauge, geo, mu, q, W)
    if inj is not None:
        L += -mobility * inj * geo.dA
    return L


def energy_rate_terms(flow: FlowForms, gauge, time_derivative, y, V, mobility):
    r"""Forms of the energy law at a state y with surface velocity V (a Function):

    ``V2``  = ||V||^2, ``mu2`` = ||mu||^2,
    ``extra`` = <mu, (Phi - Psi)[X, V] q>  (None for consistent pairs),
    so that dissipation = V2/lambda + lambda mu2 and the predicted rate is
    -dissipation + extra (eq:dissipation).
    """
    geo = flow.geo
    u, q, mu = split_state(y, flow.blocks)
    out = {"V2": ufl.inner(V, V) * geo.dA, "mu2": ufl.inner(mu, mu) * geo.dA, "extra": None}
    M = vgauges.rate_mismatch_operator(gauge, time_derivative, geo, V)
    if M is not None:
        out["extra"] = ufl.inner(mu, M * q) * geo.dA
    return out
