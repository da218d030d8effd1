"""[terms.NAME] tables: registered energy terms (forms.energies.TERMS, built-in or from an
extension script) and their coefficients, checked like [energy] keys.

* every coefficient the term's constructor needs (no default value) is given;
* a coefficient named like an [energy] key (K, omega, L, a, c, kappa, H0, sigma) means what
  that key means and is checked by that key's own schema entry (run.scene.schema: a negative
  bending rigidity is refused in [terms.helfrich] with the words energy.kappa uses); others
  by the term's ``bounds``, else as any finite number; unknown ones with a suggestion;
* no term twice: not one the scene's [energy] already adds (the field kind's own terms,
  Helfrich for kappa > 0, surface tension for sigma > 0), nor a part such a term reports
  (SurfaceElastic reports elastic and extrinsic);
* the field kind, the surface and the motion the term applies to.

``term_coefficients`` is also what run.api.make_term checks an extension's numbers with.
"""
from __future__ import annotations

import math

from forms.energies import TERMS
from forms.fields import KINDS
from run.process.errors import InputError
from run.scene.schema import NUM, SCHEMA, Key
from run.scene.tomltext import abbreviate, show, suggest


def check_key(label, key, v):
    from run.scene.checks import check_key as c
    return c(label, key, v)


def terms_table(table: dict) -> dict:
    """[terms.NAME] tables: energy terms registered in forms.energies.TERMS (built-in or by
    an extension script) with their coefficients, e.g. [terms.NAME] coefficient = 0.2, each
    checked by term_coefficients."""
    out = {}
    for name, coeffs in table.items():
        if name not in TERMS:
            raise InputError(f"[terms.{abbreviate(str(name), 40)}]: no energy term of that name "
                             f"is registered{suggest(name, TERMS)} (known: "
                             f"{', '.join(TERMS)}; an extension script registers its own)")
        cls = TERMS[name]
        if not isinstance(coeffs, dict):
            raise InputError(f"terms.{name} = {show(coeffs)} must be a table of the term's "
                             f"coefficients ({', '.join(cls.coefficients)})")
        out[name] = term_coefficients(name, coeffs)
    return out


def coefficient_key(cls, k: str) -> Key:
    """The schema Key a coefficient of a term class is checked with: its own ``bounds``, else
    the [energy] key of the same name (the same meaning, the same bounds: a negative bending
    rigidity is refused in [terms.helfrich] exactly as in [energy]), else any finite number."""
    if k in cls.bounds:
        lo, hi = cls.bounds[k]
        return Key(NUM, None, f"a coefficient of {cls.name}",
                   lambda v: None if lo <= v <= hi else f"must be in [{lo:g}, {hi:g}]")
    if k in SCHEMA["energy"]:
        key = SCHEMA["energy"][k]
        return Key(NUM, key.default, f"as energy.{k}: {key.help}", key.check)
    return Key(NUM, None, f"a coefficient of {cls.name}",
               lambda v: None if math.isfinite(v) else "must be a finite number")


def term_coefficients(name: str, coeffs: dict) -> dict:
    """The checked coefficients of the registered term ``name`` (floats): no unknown one, every
    required one (the constructor's parameters without a default) present, each within the
    bounds of coefficient_key."""
    cls = TERMS[name]
    for k in coeffs:
        if k not in cls.coefficients:
            raise InputError(f"unknown coefficient 'terms.{name}.{abbreviate(str(k), 40)}'"
                             f"{suggest(str(k), cls.coefficients)} (the term {name} has: "
                             f"{', '.join(cls.coefficients)})")
    optional = cls.coefficient_defaults()
    missing = [k for k in cls.coefficients if k not in coeffs and k not in optional]
    if missing:
        raise InputError(f"[terms.{name}] needs the coefficient{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing)} ({cls.formula or name}; set e.g. "
                         f"--set terms.{name}.{missing[0]}=VALUE)")
    return {k: float(check_key(f"terms.{name}.{k}", coefficient_key(cls, k), v))
            for k, v in coeffs.items()}


def terms_checks(s: dict, flat: bool):
    """Each [terms.NAME] against the field kind, the surface, the motion and the terms the
    scene's [energy] already adds (a term given twice)."""
    kind = s["field"]["kind"]
    own = _own_columns(s, flat)
    for name in s.get("terms", {}):
        cls = TERMS[name]
        if cls.kinds and kind not in cls.kinds:
            raise InputError(f"[terms.{name}] applies to field.kind = "
                             f"{' or '.join(repr(k) for k in cls.kinds)}, not to "
                             f"field.kind = {show(kind)}")
        if flat and not cls.flat:
            raise InputError(f"[terms.{name}] needs a curved surface (it involves the "
                             "curvature); the flat rectangle has none")
        if not cls.kinds and s["flow"]["motion"] == "none":
            raise InputError(f"[terms.{name}] is an energy of the surface alone and has no "
                             "effect on a fixed surface (flow.motion = \"none\")")
        twice = [c for c in cls.columns() if c in own]
        if twice:
            src, keys = own[twice[0]]
            keys = [k for k in keys if k in SCHEMA["energy"]]
            instead = (f"set {', '.join('energy.' + k for k in keys)} instead" if keys
                       else "remove [terms." + name + "]")
            raise InputError(f"[terms.{name}] is given twice: the scene's energy already has "
                             f"the term {twice[0]!r} ({src}); {instead}")


def _own_columns(s: dict, flat: bool) -> dict:
    """The energy.csv columns of the terms [energy] adds (the field kind's own terms,
    Helfrich for kappa > 0, surface tension for sigma > 0): column -> (where it comes from,
    the coefficients of its term)."""
    from forms.energies import Helfrich, SurfaceTension
    e, kind = s["energy"], KINDS.get(s["field"]["kind"])
    terms = [] if kind is None else kind.energy_terms(lambda k: float(e[k]), flat)
    src = {t.name: f"field.kind = {show(s['field']['kind'])}" for t in terms}
    if e["kappa"] > 0:
        terms.append(Helfrich(e["kappa"], e["H0"]))
        src["helfrich"] = f"energy.kappa = {e['kappa']:g} > 0"
    if e["sigma"] > 0:
        terms.append(SurfaceTension(e["sigma"]))
        src["surface_tension"] = f"energy.sigma = {e['sigma']:g} > 0"
    return {c: (src[t.name], type(t).coefficients) for t in terms for c in type(t).columns()}
