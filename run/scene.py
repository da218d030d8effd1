"""Scenes: TOML files describing one run, validated against a schema.

Every key has a type, a default and a check; an unknown key, a wrong type or a value out of
range is an ``InputError`` naming the key and what is allowed. ``--set key=value`` overrides
any key; the value is parsed as TOML and, where that fails, taken as a plain string.
"""
from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from gauges.vector import GAUGES, TIME_DERIVATIVES
from .errors import InputError
from .expr import Expression, ExpressionError
from .schemes import SCHEMES

SUPPORTED_DEGREES = (1, 2)
MIN_CELLS = 3  # a periodic direction needs >= 3 cells for the identification to be a mesh


@dataclass(frozen=True)
class Key:
    type: Any                      # python type or tuple of types
    default: Any
    help: str
    check: Callable[[Any], str | None] | None = None   # returns an error text or None


def _positive(v):
    return None if v > 0 and math.isfinite(v) else "must be a positive finite number"


def _nonneg(v):
    return None if v >= 0 and math.isfinite(v) else "must be a non-negative finite number"


def _one_of(names):
    def check(v):
        return None if v in names else f"must be one of: {', '.join(names)}"
    return check


def _pair(kind, check=None):
    def f(v):
        if not isinstance(v, list) or len(v) != 2 or not all(
                isinstance(x, kind) and not isinstance(x, bool) for x in v):
            return f"must be a list of two {'integers' if kind is int else 'numbers'}"
        if check:
            for x in v:
                msg = check(x)
                if msg:
                    return msg
        return None
    return f


def _expressions(v):
    if not isinstance(v, list) or len(v) != 2:
        return "must be a list of two expressions (one per Cartesian component)"
    for i, e in enumerate(v):
        try:
            Expression(e)
        except ExpressionError as err:
            return f"component {i + 1}: {err}"
    return None


def _times(v):
    if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                          for x in v):
        return "must be a list of numbers"
    if any(x < 0 or not math.isfinite(x) for x in v):
        return "snapshot times must be finite and >= 0"
    return None


def _cells_check(v):
    if v < MIN_CELLS:
        return (f"must be >= {MIN_CELLS}: the mesh is too coarse for the periodic "
                "identification of opposite sides")
    return None


def _degree(v):
    return None if v in SUPPORTED_DEGREES else (
        f"degree {v} is not supported (supported: {', '.join(map(str, SUPPORTED_DEGREES))})")


NUM = (int, float)

SCHEMA: dict[str, dict[str, Key]] = {
    "surface": {
        "kind": Key(str, "periodic-rectangle", "reference surface",
                    _one_of(["periodic-rectangle"])),
        "size": Key(list, [1.0, 1.0], "[Lx, Ly]", _pair(NUM, _positive)),
        "cells": Key(list, [25, 100], "[nx, ny] cells (nx only draws pictures in 1D)",
                     _pair(int, _cells_check)),
        "symmetry": Key(str, "none", '"y1": y1-invariant, solved on a 1D mesh; "none": 2D',
                        _one_of(["y1", "none"])),
        "displacement": Key(list, ["0", "0"], "initial displacement [f1, f2] (expressions)",
                            _expressions),
    },
    "field": {
        "initial": Key(list, ["1", "0"], "initial field [q1, q2] (expressions)", _expressions),
    },
    "energy": {
        "K": Key(NUM, 0.1, "Frank-Oseen elastic constant", _positive),
        "omega": Key(NUM, 0.5, "double-well strength", _positive),
    },
    "flow": {
        "gauge": Key(str, "material", "gauge of surface independence", _one_of(list(GAUGES))),
        "time_derivative": Key(str, "", "time derivative (default: the gauge's, i.e. "
                               "consistent)", _one_of([""] + list(TIME_DERIVATIVES))),
        "mobility": Key(NUM, 1.0, "lambda", _positive),
        "check_well_posed": Key(bool, True, "stop an inconsistent pair whose linearized flow is "
                                "ill-posed at the current state (see run/stability.py)"),
    },
    "time": {
        "t_end": Key(NUM, 10.0, "final time", _positive),
        "dt": Key(NUM, 1e-4, "initial (or fixed) step", _positive),
        "dt_max": Key(NUM, 0.45, "largest step", _positive),
        "dt_min": Key(NUM, 1e-10, "smallest step before the run is stopped", _positive),
        "adaptive": Key(bool, True, "error-based step adaptivity (PETSc TSAdapt basic)"),
        "growth": Key(NUM, 1.0, "without adaptivity: step n+1 = min(growth * step n, dt_max) "
                      "(1: fixed steps; e.g. 1.05 for a prescribed geometric schedule)",
                      lambda v: None if 1.0 <= v <= 10.0 else "must be in [1, 10]"),
        "scheme": Key(str, "euler", "time scheme", _one_of(list(SCHEMES))),
        "energy_control": Key(bool, True, "consistent pairs: undo and halve a step that "
                              "raises the energy"),
        "rtol": Key(NUM, 1e-3, "relative local error tolerance of the adaptivity", _positive),
        "atol": Key(NUM, 1e-3, "absolute local error tolerance of the adaptivity", _positive),
    },
    "discretization": {
        "degree": Key(int, 1, "Lagrange degree of u, q, mu", _degree),
        "quadrature_degree": Key(int, 0, "quadrature degree (0: 2*degree + 2)", _nonneg),
    },
    "solver": {
        "reuse_preconditioner": Key(int, 0, "refactor the LU preconditioner of GMRES every n "
                                    "Newton iterations (and after failures or large step "
                                    "changes); 1: plain LU every iteration; 0: automatic (1 "
                                    "in 1D, 5 in 2D)",
                                    lambda v: None if 0 <= v <= 1000 else "must be in [0, 1000]"),
    },
    "output": {
        "times": Key(list, [0.0, 0.016, 1.0, 10.0], "snapshot times (t_end is always added; "
                     "times beyond t_end are ignored)", _times),
        "vtk": Key(bool, True, "write surface and field for ParaView (.pvd/.vtu)"),
        "plots": Key(bool, True, "write energy.png and field.png"),
        "progress": Key(NUM, 2.0, "seconds between progress lines (0: every step)", _nonneg),
        "tangle_tol": Key(NUM, 1e-3, "stop when the oriented area ratio det(dX/dY) falls to "
                          "this value (1e-3: cells compressed 1000:1; 0: only at an actual "
                          "fold)", _nonneg),
    },
    "petsc": {},  # free-form: options set under the solver's prefix (e.g. snes_rtol = 1e-8)
}


def _type_name(t):
    if t is NUM:
        return "a number"
    return {str: "a string", int: "an integer", bool: "true or false", list: "a list",
            float: "a number"}.get(t, str(t))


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


def apply_override(data: dict, assignment: str):
    if "=" not in assignment:
        raise InputError(f"--set {assignment!r}: expected key=value, e.g. flow.gauge=upper")
    key, text = assignment.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if len(parts) != 2 or not all(parts):
        raise InputError(f"--set {key!r}: keys look like section.name, e.g. energy.K "
                         f"(sections: {', '.join(SCHEMA)})")
    sec, name = parts
    data.setdefault(sec, {})
    if not isinstance(data[sec], dict):
        raise InputError(f"--set {key!r}: {sec!r} is not a table in the scene")
    data[sec][name] = parse_value(text.strip())


def validate(data: dict) -> dict:
    """Scene with defaults filled in; raises InputError on the first problem."""
    if not isinstance(data, dict):
        raise InputError("a scene is a TOML table")
    out = defaults()
    for sec, table in data.items():
        if sec not in SCHEMA:
            raise InputError(f"unknown scene section [{sec}]{_suggest(sec, SCHEMA)} "
                             f"(sections: {', '.join(SCHEMA)})")
        if not isinstance(table, dict):
            raise InputError(f"[{sec}] must be a table")
        if sec == "petsc":
            for k, v in table.items():
                if not isinstance(v, (str, int, float, bool)):
                    raise InputError(f"petsc.{k}: PETSc option values are strings, numbers or "
                                     "booleans")
            out["petsc"] = dict(table)
            continue
        for k, v in table.items():
            if k not in SCHEMA[sec]:
                raise InputError(f"unknown key '{sec}.{k}'{_suggest(k, SCHEMA[sec])} "
                                 f"(allowed in [{sec}]: {', '.join(SCHEMA[sec])})")
            key = SCHEMA[sec][k]
            if key.type is NUM:
                ok = isinstance(v, NUM) and not isinstance(v, bool)
                if ok:
                    v = float(v)
            else:
                ok = isinstance(v, key.type) and not (key.type is int and isinstance(v, bool))
            if not ok:
                raise InputError(f"{sec}.{k} = {v!r}: must be {_type_name(key.type)} ({key.help})")
            if key.check:
                msg = key.check(v)
                if msg:
                    raise InputError(f"{sec}.{k} = {v!r}: {msg}")
            out[sec][k] = v
    _cross_checks(out)
    return out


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
    if s["surface"]["symmetry"] == "y1":
        for key in ("displacement",):
            for e in s["surface"][key]:
                if "x" in Expression(e).names:
                    raise InputError(f"surface.{key} = {s['surface'][key]!r}: with "
                                     "surface.symmetry = \"y1\" the scene is y1-invariant, so "
                                     "expressions may depend on y only")
        for e in s["field"]["initial"]:
            if "x" in Expression(e).names:
                raise InputError(f"field.initial = {s['field']['initial']!r}: with "
                                 "surface.symmetry = \"y1\" the scene is y1-invariant, so "
                                 "expressions may depend on y only")
    # Snapshot times beyond t_end are dropped (so that --set time.t_end=... just works);
    # the final state is always written.
    o = s["output"]
    o["times"] = sorted(set([x for x in o["times"] if x <= t["t_end"]] + [t["t_end"]]))


def load(path: str | Path, overrides=()) -> dict:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read scene {str(path)!r}: {e.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: malformed TOML: {e}") from None
    for a in overrides:
        apply_override(data, a)
    return validate(data)
