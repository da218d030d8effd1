r"""The gauge of surface independence of scalar fields (§scalar_fields, def:goi_scalar).

A scalar field has one gauge, eth f = 0 (its values at a material point do not change when
the surface is deformed: <dE/dX, W> = <dE/dX|_partial, W>, nothing is injected), and one
observer-invariant rate, the material time derivative fdot (for the material observer of
gaugeflow's total-Lagrangian description, d/dt f at a fixed reference point). The flow
dX/dt = -lambda dE/dX, fdot = -lambda dE/df dissipates,
dE/dt = -lambda (||dE/dX||^2 + ||dE/df||^2) (the energy law after def:goi_scalar).
"""
from __future__ import annotations

from dataclasses import dataclass

from .registry import Registry


@dataclass(frozen=True)
class ScalarTransport:
    name: str
    symbol: str
    label: str

    def operator(self, G):
        return None

    def apply(self, G, q):
        return None


GAUGES = Registry("scalar gauge")
TIME_DERIVATIVES = Registry("scalar time derivative")
GAUGES.register(ScalarTransport("material", "eth", "scalar gauge of surface independence"))
TIME_DERIVATIVES.register(ScalarTransport("material", "fdot", "material time derivative"))


def injected_gauge_term(gauge, geo, mu, q, W):
    return None


def convective_term(time_derivative, geo, q, V):
    return None


def rate_mismatch(gauge, time_derivative, geo, q, V):
    return None


#: a scalar has no convected gauges (run.verify.gauge_identity)
PROXIES: dict = {}
JAUMANN_AVERAGE = None
