"""Validation of a scene: every key against run.scene.schema, then the checks that involve
several keys, the surface kind, the field kind and the limits.

Every key has a type, a default and a check; an unknown key, a wrong type, a value out of
range or a request beyond ``[limits]`` is an ``InputError`` naming the key, the value as it
was typed (abbreviated if long) and what is allowed. What differs between surface kinds and
field kinds comes from their registries (run.surfaces.SURFACES, forms.fields.KINDS): their
defaults, their keys, the number of expressions they take.

The TOML tables are checked and completed here; the result is a frozen run.scene.Scene.
"""
from __future__ import annotations

import copy
from pathlib import Path

from forms.fields import KINDS
from run.process.errors import InputError
from run.scene.expressions import Expression
from run.scene.scene import Scene
from run.scene.schema import (CURVED_ONLY, FLAT_ONLY, INT64, MAX_PETSC_ENTRIES, MAX_STRING, NUM,
                              SCHEMA, type_name)
from run.scene.terms import terms_checks, terms_table
from run.scene.tomltext import abbreviate, show, suggest
from run.surfaces import SURFACES


def defaults() -> dict:
    return {sec: {k: copy.deepcopy(key.default) for k, key in keys.items()}
            for sec, keys in SCHEMA.items()}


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
    if isinstance(v, (list, dict)):
        for x in (v if isinstance(v, list) else v.values()):
            msg = _too_big(x, depth + 1)
            if msg:
                return msg
    return None


def _check_value(sec, k, v):
    return check_key(f"{sec}.{k}", SCHEMA[sec][k], v)


def check_key(label: str, key, v):
    """A value against a schema Key (its type, then its check): the value as the schema keeps
    it (numbers as floats), or an InputError naming ``label`` and what is allowed."""
    msg = _too_big(v)
    if msg:
        raise InputError(f"{label} = {show(v)} {msg}")
    if key.type is NUM:
        ok = isinstance(v, NUM) and not isinstance(v, bool)
        if ok:
            v = float(v)
    else:
        ok = isinstance(v, key.type) and not (key.type is int and isinstance(v, bool))
    if not ok:
        raise InputError(f"{label} = {show(v)}: must be {type_name(key.type)} ({key.help})")
    if key.check:
        msg = key.check(v)
        if msg:
            raise InputError(f"{label} = {show(v)}: {msg}")
    return v


def validate(data: dict, base: Path | None = None) -> Scene:
    """The Scene of TOML tables, defaults filled in; raises InputError on the first problem.
    ``base`` is the folder relative paths (surface.file) are taken from (the scene file's)."""
    if not isinstance(data, dict):
        raise InputError("a scene is a TOML table")
    out = defaults()
    given = set()
    for sec, table in data.items():
        if sec not in SCHEMA:
            raise InputError(f"unknown scene section [{abbreviate(str(sec), 40)}]"
                             f"{suggest(sec, SCHEMA)} (sections: {', '.join(SCHEMA)})")
        if not isinstance(table, dict):
            raise InputError(f"[{sec}] must be a table, not {show(table)}")
        if sec == "terms":
            out["terms"] = terms_table(table)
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
                                 f"{suggest(k, SCHEMA[sec])} "
                                 f"(allowed in [{sec}]: {', '.join(SCHEMA[sec])})")
            out[sec][k] = _check_value(sec, k, v)
            given.add((sec, k))
    _surface_checks(out, given, base)
    _cross_checks(out)
    scene = Scene.from_tables(out)
    _limits(scene)
    _linear_solver(scene)
    # the tables as given (and where relative paths are from): what a restart validates
    # again (a checkpoint keeps them; the filled-in tables do not always validate again)
    object.__setattr__(scene, "given", (copy.deepcopy(data), str(base) if base else None))
    return scene


def with_changes(scene: Scene, changes: dict) -> Scene:
    """A validated copy of a scene with ``{section: {key: value}}`` changed (checked like a
    file)."""
    data = scene.as_dict()
    for sec, kv in changes.items():
        data.setdefault(sec, {}).update(copy.deepcopy(kv))
    return validate(data)


def _surface_checks(s: dict, given: set, base: Path | None):
    """Keys that belong to the surface kind, defaults of closed surfaces, the number of
    components and the coordinates the expressions may use, what the scene calls for."""
    surface = SURFACES[s["surface"]["kind"]]
    m = 2 if surface.flat else 3
    # (a key given with its default value changes nothing: validated scenes validate again)
    changed = {(sec, k) for sec, k in given if s[sec][k] != SCHEMA[sec][k].default}
    _surface_keys(s, given, changed, surface, m)
    _field_checks(s, given, changed, m)
    terms_checks(s, surface.flat)
    _expression_checks(s, m)
    if surface.from_file:
        _mesh_file(s, base)
    if s["field"]["kind"] not in KINDS:      # field.kind = "none": a geometric flow
        _geometric_flow_checks(s, changed)
    _motion_checks(s, surface.flat, changed)


def _surface_keys(s: dict, given: set, changed: set, surface, m: int):
    """Keys of the other surface family or of another surface kind are errors; a closed
    surface fills its own defaults (three Cartesian components, the kind's)."""
    kind, flat = surface.name, surface.flat
    for sec, k in sorted((CURVED_ONLY if flat else FLAT_ONLY) & changed):
        closed = ", ".join(n for n, sk in SURFACES.items() if not sk.flat)
        where = f"a closed surface ({closed})" if flat else "the flat periodic rectangle"
        raise InputError(f"{sec}.{k} only applies to {where}, not to surface.kind = "
                         f"{show(kind)}")
    for other in SURFACES.values():
        for key in other.own_keys:
            if ("surface", key) in changed and other.name != kind:
                raise InputError(f"surface.{key} belongs to surface.kind = \"{other.name}\", "
                                 f"not {show(kind)}")
    if not flat:
        if ("surface", "displacement") not in given:
            s["surface"]["displacement"] = ["0"] * m
        if ("field", "initial") not in given:
            s["field"]["initial"] = list(KINDS["vector"].default_initial[m])
        for k, v in surface.defaults.items():
            if ("surface", k) not in given:
                s["surface"][k] = v


def _expression_checks(s: dict, m: int):
    """The displacement has one expression per Cartesian component; expressions use the
    coordinates of the reference surface only."""
    flat = m == 2
    allowed = {"x", "y"} if flat else {"x", "y", "z"}
    for sec, key in (("surface", "displacement"), ("field", "initial"), ("field", "director")):
        v = s[sec][key]
        if key == "displacement" and len(v) != m:
            raise InputError(f"{sec}.{key} = {show(v)}: must be a list of "
                             f"{'two' if flat else 'three'} expressions (one per Cartesian "
                             f"component on {'the flat rectangle' if flat else 'a closed surface'})")
        for e in v:
            extra = Expression(e).names & {"x", "y", "z"} - allowed
            if extra:
                raise InputError(f"{sec}.{key} = {show(v)}: {sorted(extra)[0]} is not a "
                                 "coordinate of the flat rectangle (x, y)")


def _geometric_flow_checks(s: dict, changed: set):
    """field.kind = "none": no field keys, and some energy of the surface to minimize."""
    e = s["energy"]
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
    if e["kappa"] == 0 and e["sigma"] == 0 and not s.get("terms"):
        raise InputError("field.kind = \"none\" with energy.kappa = 0 and energy.sigma = 0: "
                         "there is no energy to minimize")


def _motion_checks(s: dict, flat: bool, changed: set):
    """flow.motion against the surface and the energy, the solver's operator, the
    constraints' stiffness."""
    f, e = s["flow"], s["energy"]
    if flat and f["motion"] == "normal":
        raise InputError("flow.motion = \"normal\" on the flat in-plane rectangle: it has no "
                         "normal motion (use \"full\" or \"none\")")
    if f["motion"] == "none":
        if s["field"]["kind"] not in KINDS:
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
    _frozen_preconditioner(s, flat)
    if f["observer"] != "material":
        if f["motion"] == "none":
            raise InputError(f"flow.observer = \"{f['observer']}\" on a fixed surface "
                             "(flow.motion = \"none\"): nothing moves, there is no observer "
                             "to choose (remove flow.observer)")
        if flat and ("surface", "displacement") in changed:
            raise InputError(f"surface.displacement with flow.observer = \"{f['observer']}\" "
                             "on the flat rectangle: its grid is fixed and has no displacement; "
                             "give the displaced state through field.initial, or use "
                             "flow.observer = \"material\"")
        if s["solver"]["preconditioner"] == "geometry-frozen":
            raise InputError(f"solver.preconditioner = \"geometry-frozen\" is built for the "
                             f"material observer only; with flow.observer = "
                             f"\"{f['observer']}\" use solver.preconditioner = \"exact\"")
    if f["material_points"] and f["observer"] == "material":
        raise InputError("flow.material_points is for flow.observer = \"normal\" or \"ale\": "
                         "the material observer's mesh nodes are the material points")
    if ("flow", "ale_time") in changed and f["observer"] != "ale":
        raise InputError("flow.ale_time is set but flow.observer is not \"ale\" (it is the "
                         "ALE mesh smoothing's relaxation time)")
    c = s["constraints"]
    if ("constraints", "stiffness") in changed and not (c["area"] or c["volume"]):
        raise InputError("constraints.stiffness is set but neither constraints.area nor "
                         "constraints.volume is on")


def _frozen_preconditioner(s: dict, flat: bool):
    """solver.preconditioner = "geometry-frozen" freezes the field energy's dependence on a
    moving closed surface in the Jacobian of the matrix-free operator (forms.flow.
    preconditioner_rows). The flat rectangle's Jacobian is always assembled whole (forms.system:
    nothing is frozen there), so asking for it would only replace the Newton operator by
    finite differences, which failed at the short steps that land on snapshot times (flat 1D
    twist: no step below 1.7e-15 converged at t = 0.016); a fixed surface or a geometric flow
    has nothing to freeze. Each refusal names what works."""
    sol = s["solver"]
    if sol["preconditioner"] != "geometry-frozen":
        return
    if flat:
        raise InputError("solver.preconditioner = \"geometry-frozen\" is for moving closed "
                         "surfaces; the flat rectangle's Jacobian is assembled whole (nothing "
                         "of it is frozen) and cheap: use solver.preconditioner = \"exact\" "
                         "(the default)")
    if s["flow"]["motion"] == "none" or s["field"]["kind"] not in KINDS:
        what = ("on a fixed surface (flow.motion = \"none\")" if s["flow"]["motion"] == "none"
                else "without a field (field.kind = \"none\")")
        raise InputError(f"solver.preconditioner = \"geometry-frozen\" has nothing to freeze "
                         f"{what}: it freezes a field energy's dependence on a moving surface; "
                         "use solver.preconditioner = \"exact\" (the default)")
    if sol["jacobian"] == "assembled":
        raise InputError("solver.preconditioner = \"geometry-frozen\" is a preconditioner for "
                         "the matrix-free operator only; set solver.jacobian = \"matrix-free\" "
                         "(the default on closed surfaces, \"auto\") or use "
                         "solver.preconditioner = \"exact\"")


def _field_checks(s: dict, given: set, changed: set, m: int):
    """field.kind against field.initial / director / order, the energy keys of the kind and
    the gauges of its tensor order; fills the kind's defaults (forms.fields.KINDS)."""
    fld, f = s["field"], s["flow"]
    kind_name = fld["kind"]
    where = "the flat rectangle" if m == 2 else "a closed surface"
    ini = fld["initial"]
    if ini and all(isinstance(r, list) for r in ini):
        fld["initial"] = ini = [e for r in ini for e in r]
    if kind_name not in KINDS:
        return
    kind = KINDS[kind_name]
    for key in {k for other in KINDS.values() for k in other.energy_keys} - set(kind.energy_keys):
        if ("energy", key) in changed:
            kinds = [n for n, other in KINDS.items() if key in other.energy_keys]
            raise InputError(f"energy.{key} applies to field.kind = "
                             f"{' or '.join(repr(k) for k in kinds)}, not to "
                             f"field.kind = {show(kind_name)}")
    fam = kind.family
    for key, reg in (("gauge", fam.GAUGES), ("time_derivative", fam.TIME_DERIVATIVES)):
        name = f[key]
        if name and name not in reg:
            raise InputError(f"flow.{key} = {show(name)} is not a {reg.kind} (field.kind = "
                             f"{show(kind_name)}); known: {', '.join(reg)}")
    has_director = ("field", "director") in changed or ("field", "order") in changed
    if not fld["initial"]:
        given = given - {("field", "initial")}
    if has_director and kind.default_director is None:
        takers = " or ".join(show(n) for n, k in KINDS.items() if k.default_director)
        raise InputError(f"field.director and field.order describe a Q-tensor (field.kind = "
                         f"{takers}), not field.kind = {show(kind_name)}")
    if kind.default_director is not None:
        if has_director and ("field", "initial") in given:
            raise InputError("give either field.initial (the components of Q) or "
                             "field.director with field.order, not both")
        if ("field", "initial") not in given:
            if not fld["director"]:
                fld["director"] = list(kind.default_director[m])
            if not fld["order"]:
                fld["order"] = kind.default_order
            if len(fld["director"]) != m:
                raise InputError(f"field.director = {show(fld['director'])}: must be a list of "
                                 f"{m} expressions on {where}")
            fld["initial"] = []
            return
    elif ("field", "initial") not in given:
        fld["initial"] = list(kind.default_initial[m])
    if len(fld["initial"]) != kind.n_initial(m):
        raise InputError(f"field.initial = {show(fld['initial'])}: field.kind = "
                         f"{show(kind_name)} on {where} needs {kind.initial_description(m)}")


def _mesh_file(s: dict, base: Path | None):
    """surface.file: given, a checked mesh file (run.surfaces.meshcheck: a bounded regular
    text file, one closed connected oriented 2-manifold, ...), surface.geometry_degree and
    surface.refinement that fit it, and, where the surface moves, a smallest angle at t = 0
    above output.min_angle (else the first step would stop as if the flow had degraded it).

    Like every scene check this runs on every rank alike before MPI starts, so a bad file
    stops each rank by itself (no rank waits for another); rank 0's build reuses the copy
    it checked (run.surfaces.meshes.read_msh)."""
    from run.surfaces import meshcheck, meshes
    from run.surfaces.registry import mesh_file_keys
    sf = s["surface"]
    name = sf["file"]
    if not name:
        raise InputError("surface.kind = \"mesh\" needs surface.file (a gmsh .msh file)")
    path = Path(name)
    if not path.is_absolute() and base is not None:
        path = (base / path)
    sf["file"] = str(path)
    p, c = meshes.read_msh(path, s["limits"]["max_mesh_bytes"], name=show(name))
    msg = mesh_file_keys(show(name), sf["geometry_degree"], sf["refinement"], c.shape[1])
    if msg:
        raise InputError(msg)
    angle_bound = s["output"]["min_angle"]
    if s["flow"]["motion"] != "none" and angle_bound > 0:
        # flat subdivisions keep the angles; the first subdivision of curved triangles does not
        q, t = meshes.refine_linear(p, c, 1) if c.shape[1] == 6 and sf["refinement"] else (p, c)
        angle, k = meshcheck.min_angle(q, t[:, :3])
        if angle < angle_bound:
            at = ", ".join(f"{v:.4g}" for v in q[t[k, :3]].mean(axis=0))
            raise InputError(f"mesh file {show(name)}: the mesh is already degenerate at t = 0: "
                             f"its smallest angle is {angle:.3g} degrees (the triangle at "
                             f"({at})), below output.min_angle = {angle_bound:g}, where a "
                             "moving surface stops; remesh it with better shaped triangles, "
                             "or lower output.min_angle")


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
    if SURFACES[s["surface"]["kind"]].flat and s["surface"]["symmetry"] == "y1":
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


def _limits(scene: Scene):
    """What the scene asks for against [limits] (before anything is allocated)."""
    lim = scene.limits
    unknowns = scene.unknowns_per_node * scene.nodes
    if unknowns > lim.max_unknowns:
        what = scene.surface_kind.sized_by(scene.surface)
        raise InputError(
            f"{what} with discretization.degree = "
            f"{scene.discretization.degree} asks for {unknowns:.3g} unknowns "
            f"({scene.cells:.3g} cells), more than limits.max_unknowns = "
            f"{lim.max_unknowns:.3g} (about 9 kB of memory per unknown with the direct "
            "solver); use fewer cells, or raise limits.max_unknowns if the machine can hold it")
    q = scene.discretization.quadrature_degree
    if q > lim.max_quadrature_degree:
        raise InputError(
            f"discretization.quadrature_degree = {q} is above limits.max_quadrature_degree = "
            f"{lim.max_quadrature_degree}: a rule of degree q has about (q/2+1)^2 points per "
            "triangle (the default 2p+2 already integrates to the discretization error); raise "
            "limits.max_quadrature_degree if you really need it")
    n = len(scene.output.times)
    if n > lim.max_snapshots:
        raise InputError(f"output.times has {n} snapshot times, more than "
                         f"limits.max_snapshots = {lim.max_snapshots} (each writes a .vtu "
                         "file); use fewer, or raise limits.max_snapshots")
    t = scene.time
    if not t.adaptive and t.growth == 1.0:
        steps = t.t_end / t.dt
        if steps > lim.max_steps:
            raise InputError(f"time.t_end / time.dt = {steps:.3g} fixed steps, more than "
                             f"limits.max_steps = {lim.max_steps:.3g}; use a larger "
                             "time.dt, adaptive steps, or raise limits.max_steps")


def _linear_solver(scene: Scene):
    """solver.linear against the surface, before anything is built (run.solvers.linear: a
    solver may refuse moving closed surfaces, and says why)."""
    from run.solvers.linear import LINEAR
    name = scene.solver.linear
    solver = LINEAR.get(name)
    if solver is not None and solver.refuses_moving_closed and scene.closed and scene.moving:
        raise InputError(
            f"solver.linear = \"{name}\" is for the flat periodic rectangle or a fixed "
            f"surface (flow.motion = \"none\"), not for a moving surface.kind = "
            f"\"{scene.surface.kind}\": {solver.refuses_moving_closed}; use solver.linear = "
            "\"lu\"")
