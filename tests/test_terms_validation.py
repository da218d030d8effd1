"""[terms] tables and extension terms are checked like [energy] keys (issue 21 item 4):
required coefficients, the bounds of the [energy] key of the same name (one schema, not a
copy), the term's own bounds, unknown coefficients with a suggestion, wrong types, a term
given twice; register_term checks a definition, api.make_term its numbers."""
from __future__ import annotations


import pytest

from conftest import ROOT, ldg_extension
from forms.energies import (TERMS, EnergyTerm, Helfrich, TermDefinitionError,
                            check_definition)
from run import api
from run import scene as scene_mod
from run.process.errors import InputError
from run.scene.schema import SCHEMA

LDG = ROOT / "run/scenes/sphere_ldg_helfrich.toml"
FO = ROOT / "run/scenes/sphere_fo_helfrich.toml"
Q_FIXED = ROOT / "run/scenes/sphere_qtensor_fixed.toml"


extension = ldg_extension


def refused(path, *overrides) -> str:
    with pytest.raises(InputError) as e:
        scene_mod.load(str(path), list(overrides))
    return str(e.value)


def test_a_missing_coefficient_is_named_in_one_line():
    extension()
    msg = refused(LDG, "terms.ldg_coupling={L=0.04}")
    assert "[terms.ldg_coupling] needs the coefficient beta" in msg and "\n" not in msg
    msg = refused(Q_FIXED, "terms.landau={a=-1}", "field.kind=\"tensor\"")
    assert "landau" in msg


def test_a_coefficient_with_a_default_may_be_left_out():
    assert Helfrich.coefficient_defaults() == {"H0": 0.0}
    sc = scene_mod.load(str(FO), ["energy.kappa=0", "terms.helfrich={kappa=0.1}"])
    assert {t.name: t.values for t in sc.terms}["helfrich"] == {"kappa": 0.1}
    assert "helfrich" in sc.active_terms


@pytest.mark.parametrize("key,value,energy,terms", [
    ("kappa", -1.0, ["energy.kappa=-1"], ["energy.kappa=0", "terms.helfrich={kappa=-1}"]),
    ("H0", 1e4, ["energy.H0=1e4"], ["energy.kappa=0", "terms.helfrich={kappa=0.1, H0=1e4}"]),
    ("sigma", -0.5, ["energy.sigma=-0.5"], ["terms.surface_tension={sigma=-0.5}"]),
])
def test_bounds_are_the_energy_keys_and_refused_with_the_same_words(key, value, energy, terms):
    """A negative bending rigidity in [terms.helfrich] is refused exactly as energy.kappa
    refuses it: the check is SCHEMA["energy"][key].check itself."""
    by_energy, by_terms = refused(FO, *energy), refused(FO, *terms)
    assert by_energy.startswith(f"energy.{key} = ")
    assert by_terms.startswith(f"terms.{'helfrich' if key != 'sigma' else 'surface_tension'}"
                               f".{key} = ")
    why = SCHEMA["energy"][key].check(value)
    assert why and by_terms.split(": ", 1)[1] == by_energy.split(": ", 1)[1] == why


def test_an_extension_coefficient_shares_energy_L_and_has_its_own_bounds():
    ext = extension()
    assert "must be a positive finite number" in refused(LDG, "terms.ldg_coupling.L=-0.04")
    assert ext.LdGCurvatureCoupling.bounds == {"beta": (-10.0, 10.0)}
    assert "must be in [-10, 10]" in refused(LDG, "terms.ldg_coupling.beta=1e9")
    sc = scene_mod.load(str(LDG), ["terms.ldg_coupling.beta=-0.5"])
    assert {t.name: t.values for t in sc.terms}["ldg_coupling"]["beta"] == -0.5


def test_unknown_coefficients_suggest_the_close_one():
    extension()
    msg = refused(LDG, "terms.ldg_coupling.bta=0.2")
    assert "'terms.ldg_coupling.bta'" in msg and "did you mean 'beta'?" in msg


@pytest.mark.parametrize("value,words", [('"x"', "must be a number"),
                                         ("true", "must be a number"),
                                         ("[1, 2]", "must be a number"),
                                         ("nan", "must be a positive finite number")])
def test_wrong_types(value, words):
    extension()
    assert words in refused(LDG, f"terms.ldg_coupling.L={value}")


@pytest.mark.parametrize("path,overrides,words", [
    (LDG, ["terms.helfrich={kappa=0.2}"], ("given twice", "energy.kappa = 0.1 > 0",
                                           "set energy.kappa, energy.H0 instead")),
    (LDG, ["terms.extrinsic={K=0.1}"], ("given twice", "'extrinsic'", "energy.L")),
    (FO, ["terms.frank_oseen={K=0.1}"], ("given twice", "set energy.K instead")),
    (FO, ["energy.sigma=1", "terms.surface_tension={sigma=2}"], ("given twice", "sigma")),
])
def test_a_term_given_twice_is_refused(path, overrides, words):
    extension()
    msg = refused(path, *overrides)
    for w in words:
        assert w in msg, (w, msg)


def test_a_geometric_term_on_a_fixed_surface_has_no_effect_and_is_refused():
    msg = refused(Q_FIXED, "terms.surface_tension={sigma=1}")
    assert "fixed surface" in msg


def test_a_geometric_flow_may_take_its_energy_from_terms():
    sc = scene_mod.load(str(ROOT / "run/scenes/sphere_mcf.toml"),
                        ["energy.sigma=0", "terms.surface_tension={sigma=1}"])
    assert sc.active_terms == ("surface_tension",)


def _term(**attrs):
    base = {"name": "probe_term", "coefficients": ("W",), "kinds": ("qtensor",),
            "__init__": lambda self, W: EnergyTerm.__init__(self, W=W),
            "density": lambda self, geo, q: 0}
    base.update(attrs)
    return type("Probe", (EnergyTerm,), base)


@pytest.mark.parametrize("attrs,words", [
    ({"name": "term"}, "needs a name"),
    ({"name": "elastic"}, "already registered"),
    ({"coefficients": "W"}, "tuple of distinct names"),
    ({"coefficients": ("W", "Z")}, "takes no keyword 'Z'"),
    ({"kinds": ("nematic",)}, "kinds must be a tuple of field kinds"),
    ({"bounds": {"Z": (0, 1)}}, "not one of its coefficients"),
    ({"bounds": {"W": (1, 0)}}, "lo < hi"),
    ({"density": EnergyTerm.density}, "has no density"),
])
def test_register_term_refuses_a_definition_it_cannot_use(attrs, words):
    cls = _term(**attrs)
    with pytest.raises(TermDefinitionError) as e:
        check_definition(cls)
    assert words in str(e.value)
    assert "probe_term" not in TERMS


def test_a_good_definition_passes():
    check_definition(_term(bounds={"W": (0.0, 5.0)}))


def test_api_make_term_checks_its_numbers():
    extension()
    with pytest.raises(InputError, match="needs the coefficient beta"):
        api.make_term("ldg_coupling", L=0.1)
    with pytest.raises(InputError, match="terms.helfrich.kappa = -1.0"):
        api.make_term("helfrich", kappa=-1.0)
    with pytest.raises(InputError, match="no energy term 'nope'"):
        api.make_term("nope", x=1.0)
    t = api.make_term("ldg_coupling", L=0.1, beta=0.2)
    assert t.values == {"L": 0.1, "beta": 0.2}
