r"""The forms of the verification helpers (run.verify, the public checks of run.api): an
energy's derivative in one block of a state, and the two sides of the gauge identity.

The gauge identity (eq:deformation_transport_vector, eq:deformation_transport_tensor):
transporting q with fixed proxy components of a gauge (gauges.FAMILIES[order].PROXIES)
changes E at the rate dE/dX|_partial[W] + <dE/dq, Psi[W] q> of the registry's Psi. On a
planar mesh (codimension 0, where every proxy is invertible) the tangent basis is
d_i X = F e_i with the deformation gradient F = I + grad u: a reference frame change that
leaves every proxy identity unchanged and keeps mesh-Jacobian derivatives out of the forms.
"""
from __future__ import annotations

import ufl

from .geometry import SurfaceGeometry


def state_geometry(surface, f: dict, kind, quadrature_degree: int = 4) -> SurfaceGeometry:
    """The geometry of a generic state {u, q, nh, H} (Functions; nh, H on curved surfaces)."""
    return SurfaceGeometry(surface.mesh, surface.chart, f["u"], quadrature_degree,
                           normal_field=f.get("nh"), field_kind=kind,
                           mean_curvature=f.get("H"))


def derivative_forms(term, geo, q, f, d) -> tuple:
    """(E, dE/df[d]) of an energy term (or Energy) at the state: the scalar form and its
    derivative in the block Function f along the Function d."""
    E = term.form(geo, q)
    return E, ufl.derivative(E, f, d)


def gauge_identity_forms(energy, kind, gauge: str, mesh, chart, u, q_block, W, eps,
                         quadrature_degree: int) -> tuple:
    r"""(lhs, rhs) as scalar forms: lhs = d/de E[X + eW, q[X + eW]] with q carried with the
    gauge's fixed proxy components (material: fixed Cartesian components; Jaumann: the
    average of the family's JAUMANN_AVERAGE pair), rhs = dE/dX|_partial[W] + dE/dq[Psi[W] q]
    with the registry's Psi. ``eps`` is a zero Constant (the parameter of the deformation
    X + eps W), ``u``, ``q_block``, ``W`` Functions on a planar mesh."""
    eps = ufl.variable(eps)
    m = chart.m
    fam = kind.family
    q0 = kind.value(q_block, m)

    def geo_at(disp):
        return SurfaceGeometry(mesh, chart, disp, quadrature_degree, field_kind=kind)

    def frame(disp):
        X = ufl.Identity(m) + ufl.grad(disp)     # planar mesh: grad u is (m, m)
        return X, ufl.inv(X)

    def transported(name):
        if name == "material":
            return q0
        if name == "jaumann":
            a, b = fam.JAUMANN_AVERAGE
            return 0.5 * (transported(a) + transported(b))
        to_proxy, from_proxy = fam.PROXIES[name]
        return from_proxy(*frame(u + eps * W), to_proxy(*frame(u), q0))

    geo0, geo_e = geo_at(u), geo_at(u + eps * W)
    lhs = ufl.diff(energy.density(geo_e, transported(gauge)) * geo_e.area_density, eps)
    rhs = ufl.diff(energy.density(geo_e, q0) * geo_e.area_density, eps)
    Psi_q = fam.GAUGES[gauge].apply(geo0.G(W), q0)
    if Psi_q is not None:
        rhs = rhs + ufl.diff(energy.density(geo0, q0 + eps * Psi_q) * geo0.area_density, eps)
    return lhs * geo0.dx, rhs * geo0.dx
