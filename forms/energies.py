r"""Surface energies as small composable UFL objects.

An energy term knows its density e[X, q] per unit *current* area; the energy is
E = \int_S e d\mu. Terms add up to an ``Energy`` (``FrankOseenElastic(K) + DoubleWell(omega)``),
whose terms are reported separately (one column each in energy.csv).

Fields are given by Cartesian components. Every term reads the field through the current
tangential projection, q~ = P q, so differentiating with respect to the displacement with the
Cartesian components held fixed is exactly the partial variation of
eq:variation_X_partial_raw_vector ("re-projected onto the varied tangent space"). On curved
surfaces P is P_h = I - n^ n^ of a continuous normal field n_h (forms.auxiliary), so that the
covariant derivative P_h grad_S(P_h q) P_h and the shape operator II_h = -P_h grad_S n^ P_h
need first derivatives only.

Paper §sec:example_vector (Frank-Oseen-Helfrich, eq:FOModel):

    E_nabla = K/2 ||nabla q||^2                 (FrankOseenElastic, "frank_oseen")
    E_R     = K/2 ||II q||^2 + omega/4 || |q|^2 - 1 ||^2
                                                (ExtrinsicCurvature, "extrinsic": zero on flat
                                                 surfaces and not built there; DoubleWell)
    E_H     = kappa/2 ||H - H0||^2              (Helfrich, with a mixed mean-curvature vector)
    E_sigma = sigma |S|                         (SurfaceTension)

A term declares what it ``needs`` besides the displacement ("field": a tangential field q;
"normal_field": the continuous normal n_h; "mean_curvature": the mixed mean-curvature vector),
and may give a ``lagrangian`` that differs from its density where an auxiliary unknown is
defined by a constraint whose multiplier was eliminated (Helfrich). Its value at a consistent
state is the density's.
"""
from __future__ import annotations

from typing import Iterable

import ufl


class EnergyTerm:
    """One additive part of an energy: ``density(geo, q)`` is a UFL scalar per unit area."""

    name: str = "term"          # column name in energy.csv: E_<name>
    formula: str = ""
    needs: tuple = ()           # "field", "normal_field", "mean_curvature"
    flat: bool = True           # defined on flat in-plane scenes (no curvature involved)

    def __init__(self, **coefficients):
        self.coefficients = coefficients

    def density(self, geo, q):  # pragma: no cover - interface
        raise NotImplementedError

    def lagrangian(self, geo, q):
        """Per-area integrand whose variations are the term's: the density, unless an
        auxiliary unknown's constraint multiplier has been eliminated into it."""
        return self.density(geo, q)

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
    r"""E_nabla = K/2 \int_S |nabla q|^2 dmu with the covariant derivative
    nabla q = P grad_S(P q) P (P = P_h on curved surfaces).

    (Paper §sec:example_vector; on flat surfaces nabla q = grad_S q.)
    """

    name = "frank_oseen"
    formula = "K/2 |nabla q|^2"
    needs = ("field", "normal_field")

    def __init__(self, K):
        super().__init__(K=K)
        self.K = K

    def density(self, geo, q):
        if geo.codim == 0:
            Dq = geo.grad_S(q)
            return 0.5 * self.K * ufl.inner(Dq, Dq)
        # |P_h grad_S(P_h q)|^2 = tr(A g^{-1} A^T) with A = P_h d_xi(P_h q)
        A = geo.tangential_left(geo.d_xi(geo.tangential(q)))
        return 0.5 * self.K * geo.gradient_inner(A, A)


class ExtrinsicCurvature(EnergyTerm):
    r"""K/2 \int_S |II q|^2 dmu, the extrinsic part of the one-constant Frank-Oseen energy
    (E_R of §sec:example_vector; with E_nabla it is the extrinsic distortion energy
    K/2 ||grad_S q||^2, Morris 2022). For a tangential field n.d_i q = -q.d_i n, so
    II q = n^T grad_S q: the term is K/2 |n_h^T grad_S(P_h q)|^2, with first derivatives of
    the continuous normal field only. On a sphere of radius R: K/(2 R^2) \int |q|^2."""

    flat = False
    name = "extrinsic"
    formula = "K/2 |II q|^2"
    needs = ("field", "normal_field")

    def __init__(self, K):
        super().__init__(K=K)
        self.K = K

    def density(self, geo, q):
        a = ufl.dot(geo.n_field, geo.d_xi(geo.tangential(q)))   # n_h^T d_xi(P_h q)
        return 0.5 * self.K * ufl.dot(ufl.dot(a, geo.g_inv), a)


class DoubleWell(EnergyTerm):
    r"""omega/4 \int_S (|q|^2 - 1)^2 dmu (the potential part of E_R, §sec:example_vector)."""

    name = "double_well"
    formula = "omega/4 (|q|^2 - 1)^2"
    needs = ("field", "normal_field")

    def __init__(self, omega):
        super().__init__(omega=omega)
        self.omega = omega

    def density(self, geo, q):
        qt = geo.tangential(q)
        s = ufl.inner(qt, qt) - 1.0
        return 0.25 * self.omega * s * s


class SurfaceTension(EnergyTerm):
    r"""E_sigma = sigma \int_S 1 dmu; its L2 gradient flow is mean curvature flow,
    V = -lambda sigma H n (a sphere: R^2 = R0^2 - 4 lambda sigma t)."""

    flat = False
    name = "surface_tension"
    formula = "sigma |S|"

    def __init__(self, sigma):
        super().__init__(sigma=sigma)
        self.sigma = sigma

    def density(self, geo, q):
        return self.sigma + 0.0 * geo.sqrt_det_g   # (a UFL expression on the mesh)


class Helfrich(EnergyTerm):
    r"""E_H = kappa/2 \int_S (H - H0)^2 dmu (Helfrich 1973; §sec:example_vector with H0 = 0).

    H comes from the mixed mean-curvature vector H_v = Delta_S X, an auxiliary unknown with
    <H_v, xi> + <grad_S X, grad_S xi> = 0 for all xi (forms.auxiliary), H = |H_v| = -H_v.n:
    the energy is kappa/2 ||H_v||^2 - kappa H0 \int H + kappa H0^2/2 |S| with \int H =
    \int div_S n^ over the continuous normal field. The constraint's multiplier is
    -kappa H_v (the same space), which eliminates it (design.md §5): the variations are those
    of the Lagrangian -kappa/2 |H_v|^2 - kappa grad_S X : grad_S H_v + (H0 terms), whose
    derivative in H_v is -kappa times the constraint."""

    flat = False
    name = "helfrich"
    formula = "kappa/2 (H - H0)^2"
    needs = ("mean_curvature",)

    def __init__(self, kappa, H0=0.0):
        super().__init__(kappa=kappa, H0=H0)
        self.kappa, self.H0 = kappa, H0
        self.spontaneous = _value(H0) != 0.0
        if self.spontaneous:
            self.needs = ("mean_curvature", "normal_field")

    def _H0_terms(self, geo):
        if not self.spontaneous:
            return 0.0
        # div_S n_h = tr(g^{-1} X_xi^T d_xi n_h)
        divn = ufl.tr(geo.g_inv * geo.X_xi.T * geo.d_xi(geo.n_field))
        return -self.kappa * self.H0 * divn + 0.5 * self.kappa * self.H0 * self.H0

    def density(self, geo, q):
        Hv = geo.aux["H"]
        return 0.5 * self.kappa * ufl.inner(Hv, Hv) + self._H0_terms(geo)

    def lagrangian(self, geo, q):
        Hv = geo.aux["H"]
        # grad_S X : grad_S H_v = tr(g^{-1} X_xi^T d_xi H_v)
        return (-0.5 * self.kappa * ufl.inner(Hv, Hv)
                - self.kappa * ufl.tr(geo.g_inv * geo.X_xi.T * geo.d_xi(Hv))
                + self._H0_terms(geo))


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

    def lagrangian_form(self, geo, q):
        return sum(t.lagrangian(geo, q) for t in self.terms) * geo.dA

    @property
    def needs(self) -> set:
        return {n for t in self.terms for n in t.needs}

    @property
    def eliminates(self) -> bool:
        """Some term's Lagrangian differs from its density (an eliminated multiplier)."""
        return any(type(t).lagrangian is not EnergyTerm.lagrangian for t in self.terms)

    def term_forms(self, geo, q) -> dict:
        return {t.name: t.form(geo, q) for t in self.terms}

    def describe(self) -> list[str]:
        return [t.describe() for t in self.terms]


# Registry of terms a scene can ask for: scene key -> (term class, coefficient key).
TERMS = {
    "frank_oseen": (FrankOseenElastic, "K"),
    "extrinsic": (ExtrinsicCurvature, "K"),
    "double_well": (DoubleWell, "omega"),
    "helfrich": (Helfrich, "kappa"),
    "surface_tension": (SurfaceTension, "sigma"),
}
