"""The keys a scene may have: type, default, meaning and check of each (README, "Scenes").

Every check returns an error text or None; run.scene turns it into one line naming the key.
The ``[limits]`` table bounds what an input may ask for; the bounds are checked before a mesh
is allocated or a form compiled, and a scene may raise them explicitly for a huge run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from forms.fields import KINDS
from forms.flow import MOTIONS
from forms.observers import OBSERVERS
from gauges import FAMILIES
from run.scene.expressions import Expression, ExpressionError
from run.solvers.linear import LINEAR
from run.solvers.schemes import SCHEMES
from run.surfaces import SURFACES

SUPPORTED_DEGREES = (1, 2)
MIN_CELLS = 3  # a periodic direction needs >= 3 cells for the identification to be a mesh
NUM = (int, float)
INT64 = 2 ** 63

# Bounds that hold whatever a scene says (the scene cannot raise them: they protect the
# reading of the scene itself).
MAX_SCENE_BYTES = 1 << 20          # scene and sweep files (the shipped ones are ~2 kB)
MAX_PETSC_ENTRIES = 1000
MAX_STRING = 10_000                # any string value (expressions have their own bound)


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


def _between(lo, hi, what="must be"):
    def check(v):
        return None if lo <= v <= hi else f"{what} in [{lo:g}, {hi:g}]"
    return check


def _one_of(names):
    def check(v):
        return None if v in names else f"must be one of: {', '.join(map(str, names))}"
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


def _size_check(v):
    if not (math.isfinite(v) and 1e-6 <= v <= 1e6):
        return "sizes must be in [1e-06, 1e+06] (rescale the problem: K, omega and t scale)"
    return None


def _degree(v):
    return None if v in SUPPORTED_DEGREES else (
        f"degree {v} is not supported (supported: {', '.join(map(str, SUPPORTED_DEGREES))})")


def _count(lo, hi):
    def check(v):
        return None if lo <= v <= hi else f"must be an integer in [{lo}, {hi}]"
    return check


def _expressions(v):
    """The first unparsable entry of a list of expressions, in words, or None."""
    for i, e in enumerate(v):
        try:
            Expression(e)
        except ExpressionError as err:
            return f"component {i + 1}: {err}"
    return None


def _expr_list(v):
    """A list of expressions; the number of components is checked with the surface kind."""
    if not isinstance(v, list) or not 1 <= len(v) <= 3:
        return "must be a list of expressions, one per Cartesian component"
    return _expressions(v)


def _field_initial(v):
    """Cartesian components: a list of 1-9 expressions, or a matrix (list of rows) of
    2x2 or 3x3 expressions (2-tensor kinds); the number is checked with the field kind."""
    if v == []:        # a Q-tensor given by field.director (a validated scene)
        return None
    if isinstance(v, list) and v and all(isinstance(r, list) for r in v):
        if len(v) not in (2, 3) or any(len(r) != len(v) for r in v):
            return "a matrix of components must be 2x2 or 3x3 (a list of rows)"
        v = [e for r in v for e in r]
    if not isinstance(v, list) or not 1 <= len(v) <= 9:
        return "must be a list of expressions, one per Cartesian component"
    return _expressions(v)


def _director(v):
    if v == []:
        return None
    if not isinstance(v, list) or len(v) not in (2, 3):
        return "must be a list of 2 (flat) or 3 (closed surface) expressions"
    return _expressions(v)


def _expression(v):
    if v == "":
        return None
    try:
        Expression(v)
    except ExpressionError as err:
        return str(err)
    return None


#: field kinds (forms.fields.KINDS) and "none"; the gauges of every tensor order
FIELD_KINDS = list(KINDS) + ["none"]
GAUGE_NAMES = list(dict.fromkeys(n for fam in FAMILIES.values() for n in fam.GAUGES))
TIME_DERIVATIVE_NAMES = list(dict.fromkeys(n for fam in FAMILIES.values()
                                           for n in fam.TIME_DERIVATIVES))


def _triple_positive(v):
    if not isinstance(v, list) or len(v) != 3 or not all(
            isinstance(x, NUM) and not isinstance(x, bool) for x in v):
        return "must be a list of three numbers [a, b, c]"
    if not all(math.isfinite(x) and 1e-3 <= x <= 1e3 for x in v):
        return "semi-axes must be in [1e-3, 1e3]"
    return None


def _torus_radii(v):
    if not isinstance(v, list) or len(v) != 2 or not all(
            isinstance(x, NUM) and not isinstance(x, bool) for x in v):
        return "must be a list of two numbers [R, r]"
    R, r = v
    if not (math.isfinite(R) and math.isfinite(r) and 0 < r < R <= 1e3 and r >= 1e-3):
        return "must be [R, r] with 1e-3 <= r < R <= 1e3 (a ring torus)"
    return None


#: keys that only make sense on the flat periodic rectangle, or only on a closed surface
FLAT_ONLY = {("surface", "size"), ("surface", "cells"), ("surface", "symmetry")}
CURVED_ONLY = {("surface", "radius"), ("surface", "axes"), ("surface", "radii"),
               ("surface", "file"), ("surface", "refinement"), ("surface", "geometry_degree"),
               ("energy", "kappa"), ("energy", "H0"), ("energy", "sigma"),
               ("constraints", "area"), ("constraints", "volume"),
               ("constraints", "stiffness"), ("output", "min_angle")}

SCHEMA: dict[str, dict[str, Key]] = {
    "surface": {
        "kind": Key(str, "periodic-rectangle", "reference surface", _one_of(list(SURFACES))),
        "size": Key(list, [1.0, 1.0], "[Lx, Ly]", _pair(NUM, _size_check)),
        "cells": Key(list, [25, 100], "[nx, ny] cells (nx only draws pictures in 1D)",
                     _pair(int, _cells_check)),
        "symmetry": Key(str, "none", '"y1": y1-invariant, solved on a 1D mesh; "none": 2D',
                        _one_of(["y1", "none"])),
        "displacement": Key(list, ["0", "0"], "initial displacement (expressions, one per "
                            "Cartesian component)", _expr_list),
        "radius": Key(NUM, 1.0, "sphere radius", _between(1e-3, 1e3)),
        "axes": Key(list, [1.0, 1.0, 1.5], "ellipsoid semi-axes [a, b, c]", _triple_positive),
        "radii": Key(list, [2.0, 1.0], "torus radii [R, r], R > r", _torus_radii),
        "file": Key(str, "", "gmsh mesh file (.msh, ASCII 2.2 or 4.1; relative to the scene "
                    "file)"),
        "refinement": Key(int, 3, "mesh level: icosphere subdivisions (10*4^l + 2 vertices), "
                          "torus 6*2^l cells around the tube; for a mesh file (default 0) uniform flat "
                          "subdivisions, no smoother than the file",
                          _count(0, 8)),
        "geometry_degree": Key(int, 1, "reference triangles: 1 flat, 2 curved (P2 nodes on "
                               "the exact surface)", _one_of([1, 2])),
    },
    "field": {
        "kind": Key(str, "vector", "the field: scalar, vector (tangential), tensor (tangential "
                    "2-tensor), qtensor (symmetric trace-free tangential 2-tensor), or none "
                    "(geometric flows)", _one_of(FIELD_KINDS)),
        "initial": Key(list, list(KINDS["vector"].default_initial[2]), "initial field (expressions of the reference "
                       "coordinates, one per Cartesian component: 1 for a scalar, 2/3 for a "
                       "vector, a 2x2/3x3 matrix (list of rows) or its 4/9 entries row by row "
                       "for 2-tensors; projected onto the tangent space (and for qtensor onto "
                       "symmetric trace-free tensors) on the surface)", _field_initial),
        "director": Key(list, [], "qtensor: initial director d (expressions; instead of "
                        "field.initial): Q = S (d (x) d - P/2)", _director),
        "order": Key(str, "", "qtensor: initial scalar order S (an expression; with "
                     "field.director)", _expression),
        "noise": Key(NUM, 0.0, "amplitude of a random perturbation of the initial field (the "
                     "same on any number of ranks)", _nonneg),
        "seed": Key(int, 0, "seed of that perturbation", _count(0, 2 ** 62)),
    },
    "energy": {
        "K": Key(NUM, 0.1, "Frank-Oseen elastic constant (vector), gradient coefficient of "
                 "the Ginzburg-Landau energy (scalar)", _positive),
        "omega": Key(NUM, 0.5, "double-well strength (vector, scalar)", _positive),
        "L": Key(NUM, 0.1, "2-tensors: one-constant elastic constant L/2 |grad_S q|^2",
                 _positive),
        "a": Key(NUM, -1.0, "2-tensors: Landau a/2 tr q^2 (a < 0: nematic, a > 0: isotropic)",
                 lambda v: None if math.isfinite(v) and abs(v) <= 1e6 else
                 "must be a finite number in [-1e6, 1e6]"),
        "c": Key(NUM, 2.0, "2-tensors: Landau c/4 (tr q^2)^2 (c > 0; S^2 = -2a/c)", _positive),
        "kappa": Key(NUM, 0.0, "Helfrich bending rigidity (0: no bending, no curvature "
                     "unknowns)", _nonneg),
        "H0": Key(NUM, 0.0, "spontaneous curvature", lambda v: None if math.isfinite(v) and
                  abs(v) <= 1e3 else "must be a finite number in [-1e3, 1e3]"),
        "sigma": Key(NUM, 0.0, "surface tension (0: none)", _nonneg),
    },
    "flow": {
        "gauge": Key(str, "material", "gauge of surface independence (vector: material, upper, lower, "
                     "jaumann; 2-tensor: material, upper-upper, lower-lower, upper-lower, "
                     "lower-upper, jaumann; scalar: material)", _one_of(GAUGE_NAMES)),
        "time_derivative": Key(str, "", "time derivative (default: the gauge's, i.e. "
                               "consistent)", _one_of([""] + TIME_DERIVATIVE_NAMES)),
        "mobility": Key(NUM, 1.0, "lambda", _positive),
        "motion": Key(str, "full", "surface motion: full (the paper's flow), normal (V along "
                      "the normal only, Nitschke-Reuther-Voigt 2020), none (fixed surface)",
                      _one_of(list(MOTIONS))),
        "check_well_posed": Key(bool, True, "stop an inconsistent pair whose linearized flow is "
                                "ill-posed at the current state (see run/driver/stability.py)"),
        "observer": Key(str, "material", "who the mesh nodes are (forms/observers.py): "
                        "material (material points, the paper's choice), normal (the mesh "
                        "moves with the normal velocity only: a fixed grid on the flat "
                        "rectangle), ale (normal plus a tangential smoothing velocity); the "
                        "field is carried by the relative velocity", _one_of(list(OBSERVERS))),
        "material_points": Key(bool, False, "with flow.observer = normal or ale: carry the "
                               "material displacement f (where the material point now at a "
                               "node started) as a transported field, for f1_range, f2_range "
                               "and the displacement output"),
        "ale_time": Key(NUM, 0.01, "flow.observer = ale: relaxation time t_ale of the "
                        "tangential mesh smoothing P_h h_Y^2 Delta_Y u / t_ale (forms/observers.py)",
                        _between(1e-8, 1e8)),
    },
    "constraints": {
        "area": Key(bool, False, "keep the total area (penalty; drift reported)"),
        "volume": Key(bool, False, "keep the enclosed volume (penalty; drift reported)"),
        "stiffness": Key(NUM, 1e6, "penalty stiffness s: a relative drift d costs s E0 d^2/2 "
                         "(E0 the initial energy)", _between(1.0, 1e12)),
    },
    "time": {
        "t_end": Key(NUM, 10.0, "final time", _positive),
        "dt": Key(NUM, 1e-4, "initial (or fixed) step", _positive),
        "dt_max": Key(NUM, 0.45, "largest step", _positive),
        "dt_min": Key(NUM, 1e-10, "smallest step before the run is stopped", _positive),
        "adaptive": Key(bool, True, "error-based step adaptivity (PETSc TSAdapt basic)"),
        "growth": Key(NUM, 1.0, "without adaptivity: step n+1 = min(growth * step n, dt_max) "
                      "(1: fixed steps; e.g. 1.05 for a prescribed geometric schedule)",
                      _between(1.0, 10.0)),
        "scheme": Key(str, "euler", "time scheme", _one_of(list(SCHEMES))),
        "energy_control": Key(bool, True, "consistent pairs: undo and halve a step that "
                              "raises the energy"),
        "error_control": Key(str, "auto", "blocks the local error estimate measures: \"all\" "
                             "(u, q and the algebraic mu: the stricter control; BDF's first "
                             "step measures u and q), \"differential\" (u and q only) or "
                             "\"auto\" (differential for an observer on a closed surface, whose "
                             "algebraic blocks held the moving sphere's step 100x down, and for "
                             "atol below Newton's absolute tolerance 1e-10, where Newton's "
                             "error in mu would hold the step down; all otherwise)",
                             _one_of(["auto", "all", "differential"])),
        "rtol": Key(NUM, 1e-3, "relative local error tolerance of the adaptivity", _positive),
        "atol": Key(NUM, 1e-3, "absolute local error tolerance of the adaptivity", _positive),
        "steady_tol": Key(NUM, 0.0, "stop at the steady state (summary.json: status "
                          "completed, stop.kind steady) once the dissipation per unit energy "
                          "max(|dE/dt| measured, |dE/dt| predicted) / max(|E|, |E(0)|), a rate "
                          "in 1/time, has stayed below this at every accepted step of the "
                          "latest half of the run [t/2, t], at least 10 steps "
                          "(run/driver/steady.py); 0: off, the run goes to t_end",
                          _nonneg),
        "limit": Key(NUM, 0.0, "wall-clock minutes of stepping after which the run stops as "
                     "a job's time limit would, writing its checkpoint (0: none; continue "
                     "with --restart)", _nonneg),
    },
    "discretization": {
        "degree": Key(int, 1, "Lagrange degree of u, q, mu", _degree),
        "quadrature_degree": Key(int, 0, "quadrature degree (0: 2*degree + 2)", _nonneg),
    },
    "solver": {
        "reuse_preconditioner": Key(int, 0, "refactor the LU preconditioner of GMRES every n "
                                    "Newton iterations (and after failures or large step "
                                    "changes); 1: plain LU every iteration; 0: automatic (1 "
                                    "in 1D, 5 in 2D)", _count(0, 1000)),
        "linear": Key(str, "auto", "the linear solver of the Newton steps (run/solvers/linear.py): "
                      "\"lu\" (GMRES + reused MUMPS LU; plain LU in 1D), \"lu-blr\" (the same "
                      "with MUMPS's block-low-rank compression, cheaper from 1e5 unknowns) or "
                      "\"fieldsplit-amg\" "
                      "(GMRES + Schur fieldsplit of the algebraic and differential blocks with "
                      "algebraic multigrid: O(N) per iteration; robust for a field on a fixed "
                      "surface, and with surface motion only at small steps); auto: "
                      "fieldsplit-amg for a P1 field on the fixed flat rectangle from 3e5 "
                      "unknowns (divided by the number of ranks), else lu-blr in 2D from 1e5 "
                      "unknowns, else lu",
                      _one_of(["auto"] + list(LINEAR))),
        "preconditioner": Key(str, "auto", "what the reused preconditioner is built from: "
                              "\"exact\" (the Jacobian) or \"geometry-frozen\" (the Jacobian with "
                              "the field energy's dependence on the surface frozen: far smaller "
                              "kernels, for the matrix-free operator only); auto: geometry-frozen "
                              "for 2-tensors on moving closed surfaces, exact otherwise",
                              _one_of(["auto", "exact", "geometry-frozen"])),
        "jacobian": Key(str, "auto", "the operator of GMRES: \"assembled\" (the exact Jacobian, "
                        "assembled every Newton iteration) or \"matrix-free\" (finite "
                        "differences of the residual, PETSc MFFD; only the reused preconditioner "
                        "is assembled); auto: assembled on the flat rectangle, matrix-free on "
                        "closed surfaces, whose Jacobian costs about 30 residuals",
                        _one_of(["auto", "assembled", "matrix-free"])),
    },
    "output": {
        "times": Key(list, [0.0, 0.016, 1.0, 10.0], "snapshot times (t_end is always added; "
                     "times beyond t_end are ignored)", _times),
        "vtk": Key(bool, True, "write surface and field for ParaView (.pvd/.vtu)"),
        "plots": Key(bool, True, "write energy.png and field.png"),
        "progress": Key(NUM, 2.0, "seconds between progress lines (0: every step)", _nonneg),
        "tangle_tol": Key(NUM, 1e-3, "stop when the oriented area ratio det(dX/dY) falls to "
                          "this value (1e-3: cells compressed 1000:1; 0: only at an actual "
                          "fold); below 1, the ratio of an undeformed cell",
                          lambda v: None if 0 <= v < 1 else
                          "must be in [0, 1): det(dX/dY) is 1 for an undeformed cell, so a "
                          "value of 1 or more stops every run at t = 0"),
        "min_angle": Key(NUM, 1.0, "closed moving surfaces: stop when the smallest angle of "
                         "the deformed mesh falls below this many degrees (0: never)",
                         lambda v: None if 0 <= v < 60 else "must be in [0, 60) degrees"),
        "checkpoint": Key(bool, True, "write checkpoint.npz (docs/checkpoint.md) at the end, "
                          "when the run stops for a signal, a time limit, a full disk or "
                          "limits.max_steps, and periodically; python3 -m run --restart OUT "
                          "continues from it"),
        "checkpoint_every": Key(int, 1000, "accepted steps between checkpoints (0: not by "
                                "steps)", _count(0, 10 ** 12)),
        "checkpoint_minutes": Key(NUM, 30.0, "wall-clock minutes between checkpoints (0: not "
                                  "by time)", _nonneg),
    },
    "limits": {
        # Memory: the direct factorization needs about 9 kB per unknown, growing faster than
        # linearly (README "Input limits"): a million unknowns is ~10 GB of a 24 GB machine.
        "max_unknowns": Key(int, 1_000_000, "largest number of unknowns (all blocks, all "
                            "components) a scene may ask for", _count(1, 10 ** 12)),
        # The default degree 2p+2 already integrates these rational integrands to the
        # discretization error; a triangle rule of degree q has ~(q/2+1)^2 points.
        "max_quadrature_degree": Key(int, 30, "largest discretization.quadrature_degree",
                                     _count(1, 200)),
        "max_snapshots": Key(int, 1000, "most snapshot times in output.times (each writes "
                             "a .vtu file)", _count(1, 10 ** 7)),
        "max_steps": Key(int, 10_000_000, "most time steps of one run", _count(1, 10 ** 12)),
        # a mesh file is read on every rank before anything starts: ~1M nodes in 64 MB
        "max_mesh_bytes": Key(int, 64 << 20, "largest mesh file (surface.file) in bytes",
                              _count(1, 1 << 40)),
        "max_steps_ahead": Key(int, 100, "adaptive steps: stop as stagnated when the mean step "
                               "of the last 2000, not growing and below time.dt_max / 10, "
                               "puts t_end more than this many times the steps taken so far "
                               "away (run/driver/stagnation.py); 0: never", _count(0, 10 ** 12)),
    },
    "terms": {},  # free-form: [terms.NAME] coefficients of registered energy terms
    "petsc": {},  # free-form: options set under the solver's prefix (e.g. snes_rtol = 1e-8)
}


def type_name(t):
    if t is NUM:
        return "a number"
    return {str: "a string", int: "an integer", bool: "true or false", list: "a list",
            float: "a number"}.get(t, str(t))
