"""Scenes: TOML files describing one run, validated against run.schema.

Every key has a type, a default and a check; an unknown key, a wrong type, a value out of
range or a request beyond ``[limits]`` is an ``InputError`` naming the key, the value as it
was typed (abbreviated if long) and what is allowed. ``--set key=value`` overrides any key;
the value is parsed as TOML and, where that fails, taken as a plain string.

Nothing here needs PETSc or dolfinx: a scene is checked completely before they start.
"""
from __future__ import annotations

import copy
import math
import difflib
import os
import stat
import tomllib
from pathlib import Path

from run.process.errors import InputError
from run.scene.expressions import Expression
from run.scene.schema import (CURVED_DEFAULTS, CURVED_ONLY, FLAT_ONLY, INT64, KIND_DEFAULTS, KIND_KEYS,
                     MAX_PETSC_ENTRIES, MAX_SCENE_BYTES, MAX_STRING, NUM, SCHEMA, type_name)
from run.scene.tomltext import abbreviate, show

REQUIRED_SECTIONS = ("surface",)


def _suggest(name, options):
    close = difflib.get_close_matches(name, options, n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def defaults() -> dict:
    return {sec: {k: copy.deepcopy(key.default) for k, key in keys.items()}
            for sec, keys in SCHEMA.items()}


def parse_value(text: str):
    """TOML value, or the plain string where the text is not TOML."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise InputError(f"--set value {abbreviate(text, 40)!r} is nested too deeply") from None


def apply_override(data: dict, assignment: str):
    if not isinstance(assignment, str) or "=" not in assignment:
        raise InputError(f"--set {abbreviate(str(assignment), 60)!r}: expected key=value, "
                         "e.g. flow.gauge=upper")
    key, text = assignment.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if len(parts) == 3 and parts[0] == "terms" and all(parts):
        # --set terms.NAME.coefficient=value
        t = data.setdefault("terms", {})
        if not isinstance(t, dict) or not isinstance(t.setdefault(parts[1], {}), dict):
            raise InputError(f"--set {key!r}: terms.{parts[1]} is not a table in the scene")
        t[parts[1]][parts[2]] = parse_value(text.strip())
        return
    if len(parts) != 2 or not all(parts):
        raise InputError(f"--set {abbreviate(key, 60)!r}: keys look like section.name, e.g. "
                         f"energy.K (sections: {', '.join(SCHEMA)})")
    sec, name = parts
    data.setdefault(sec, {})
    if not isinstance(data[sec], dict):
        raise InputError(f"--set {key!r}: {sec!r} is not a table in the scene")
    data[sec][name] = parse_value(text.strip())


def _too_big(v, depth=0) -> str | None:
    """Integers beyond 64 bits, strings beyond MAX_STRING, nesting beyond 20 (TOML's own
    limits, and ours): a text saying what, or None."""
    if depth > 20:
        return "is nested too deeply (more than 20 levels)"
    if isinstance(v, bool):
        return None
    if isinstance(v, int) and not -INT64 <= v < INT64:
        return f"is an integer of {len(str(abs(v)))} digits; scene integers must fit in 64 bits"
    if isinstance(v, str) and len(v) > MAX_STRING:
        return f"is a string of {len(v)} characters (at most {MAX_STRING})"
    if isinstance(v, list):
        for x in v:
            msg = _too_big(x, depth + 1)
            if msg:
                return msg
    if isinstance(v, dict):
        for x in v.values():
            msg = _too_big(x, depth + 1)
            if msg:
                return msg
    return None


def _check_value(sec, k, v):
    key = SCHEMA[sec][k]
    msg = _too_big(v)
    if msg:
        raise InputError(f"{sec}.{k} = {show(v)} {msg}")
    if key.type is NUM:
        ok = isinstance(v, NUM) and not isinstance(v, bool)
        if ok:
            v = float(v)
    else:
        ok = isinstance(v, key.type) and not (key.type is int and isinstance(v, bool))
    if not ok:
        raise InputError(f"{sec}.{k} = {show(v)}: must be {type_name(key.type)} ({key.help})")
    if key.check:
        msg = key.check(v)
        if msg:
            raise InputError(f"{sec}.{k} = {show(v)}: {msg}")
    return v


def validate(data: dict, base: Path | None = None) -> dict:
    """Scene with defaults filled in; raises InputError on the first problem. ``base`` is the
    folder relative paths (surface.file) are taken from (the scene file's)."""
    if not isinstance(data, dict):
        raise InputError("a scene is a TOML table")
    out = defaults()
    given = set()
    for sec, table in data.items():
        if sec not in SCHEMA:
            raise InputError(f"unknown scene section [{abbreviate(str(sec), 40)}]"
                             f"{_suggest(sec, SCHEMA)} (sections: {', '.join(SCHEMA)})")
        if not isinstance(table, dict):
            raise InputError(f"[{sec}] must be a table, not {show(table)}")
        if sec == "terms":
            out["terms"] = _terms_table(table)
            continue
        if sec == "petsc":
            if len(table) > MAX_PETSC_ENTRIES:
                raise InputError(f"[petsc] has {len(table)} entries (at most "
                                 f"{MAX_PETSC_ENTRIES})")
            for k, v in table.items():
                if not isinstance(v, (str, int, float, bool)) or _too_big(v):
                    raise InputError(f"petsc.{abbreviate(k, 40)} = {show(v)}: PETSc option "
                                     "values are strings, numbers or booleans")
            out["petsc"] = dict(table)
            continue
        for k, v in table.items():
            if k not in SCHEMA[sec]:
                raise InputError(f"unknown key '{sec}.{abbreviate(k, 40)}'"
                                 f"{_suggest(k, SCHEMA[sec])} "
                                 f"(allowed in [{sec}]: {', '.join(SCHEMA[sec])})")
            out[sec][k] = _check_value(sec, k, v)
            given.add((sec, k))
    _surface_checks(out, given, base)
    _cross_checks(out)
    _limits(out)
    from run.solvers.linear import linear_solver
    linear_solver(out)     # (solver.linear against the surface, before anything is built)
    return out


def _surface_checks(s: dict, given: set, base: Path | None):
    """Keys that belong to the surface kind, defaults of closed surfaces, the number of
    components and the coordinates the expressions may use, what the scene calls for."""
    kind = s["surface"]["kind"]
    flat = kind == "periodic-rectangle"
    # (a key given with its default value changes nothing: validated scenes validate again)
    changed = {(sec, k) for sec, k in given if s[sec][k] != SCHEMA[sec][k].default}
    wrong = (CURVED_ONLY if flat else FLAT_ONLY) & changed
    for sec, k in sorted(wrong):
        where = "a closed surface (sphere, ellipsoid, torus, mesh)" if flat else \
            "the flat periodic rectangle"
        raise InputError(f"{sec}.{k} only applies to {where}, not to surface.kind = "
                         f"{show(kind)}")
    for other, key in KIND_KEYS.items():
        if ("surface", key) in changed and other != kind:
            raise InputError(f"surface.{key} belongs to surface.kind = \"{other}\", not "
                             f"{show(kind)}")
    if not flat:
        for (sec, k), v in CURVED_DEFAULTS.items():
            if (sec, k) not in given:
                s[sec][k] = list(v)
        for (sec, k), v in KIND_DEFAULTS.get(kind, {}).items():
            if (sec, k) not in given:
                s[sec][k] = v
    ncomp = 2 if flat else 3
    allowed = {"x", "y"} if flat else {"x", "y", "z"}
    _field_checks(s, given, changed, flat)
    _terms_checks(s, flat)
    for sec, key in (("surface", "displacement"), ("field", "initial"), ("field", "director")):
        v = s[sec][key]
        if key != "displacement":
            for e in v:
                extra = Expression(e).names & {"x", "y", "z"} - allowed
                if extra:
                    raise InputError(f"{sec}.{key} = {show(v)}: {sorted(extra)[0]} is not a "
                                     "coordinate of the flat rectangle (x, y)")
            continue
        if len(v) != ncomp:
            raise InputError(f"{sec}.{key} = {show(v)}: must be a list of "
                             f"{'two' if flat else 'three'} expressions (one per Cartesian "
                             f"component on {'the flat rectangle' if flat else 'a closed surface'})")
        for e in v:
            extra = Expression(e).names & {"x", "y", "z"} - allowed
            if extra:
                raise InputError(f"{sec}.{key} = {show(v)}: {sorted(extra)[0]} is not a "
                                 "coordinate of the flat rectangle (x, y)")
    f, e = s["flow"], s["energy"]
    if kind == "mesh":
        _mesh_file(s, base)
    if s["field"]["kind"] == "none":
        for k in ("K", "omega"):
            if ("energy", k) in changed:
                raise InputError(f"energy.{k} needs a field; field.kind = \"none\"")
        for k in ("gauge", "time_derivative"):
            if ("flow", k) in changed:
                raise InputError(f"flow.{k} needs a field; field.kind = \"none\" has no "
                                 "gauge")
        for k in ("initial", "noise", "seed"):
            if ("field", k) in changed:
                raise InputError(f"field.{k} needs a field; field.kind = \"none\"")
        if e["kappa"] == 0 and e["sigma"] == 0:
            raise InputError("field.kind = \"none\" with energy.kappa = 0 and energy.sigma = 0: "
                             "there is no energy to minimize")
    if flat and f["motion"] == "normal":
        raise InputError("flow.motion = \"normal\" on the flat in-plane rectangle: it has no "
                         "normal motion (use \"full\" or \"none\")")
    if f["motion"] == "none":
        if s["field"]["kind"] == "none":
            raise InputError("flow.motion = \"none\" and field.kind = \"none\": nothing "
                             "evolves")
        for k in ("kappa", "sigma"):
            if e[k] > 0:
                raise InputError(f"energy.{k} = {e[k]:g} has no effect on a fixed surface "
                                 "(flow.motion = \"none\")")
        for k in ("area", "volume"):
            if s["constraints"][k]:
                raise InputError(f"constraints.{k} on a fixed surface (flow.motion = \"none\")")
    if e["H0"] != 0 and e["kappa"] == 0:
        raise InputError(f"energy.H0 = {e['H0']:g} needs a bending rigidity energy.kappa > 0")
    if s["solver"]["preconditioner"] == "geometry-frozen" and (
            s["solver"]["jacobian"] == "assembled" or (flat and s["solver"]["jacobian"] == "auto")):
        raise InputError("solver.preconditioner = \"geometry-frozen\" is a preconditioner for "
                         "the matrix-free operator only; set solver.jacobian = \"matrix-free\" "
                         "(or use solver.preconditioner = \"exact\")")
    c = s["constraints"]
    if ("constraints", "stiffness") in changed and not (c["area"] or c["volume"]):
        raise InputError("constraints.stiffness is set but neither constraints.area nor "
                         "constraints.volume is on")


#: field.initial when it is not given, by field kind (flat, closed surface); qtensor starts
#: from field.director and field.order instead
FIELD_DEFAULTS = {
    "scalar": (["cos(2*pi*y)"], ["z"]),
    "tensor": (["1", "0", "0", "-1"], ["y*y", "-x*y", "0", "-x*y", "x*x", "0", "0", "0", "0"]),
}
DIRECTOR_DEFAULTS = (["1", "0"], ["-y", "x", "0"])


def _field_checks(s: dict, given: set, changed: set, flat: bool):
    """field.kind against field.initial / director / order, the energy keys of the kind and
    the gauges of its tensor order; fills the kind's defaults."""
    from forms.fields import KINDS
    from gauges import FAMILIES
    from run.scene.schema import KIND_ENERGY_KEYS
    fld, f = s["field"], s["flow"]
    kind_name = fld["kind"]
    m = 2 if flat else 3
    ini = fld["initial"]
    if ini and all(isinstance(r, list) for r in ini):
        fld["initial"] = ini = [e for r in ini for e in r]
    if kind_name == "none":
        return
    kind = KINDS[kind_name]
    for key, kinds in KIND_ENERGY_KEYS.items():
        if ("energy", key) in changed and kind_name not in kinds:
            raise InputError(f"energy.{key} applies to field.kind = "
                             f"{' or '.join(repr(k) for k in kinds)}, not to "
                             f"field.kind = {show(kind_name)}")
    fam = FAMILIES[kind.order]
    for key, reg in (("gauge", fam.GAUGES), ("time_derivative", fam.TIME_DERIVATIVES)):
        name = f[key]
        if name and name not in reg:
            raise InputError(f"flow.{key} = {show(name)} is not a {reg.kind} (field.kind = "
                             f"{show(kind_name)}); known: {', '.join(reg)}")
    has_director = ("field", "director") in changed or ("field", "order") in changed
    if not fld["initial"]:
        given = given - {("field", "initial")}
    if has_director and kind_name != "qtensor":
        raise InputError(f"field.director and field.order describe a Q-tensor (field.kind = "
                         f"\"qtensor\"), not field.kind = {show(kind_name)}")
    if kind_name == "qtensor":
        if has_director and ("field", "initial") in given:
            raise InputError("give either field.initial (the components of Q) or "
                             "field.director with field.order, not both")
        if ("field", "initial") not in given:
            if not fld["director"]:
                fld["director"] = list(DIRECTOR_DEFAULTS[0 if flat else 1])
            if not fld["order"]:
                fld["order"] = "1"
            if len(fld["director"]) != m:
                raise InputError(f"field.director = {show(fld['director'])}: must be a list of "
                                 f"{m} expressions on {'the flat rectangle' if flat else 'a closed surface'}")
            fld["initial"] = []
            return
    elif ("field", "initial") not in given and kind_name in FIELD_DEFAULTS:
        fld["initial"] = list(FIELD_DEFAULTS[kind_name][0 if flat else 1])
    n = kind.n_initial(m)
    if len(fld["initial"]) != n:
        word = {2: "two", 3: "three", 4: "four", 9: "nine"}
        what = {0: "one expression (the scalar field)",
                1: f"{word[m]} expressions (one per Cartesian component)",
                2: f"{word[m * m]} expressions (the {m}x{m} Cartesian components, row by row, "
                   "or a list of rows)"}[kind.order]
        raise InputError(f"field.initial = {show(fld['initial'])}: field.kind = "
                         f"{show(kind_name)} on {'the flat rectangle' if flat else 'a closed surface'} "
                         f"needs {what}")


def _terms_table(table: dict) -> dict:
    """[terms.NAME] tables: energy terms registered in forms.energies.TERMS (built-in or by
    an extension script) with their coefficients, e.g. [terms.NAME] coefficient = 0.2."""
    from forms.energies import TERMS
    out = {}
    for name, coeffs in table.items():
        if name not in TERMS:
            raise InputError(f"[terms.{abbreviate(str(name), 40)}]: no energy term of that name "
                             f"is registered{_suggest(name, TERMS)} (known: "
                             f"{', '.join(TERMS)}; an extension script registers its own)")
        cls = TERMS[name]
        if not isinstance(coeffs, dict):
            raise InputError(f"terms.{name} = {show(coeffs)} must be a table of the term's "
                             f"coefficients ({', '.join(cls.coefficients)})")
        for k, v in coeffs.items():
            if k not in cls.coefficients:
                raise InputError(f"unknown coefficient 'terms.{name}.{abbreviate(str(k), 40)}' "
                                 f"(the term {name} has: {', '.join(cls.coefficients)})")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or _too_big(v) or \
                    not math.isfinite(v):
                raise InputError(f"terms.{name}.{k} = {show(v)}: must be a finite number")
        out[name] = {k: float(v) for k, v in coeffs.items()}
    return out


def _terms_checks(s: dict, flat: bool):
    from forms.energies import TERMS
    kind = s["field"]["kind"]
    for name in s.get("terms", {}):
        cls = TERMS[name]
        if cls.kinds and kind not in cls.kinds:
            raise InputError(f"[terms.{name}] applies to field.kind = "
                             f"{' or '.join(repr(k) for k in cls.kinds)}, not to "
                             f"field.kind = {show(kind)}")
        if flat and not cls.flat:
            raise InputError(f"[terms.{name}] needs a curved surface (it involves the "
                             "curvature); the flat rectangle has none")


def _mesh_file(s: dict, base: Path | None):
    """surface.file: given, readable, a closed triangle mesh (checked on every rank alike)."""
    from run.surfaces.meshes import MeshError, check_closed, read_msh
    name = s["surface"]["file"]
    if not name:
        raise InputError("surface.kind = \"mesh\" needs surface.file (a gmsh .msh file)")
    path = Path(name)
    if not path.is_absolute() and base is not None:
        path = (base / path)
    s["surface"]["file"] = str(path)
    try:
        p, c = read_msh(path)
        check_closed(p, c, f"mesh file {name!r}")
    except MeshError as err:
        raise InputError(f"surface.file = {show(name)}: {err}") from None
    if s["surface"]["geometry_degree"] == 2 and c.shape[1] != 6:
        raise InputError(f"surface.geometry_degree = 2 needs 6-node triangles in {name!r} "
                         "(it has 3-node ones); use geometry_degree = 1")


def _cross_checks(s: dict):
    t = s["time"]
    if t["dt"] > t["t_end"]:
        raise InputError(f"time.dt = {t['dt']:g} is larger than time.t_end = {t['t_end']:g}")
    if t["dt_min"] > t["dt"]:
        raise InputError(f"time.dt_min = {t['dt_min']:g} is larger than time.dt = {t['dt']:g}")
    if t["dt_max"] < t["dt"]:
        raise InputError(f"time.dt_max = {t['dt_max']:g} is smaller than time.dt = {t['dt']:g}")
    if s["flow"]["time_derivative"] == "":
        s["flow"]["time_derivative"] = s["flow"]["gauge"]
    if s["surface"]["kind"] == "periodic-rectangle" and s["surface"]["symmetry"] == "y1":
        for sec, key in (("surface", "displacement"), ("field", "initial"),
                         ("field", "director")):
            for e in s[sec][key]:
                if "x" in Expression(e).names:
                    raise InputError(f"{sec}.{key} = {show(s[sec][key])}: with "
                                     "surface.symmetry = \"y1\" the scene is y1-invariant, so "
                                     "expressions may depend on y only")
    # Snapshot times beyond t_end are dropped (so that --set time.t_end=... just works);
    # the final state is always written.
    o = s["output"]
    o["times"] = sorted(set([x for x in o["times"] if x <= t["t_end"]] + [t["t_end"]]))


def _limits(s: dict):
    """What the scene asks for against [limits] (before anything is allocated)."""
    from run.problem.compose import unknowns_per_node
    from run.surfaces import SURFACES
    lim = s["limits"]
    kind = SURFACES[s["surface"]["kind"]]
    unknowns = unknowns_per_node(s) * kind.nodes(s)
    if unknowns > lim["max_unknowns"]:
        what = (f"surface.cells = {show(s['surface']['cells'])}"
                if s["surface"]["kind"] == "periodic-rectangle"
                else f"surface.refinement = {s['surface']['refinement']}")
        raise InputError(
            f"{what} with discretization.degree = "
            f"{s['discretization']['degree']} asks for {unknowns:.3g} unknowns "
            f"({kind.cells(s):.3g} cells), more than limits.max_unknowns = "
            f"{lim['max_unknowns']:.3g} (about 9 kB of memory per unknown with the direct "
            "solver); use fewer cells, or raise limits.max_unknowns if the machine can hold it")
    q = s["discretization"]["quadrature_degree"]
    if q > lim["max_quadrature_degree"]:
        raise InputError(
            f"discretization.quadrature_degree = {q} is above limits.max_quadrature_degree = "
            f"{lim['max_quadrature_degree']}: a rule of degree q has about (q/2+1)^2 points per "
            "triangle (the default 2p+2 already integrates to the discretization error); raise "
            "limits.max_quadrature_degree if you really need it")
    n = len(s["output"]["times"])
    if n > lim["max_snapshots"]:
        raise InputError(f"output.times has {n} snapshot times, more than "
                         f"limits.max_snapshots = {lim['max_snapshots']} (each writes a .vtu "
                         "file); use fewer, or raise limits.max_snapshots")
    t = s["time"]
    if not t["adaptive"] and t["growth"] == 1.0:
        steps = t["t_end"] / t["dt"]
        if steps > lim["max_steps"]:
            raise InputError(f"time.t_end / time.dt = {steps:.3g} fixed steps, more than "
                             f"limits.max_steps = {lim['max_steps']:.3g}; use a larger "
                             "time.dt, adaptive steps, or raise limits.max_steps")


def read_text(path: Path, what: str = "scene") -> str:
    """The text of a scene or sweep file: a regular file of at most MAX_SCENE_BYTES, UTF-8."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise InputError(f"cannot read {what} {str(path)!r}: {e.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{what} {str(path)!r} is a folder, not a TOML file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{what} {str(path)!r} is not a regular file (a device, pipe or "
                         "socket); give a TOML file")
    if st.st_size > MAX_SCENE_BYTES:
        raise InputError(f"{what} {str(path)!r} has {st.st_size} bytes; {what} files are at "
                         f"most {MAX_SCENE_BYTES >> 10} kB (the shipped ones have ~2 kB)")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_SCENE_BYTES + 1)
    except OSError as e:
        raise InputError(f"cannot read {what} {str(path)!r}: {e.strerror}") from None
    if len(raw) > MAX_SCENE_BYTES:
        raise InputError(f"{what} {str(path)!r} is larger than {MAX_SCENE_BYTES >> 10} kB")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{what} {str(path)!r} is not UTF-8 text (byte {e.start}: "
                         f"{raw[e.start:e.start + 1]!r}); TOML files are UTF-8") from None


def parse_toml(text: str, path, what: str = "scene") -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: malformed TOML: {e}") from None
    except RecursionError:
        raise InputError(f"{path}: the TOML is nested too deeply") from None


def load(path: str | Path, overrides=()) -> dict:
    """A scene file with --set overrides, validated. The file must name its surface (a
    [surface] table): an empty or unrelated TOML file is not silently run with defaults."""
    path = Path(path)
    data = parse_toml(read_text(path), path)
    empty = not data
    for a in overrides:
        apply_override(data, a)
    missing = [s for s in REQUIRED_SECTIONS if s not in data]
    if missing:
        what = "is empty" if empty else f"has no [{missing[0]}] table"
        raise InputError(f"scene {str(path)!r} {what}: a scene must at least say which "
                         "surface it runs on ([surface] with kind = ...; see "
                         "run/scenes/flat_twist_1d.toml)")
    return validate(data, base=path.resolve().parent)
