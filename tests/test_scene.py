"""Scenes, --set overrides and the safe expression parser."""
from __future__ import annotations

import numpy as np
import pytest

from run import scene as scene_mod
from run.process.errors import InputError
from run.scene.expressions import Expression, ExpressionError

from conftest import ROOT


def test_shipped_scenes_validate_with_the_papers_parameters():
    for name, sym in (("flat_twist_1d", "y1"), ("flat_twist_2d", "none")):
        s = scene_mod.load(ROOT / "run/scenes" / f"{name}.toml")
        assert s.surface.symmetry == sym
        assert (s.energy.K, s.energy.omega) == (0.1, 0.5)
        assert s.energy.kappa == s.energy.sigma == 0.0   # flat: no bending, no tension
        assert s.flow.mobility == 1.0
        assert s.time.t_end == 10.0 and s.time.dt == 1e-4
        assert s.time.dt_max == 0.45 and s.time.adaptive is True
        Ly, ny = s.surface.size[1], s.surface.cells[1]
        assert Ly / ny == pytest.approx(1e-2)
        assert s.flow.time_derivative == s.flow.gauge  # consistent by default
        assert scene_mod.validate(s.as_dict()) == s  # validation is idempotent


@pytest.mark.parametrize("text,value", [
    ("flow.gauge=jaumann", "jaumann"),
    ("energy.K=0.2", 0.2),
    ("surface.cells=[4, 50]", [4, 50]),
    ('field.initial=["cos(2*pi*y)", "sin(2*pi*y)"]', ["cos(2*pi*y)", "sin(2*pi*y)"]),
    ("time.adaptive=false", False),
    ("output.times=[0, 0.5]", [0.0, 0.5]),
])
def test_set_parses_toml_then_plain_string(text, value):
    data = {}
    scene_mod.apply_override(data, text)
    sec, rest = text.split(".", 1)
    key = rest.split("=", 1)[0]
    assert data[sec][key] == value or (isinstance(value, list) and data[sec][key] == value)


def test_overrides_reach_the_validated_scene():
    s = scene_mod.load(ROOT / "run/scenes/flat_twist_1d.toml",
                       ["flow.gauge=lower", "flow.time_derivative=upper", "time.t_end=0.5"])
    assert (s.flow.gauge, s.flow.time_derivative) == ("lower", "upper")
    assert list(s.output.times) == [0.0, 0.016, 0.5]  # beyond t_end dropped, t_end added


def test_petsc_table_is_free_form_but_typed():
    s = scene_mod.validate({"petsc": {"snes_rtol": 1e-8, "ksp_type": "gmres"}})
    assert s.petsc_options == {"snes_rtol": 1e-8, "ksp_type": "gmres"}
    with pytest.raises(InputError, match="petsc.x"):
        scene_mod.validate({"petsc": {"x": [1, 2]}})


def test_time_step_cross_checks():
    with pytest.raises(InputError, match="time.dt"):
        scene_mod.validate({"time": {"dt": 1.0, "t_end": 0.5}})
    with pytest.raises(InputError, match="dt_max"):
        scene_mod.validate({"time": {"dt": 0.1, "dt_max": 0.01}})


@pytest.mark.parametrize("text,expected", [
    ("1", 1.0), ("-2.5e-1", -0.25), ("pi", np.pi), ("2**3", 8.0), ("sqrt(4) + abs(-1)", 3.0),
    ("tanh(0) + exp(0) * log(exp(2))", 2.0), ("sin(pi/2)*cos(0) - tan(0)", 1.0),
    ("(1 + 2) * 3 / 4", 2.25), ("Lx + Ly", 3.0),
])
def test_expression_values(text, expected):
    assert Expression(text)(0.0, 0.0, 1.0, 2.0) == pytest.approx(expected)


def test_expression_vectorised_over_points():
    e = Expression("x + 10*y")
    np.testing.assert_allclose(e(np.array([0.0, 1.0]), np.array([2.0, 3.0])), [20.0, 31.0])
    assert Expression("2")(np.zeros(4), np.zeros(4)).shape == (4,)


@pytest.mark.parametrize("text", [
    "__import__('os')", "x.real", "x[0]", "lambda: 1", "x if y else 1", "[1, 2]", "'a'",
    "open('f')", "sin(x, y)", "sin(x=1)", "x < y", "x and y", "w", "True", "1j", "(" * 500,
    "x // 2", "x % 2", "", "sin", "a" * 3000,
])
def test_expression_rejects_anything_else(text):
    with pytest.raises(ExpressionError):
        Expression(text)


# -- the typed scene --------------------------------------------------------------------------
def test_scene_sections_are_the_schemas_keys():
    """One source of keys: each frozen section has exactly the schema's keys, in its order."""
    import dataclasses
    from run.scene.scene import SECTIONS
    from run.scene.schema import SCHEMA
    assert set(SCHEMA) == set(SECTIONS) | {"terms", "petsc"}
    for name, section in SECTIONS.items():
        assert [f.name for f in dataclasses.fields(section)] == list(SCHEMA[name]), name


def test_a_validated_scene_is_frozen_typed_and_says_what_it_is():
    import dataclasses
    from forms.fields import KINDS
    from gauges import FAMILIES
    s = scene_mod.load(ROOT / "run/scenes/flat_twist_1d.toml", ["flow.time_derivative=upper"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.flow.gauge = "upper"
    with pytest.raises(TypeError, match="typed"):
        s["flow"]
    assert s.flat and not s.closed and s.m == 2 and s.reduced and s.moving
    assert s.field_kind is KINDS["vector"]
    assert s.gauge is FAMILIES[1].GAUGES["material"]
    assert s.time_derivative is FAMILIES[1].TIME_DERIVATIVES["upper"] and not s.consistent
    assert s.active_terms == ("frank_oseen", "double_well")
    assert not s.matrix_free and s.preconditioner == "exact" and s.quadrature_degree == 4
    assert scene_mod.validate(s.as_dict()) == s
    c = scene_mod.load(ROOT / "run/scenes/sphere_fo_helfrich.toml")
    assert c.closed and c.m == 3 and not c.reduced and c.consistent and c.matrix_free
    assert c.active_terms == ("frank_oseen", "extrinsic", "double_well", "helfrich")
    assert [b for b, _, _ in c.model().block_list()] == ["u", "q", "mu", "nh", "Ln", "H"]
    assert c.unknowns_per_node == 18 and c.nodes == 642
    q = scene_mod.validate({"surface": {"kind": "sphere"}, "field": {"kind": "qtensor"}})
    assert q.preconditioner == "geometry-frozen"      # (the kind asks for it on a moving surface)
    assert scene_mod.with_changes(q, {"flow": {"motion": "none"}}).preconditioner == "exact"
    g = scene_mod.validate({"surface": {"kind": "sphere"}, "field": {"kind": "none"},
                            "energy": {"sigma": 1.0}})
    assert not g.has_field and g.gauge is None and g.consistent and g.active_terms == (
        "surface_tension",)


def test_auto_error_control():
    """time.error_control = "auto": every block for the material observer, u and q only for
    an observer on a closed surface and for time.atol below Newton's absolute tolerance,
    whose value the scene keeps without importing PETSc (run.scene.scene.NEWTON_ATOL)."""
    from run.process.petsc_options import DEFAULT_PETSC
    from run.scene.scene import NEWTON_ATOL
    assert NEWTON_ATOL == DEFAULT_PETSC["snes_atol"]
    flat = ROOT / "run/scenes/flat_twist_1d.toml"
    sphere = ROOT / "run/scenes/sphere_fo_helfrich.toml"
    for path, over, control in [
            (flat, [], "all"), (flat, ["time.rtol=1e-12", "time.atol=1e-10"], "all"),
            (flat, ["time.atol=1e-11"], "differential"),
            (flat, ["flow.observer=normal"], "all"), (sphere, [], "all"),
            (sphere, ["flow.observer=normal"], "differential"),
            (flat, ["time.atol=1e-11", "time.error_control=all"], "all"),
            (sphere, ["flow.observer=normal", "time.error_control=all"], "all")]:
        assert scene_mod.load(path, over).error_control == control, (path.name, over)
