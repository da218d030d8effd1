r"""Surface energies as small composable UFL objects.

An energy term knows its density e[X, q] per unit *current* area; the energy is
E = \int_S e d\mu. Terms add up to an ``Energy`` (``FrankOseenElastic(K) + DoubleWell(omega)``),
whose terms are reported separately (one column each in energy.csv).

Fields are given by Cartesian components. Every term reads the field through the current
tangential projection, q~ = P q, so differentiating with respect to the displacement with the
Cartesian components held fixed is exactly the partial variation of
eq:variation_X_partial_raw_vector ("re-projected onto the varied tangent space").

Paper §sec:example_vector (Frank-Oseen-Helfrich):

    E_nabla = K/2 ||nabla q||^2                 (FrankOseenElastic)
    E_R     = K/2 ||II q||^2 + omega/4 || |q|^2 - 1 ||^2
                                                (the omega part: DoubleWell; the K ||II q||^2 part
                                                 vanishes on flat surfaces and is not built there)
"""
from __future__ import annotations

from typing import Iterable

import ufl


class EnergyTerm:
    """One additive part of an energy: ``density(geo, q)`` is a UFL scalar per unit area."""

    name: str = "term"          # column name in energy.csv: E_<name>
    formula: str = ""

    def __init__(self, **coefficients):
        self.coefficients = coefficients

    def density(self, geo, q):  # pragma: no cover - interface
        raise NotImplementedError

    def form(self, geo, q):
        return self.density(geo, q) * geo.dA

    def __add__(self, other):
        return Energy([self]) + other

    def describe(self) -> str:
        coeffs = ", ".join(f"{k}={_value(v):g}" for k, v in self.coefficients.items())
        return f"{self.name}: {self.formula} ({coeffs})"


def _value(c):
    """Numeric value of a float or a dolfinx Constant (for reports only)."""
    v = getattr(c, "value", c)
    try:
        return float(v)
    except TypeError:
        return float(v.ravel()[0])


class FrankOseenElastic(EnergyTerm):
    r"""E_nabla = K/2 \int_S |nabla q|^2 dmu with the covariant derivative nabla q = P grad_S(P q).

    (Paper §sec:example_vector; on flat surfaces nabla q = grad_S q.)
    """

    name = "frank_oseen"
    formula = "K/2 |nabla q|^2"

    def __init__(self, K):
        super().__init__(K=K)
        self.K = K

    def density(self, geo, q):
        Dq = geo.tangential_left(geo.grad_S(geo.tangential(q)))
        return 0.5 * self.K * ufl.inner(Dq, Dq)


class DoubleWell(EnergyTerm):
    r"""omega/4 \int_S (|q|^2 - 1)^2 dmu (the potential part of E_R, §sec:example_vector)."""

    name = "double_well"
    formula = "omega/4 (|q|^2 - 1)^2"

    def __init__(self, omega):
        super().__init__(omega=omega)
        self.omega = omega

    def density(self, geo, q):
        qt = geo.tangential(q)
        s = ufl.inner(qt, qt) - 1.0
        return 0.25 * self.omega * s * s


class Energy:
    """A sum of energy terms; E[X, q] = sum_k E_k[X, q]."""

    def __init__(self, terms: Iterable[EnergyTerm]):
        self.terms = list(terms)
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"energy terms must have distinct names, got {names}")

    def __add__(self, other):
        if isinstance(other, Energy):
            return Energy(self.terms + other.terms)
        if isinstance(other, EnergyTerm):
            return Energy(self.terms + [other])
        return NotImplemented

    __radd__ = __add__

    def __iter__(self):
        return iter(self.terms)

    def __len__(self):
        return len(self.terms)

    def density(self, geo, q):
        return sum(t.density(geo, q) for t in self.terms)

    def form(self, geo, q):
        return self.density(geo, q) * geo.dA

    def term_forms(self, geo, q) -> dict:
        return {t.name: t.form(geo, q) for t in self.terms}

    def describe(self) -> list[str]:
        return [t.describe() for t in self.terms]


# Registry of terms a scene can ask for: scene key -> (term class, coefficient key).
TERMS = {
    "frank_oseen": (FrankOseenElastic, "K"),
    "double_well": (DoubleWell, "omega"),
}
