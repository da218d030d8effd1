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

import inspect
import math
from typing import Iterable

import ufl

from gauges.registry import Registry


class EnergyTerm:
    """One additive part of an energy: ``density(geo, q)`` is a UFL scalar per unit area."""

    name: str = "term"          # column name in energy.csv: E_<name>
    formula: str = ""
    needs: tuple = ()           # "field", "normal_field", "mean_curvature"
    flat: bool = True           # defined on flat in-plane scenes (no curvature involved)
    coefficients: tuple = ()    # constructor keywords (numbers), for TERMS and [terms]
    kinds: tuple = ()           # field kinds the term applies to (() : no field, geometric)
    #: bounds (lo, hi) of coefficients that are not [energy] keys; a coefficient named like
    #: an [energy] key (K, omega, L, a, c, kappa, H0, sigma) has that key's meaning and bounds
    #: (run.scene.schema), one without either need only be finite
    bounds: dict = {}
    #: the energy.csv columns the term reports (itself; a term that reports parts of itself
    #: names them: SurfaceElastic)
    reports: tuple = ()

    @classmethod
    def columns(cls) -> tuple:
        return cls.reports or (cls.name,)

    @classmethod
    def coefficient_defaults(cls) -> dict:
        """The coefficients the constructor does not need, with their defaults (keyword
        parameters with a default value); the others are required in [terms.NAME]."""
        try:
            params = inspect.signature(cls.__init__).parameters
        except (TypeError, ValueError):
            return {}
        return {k: p.default for k, p in params.items()
                if k in cls.coefficients and p.default is not inspect.Parameter.empty}

    def __init__(self, **values):
        #: the coefficients' values by name (numbers or dolfinx Constants)
        self.values = values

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
        coeffs = ", ".join(f"{k}={_value(v):g}" for k, v in self.values.items())
        return f"{self.name}: {self.formula} ({coeffs})"


def _value(c):
    """Numeric value of a float or a dolfinx Constant (for reports only)."""
    v = getattr(c, "value", c)
    try:
        return float(v)
    except TypeError:
        return float(v.ravel()[0])


class Elastic(EnergyTerm):
    r"""L/2 \int_S |nabla q|^2 dmu, the one-constant elastic energy of a field of any kind
    (forms.fields): the covariant derivative nabla q = P grad_S(P q) P of a vector,
    P (x) P grad_S(P q P) of a 2-tensor (P = P_h on curved surfaces), grad_S f of a scalar.
    For Q-tensors this is the intrinsic part of the surface Landau-de Gennes elastic energy
    (Nitschke et al. 2018, F_d with beta = 0: L/2 (|nabla q|^2 + 2 |B q|^2); the rest is
    ``ExtrinsicCurvature``)."""

    name = "elastic"
    formula = "L/2 |nabla q|^2"
    needs = ("field", "normal_field")
    coefficients = ("L",)
    kinds = ("tensor", "qtensor")

    def __init__(self, *value, **named):
        # one coefficient, positional or by its name (L; K for the vector and scalar terms)
        (c,) = self.coefficients
        if len(value) + len(named) != 1 or (named and c not in named):
            raise TypeError(f"{type(self).__name__} takes one coefficient, {c}")
        L = value[0] if value else named[c]
        super().__init__(**{c: L})
        self.K = L

    def density(self, geo, q):
        return 0.5 * self.K * geo.field_kind.gradient_norm2(geo, q)


class FrankOseenElastic(Elastic):
    r"""E_nabla = K/2 \int_S |nabla q|^2 dmu with the covariant derivative
    nabla q = P grad_S(P q) P (P = P_h on curved surfaces).

    (Paper §sec:example_vector; on flat surfaces nabla q = grad_S q.)
    """

    name = "frank_oseen"
    formula = "K/2 |nabla q|^2"
    coefficients = ("K",)
    kinds = ("vector",)


class Gradient(Elastic):
    r"""K/2 \int_S |grad_S f|^2 dmu, the gradient part of a Ginzburg-Landau energy of a
    scalar field f (with ``DoubleWell``: K/2 |grad f|^2 + omega/4 (f^2 - 1)^2)."""

    name = "gradient"
    formula = "K/2 |grad_S f|^2"
    coefficients = ("K",)
    kinds = ("scalar",)
    needs = ("field",)


class SurfaceElastic(Elastic):
    r"""L/2 \int_S |grad_S q|^2 dmu for a 2-tensor on a curved surface: the one-constant
    energy with the surface derivative of the Cartesian components of P_h q P_h, i.e.
    ``Elastic`` + ``ExtrinsicCurvature`` (L/2 |nabla q|^2 + L/2 (|II q|^2 + |q II|^2); for
    Q-tensors the thin-film F_d of Nitschke et al. 2018 with beta = 0) written as one
    expression, whose variations compile into kernels several times smaller than those of
    the two parts. energy.csv still reports the two parts (``report_forms``)."""

    name = "elastic"
    formula = "L/2 |grad_S q|^2 = L/2 |nabla q|^2 + L/2 (|II q|^2 + |q II|^2)"
    flat = False
    reports = ("elastic", "extrinsic")

    def density(self, geo, q):
        return 0.5 * self.K * geo.field_kind.surface_gradient_norm2(geo, q)

    def report_forms(self, geo, q) -> dict:
        """E_extrinsic and E_elastic = E - E_extrinsic, so that the reported parts add up to
        the energy the flow dissipates (|grad_S q|^2 - |nabla q|^2 - |II q|^2 - |q II|^2 is
        O(h^2), not zero: n_h is a unit vector only up to O(h^2))."""
        ext = ExtrinsicCurvature(self.K, order=2).density(geo, q)
        return {"elastic": (self.density(geo, q) - ext) * geo.dA, "extrinsic": ext * geo.dA}


class ExtrinsicCurvature(EnergyTerm):
    r"""K/2 \int_S (|grad_S q|^2 - |nabla q|^2) dmu: the normal parts of the surface
    derivative of the Cartesian components, i.e. the curvature terms of the extrinsic
    one-constant energy K/2 ||grad_S q||^2.

    vector (E_R of §sec:example_vector, Morris 2022): K/2 |II q|^2, since n.d_i q = -q.d_i n;
    on a sphere of radius R: K/(2 R^2) \int |q|^2.
    2-tensor: K/2 (|II q|^2 + |q II|^2) (the slots n^T d q and d q n; n^T d q n = 0), which
    for a symmetric q is K |B q|^2, the term 2 |B q|^2 of the thin-film Landau-de Gennes
    energy (Nitschke et al. 2018, beta = 0); on a sphere of radius R: K/R^2 \int |q|^2.
    Written with n_h^T d_xi(P_h q ...) (first derivatives of the continuous normal only)."""

    flat = False
    name = "extrinsic"
    formula = "K/2 |II q|^2"
    needs = ("field", "normal_field")
    coefficients = ("K",)
    kinds = ("vector", "tensor", "qtensor")

    def __init__(self, K, order: int = 1):
        super().__init__(K=K)
        self.K = K
        if order == 2:
            self.formula = "L/2 (|II q|^2 + |q II|^2)"

    def density(self, geo, q):
        return 0.5 * self.K * geo.field_kind.extrinsic_norm2(geo, q)


class DoubleWell(EnergyTerm):
    r"""omega/4 \int_S (|q|^2 - 1)^2 dmu (the potential part of E_R, §sec:example_vector; the
    double well of a Ginzburg-Landau energy for a scalar field)."""

    name = "double_well"
    formula = "omega/4 (|q|^2 - 1)^2"
    needs = ("field", "normal_field")
    coefficients = ("omega",)
    kinds = ("vector", "scalar")

    def __init__(self, omega, tangential: bool = True):
        super().__init__(omega=omega)
        self.omega = omega
        if not tangential:     # a scalar field: no tangent space, no normal field needed
            self.needs = ("field",)

    def density(self, geo, q):
        s = geo.field_kind.norm2(geo, q) - 1.0
        return 0.25 * self.omega * s * s


class Landau(EnergyTerm):
    r"""\int_S a/2 tr q^2 + c/4 (tr q^2)^2 dmu: the Landau (thermotropic) bulk terms of a
    surface Q-tensor (Nitschke et al. 2018, F_t with beta = 0: a tr q^2 + c tr q^4, and
    tr q^4 = (tr q^2)^2/2 for a trace-free 2x2 q: the same terms with a -> a/2, c -> c/4).
    tr q^2 = |q|^2 for symmetric q; for a general 2-tensor |q|^2 (the Frobenius norm) is
    used. With q = S (d (x) d - P/2), |q|^2 = S^2/2: for a < 0 the minimum is at
    S^2 = -2 a/c; for a > 0 the isotropic state q = 0 is the only minimum (melting)."""

    name = "landau"
    formula = "a/2 tr q^2 + c/4 (tr q^2)^2"
    needs = ("field", "normal_field")
    coefficients = ("a", "c")
    kinds = ("tensor", "qtensor")

    def __init__(self, a, c):
        super().__init__(a=a, c=c)
        self.a, self.c = a, c

    def density(self, geo, q):
        t = geo.field_kind.norm2(geo, q)
        return 0.5 * self.a * t + 0.25 * self.c * t * t


class SurfaceTension(EnergyTerm):
    r"""E_sigma = sigma \int_S 1 dmu; its L2 gradient flow is mean curvature flow,
    V = -lambda sigma H n (a sphere: R^2 = R0^2 - 4 lambda sigma t)."""

    flat = False
    name = "surface_tension"
    formula = "sigma |S|"
    coefficients = ("sigma",)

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
    coefficients = ("kappa", "H0")

    def __init__(self, kappa, H0=0.0):
        """(H0 = 0: no spontaneous curvature, nothing of it is built)"""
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
        Hv = geo.mean_curvature
        return 0.5 * self.kappa * ufl.inner(Hv, Hv) + self._H0_terms(geo)

    def lagrangian(self, geo, q):
        Hv = geo.mean_curvature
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
        """The forms energy.csv reports, one per term (or per part, for terms that report
        parts of themselves: SurfaceElastic)."""
        out = {}
        for t in self.terms:
            parts = getattr(t, "report_forms", None)
            out.update(parts(geo, q) if parts else {t.name: t.form(geo, q)})
        return out

    def describe(self) -> list[str]:
        return [t.describe() for t in self.terms]


class TermDefinitionError(ValueError):
    """An energy term class that cannot be registered (what is wrong with its definition)."""


def check_definition(cls) -> None:
    """What TERMS needs of a term class, or a TermDefinitionError saying what is missing:
    an EnergyTerm subclass with a ``name`` (a new identifier), ``coefficients`` (a tuple of
    identifiers, its constructor's keywords), ``kinds`` (field kinds of forms.fields),
    ``bounds`` for coefficients only, as (lo, hi) with lo < hi, and a ``density``."""
    from forms.fields import KINDS
    what = f"energy term {getattr(cls, '__name__', cls)!r}"
    if not (isinstance(cls, type) and issubclass(cls, EnergyTerm)):
        raise TermDefinitionError(f"{what} is not a subclass of EnergyTerm")
    name = cls.name
    if not isinstance(name, str) or not name.isidentifier() or name == EnergyTerm.name:
        raise TermDefinitionError(f"{what} needs a name (an identifier: the [terms.NAME] "
                                  "table and the E_<name> column of energy.csv)")
    if name in TERMS:
        raise TermDefinitionError(f"{what}: an energy term named {name!r} is already "
                                  f"registered ({TERMS[name].__name__}); choose another name")
    c = cls.coefficients
    if not isinstance(c, tuple) or not all(isinstance(k, str) and k.isidentifier() for k in c) \
            or len(set(c)) != len(c):
        raise TermDefinitionError(f"{what}: coefficients must be a tuple of distinct names "
                                  f"(its constructor's keyword arguments), not {c!r}")
    try:
        params = inspect.signature(cls.__init__).parameters
    except (TypeError, ValueError):
        params = {}
    open_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    missing = [k for k in c if k not in params and not open_kw]
    if missing:
        raise TermDefinitionError(f"{what}: its constructor takes no keyword {missing[0]!r} "
                                  f"(coefficients: {', '.join(c)})")
    if not isinstance(cls.kinds, tuple) or any(k not in KINDS for k in cls.kinds):
        raise TermDefinitionError(f"{what}: kinds must be a tuple of field kinds "
                                  f"({', '.join(KINDS)}; () for a geometric term), not "
                                  f"{cls.kinds!r}")
    b = cls.bounds
    if not isinstance(b, dict):
        raise TermDefinitionError(f"{what}: bounds must be a dict {{coefficient: (lo, hi)}}")
    for k, v in b.items():
        if k not in c:
            raise TermDefinitionError(f"{what}: bounds name {k!r}, which is not one of its "
                                      f"coefficients ({', '.join(c)})")
        ok = isinstance(v, tuple) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v) and v[0] < v[1]
        if not ok:
            raise TermDefinitionError(f"{what}: bounds[{k!r}] must be (lo, hi) with finite "
                                      f"lo < hi, not {v!r}")
    if cls.density is EnergyTerm.density:
        raise TermDefinitionError(f"{what} has no density(geo, q)")


def register_term(cls):
    """Add an energy term class to TERMS (usable as a decorator) after check_definition. The
    class needs ``name``, ``coefficients`` (the constructor's keyword arguments, all numbers;
    those with a default value may be left out of [terms.NAME]), ``kinds`` (the field kinds
    it applies to; () for purely geometric terms) and, for coefficients that are not [energy]
    keys, ``bounds``."""
    check_definition(cls)
    return TERMS.register(cls)


def make_term(name: str, const=float, **values):
    """TERMS[name](**values) with every coefficient passed through ``const``."""
    cls = TERMS[name]
    return cls(**{k: const(v) for k, v in values.items()})


#: Energy terms by name (the [terms] table of a scene, extension scripts, the Taylor tests).
TERMS = Registry("energy term")
for _cls in (FrankOseenElastic, Elastic, Gradient, Landau, ExtrinsicCurvature, DoubleWell,
             Helfrich, SurfaceTension):
    TERMS.register(_cls)
