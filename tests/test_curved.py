"""The verification ladder on closed curved surfaces (issue 8).

Geometry (area, enclosed volume, mean-curvature vector, shape operator) converges at stated
orders; mean curvature flow of a sphere follows R(t)^2 = R0^2 - 4 sigma lambda t, convergent in
h and tau; the round sphere is a Helfrich equilibrium up to discretization error with
E_H -> 8 pi kappa; an ellipsoid relaxes with monotone E_H, and with area and volume kept its
reduced volume stays fixed; the residual's Jacobian is exact on curved meshes (Taylor); the
field on a fixed sphere coarsens to two antipodal +1 defects (total charge chi = 2), on a
torus the total charge is 0; only the unknowns a scene calls for are built.

Rates are observed orders log(e_k/e_{k+1}) / log(h_k/h_{k+1}) with the mesh's mean edge length.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc

from forms.auxiliary import MeanCurvatureVector, ProjectedNormal
from forms.geometry import SurfaceGeometry
from run.process import compat
from run import scene as scene_mod
from run.process.errors import InputError
from run.driver.run import Run

QUIET = {"times": [], "vtk": False, "plots": False, "progress": 1e9}


def curved_scene(**sections):
    """A validated closed-surface scene: sections update the defaults (output off)."""
    data = {"output": dict(QUIET)}
    for sec, table in sections.items():
        data.setdefault(sec, {}).update(table)
    return scene_mod.validate(data)


def run(scene, out):
    r = Run(scene, out, echo=lambda *a, **k: None)
    r.execute()
    return r


def scalar(a) -> float:
    return MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(a)), op=MPI.SUM)


def orders(errors, h):
    e, h = np.asarray(errors, float), np.asarray(h, float)
    return np.log(e[:-1] / e[1:]) / np.log(h[:-1] / h[1:])


def build_surface(kind: str, level: int, degree: int, **keys):
    sc = curved_scene(surface={"kind": kind, "refinement": level, "geometry_degree": degree,
                               **keys}, field={"kind": "none"}, energy={"sigma": 1.0})
    return sc.surface_kind.build(MPI.COMM_WORLD, sc.surface)


# -- geometry -------------------------------------------------------------------------------------
def _prolate_area(a, c):
    e = math.sqrt(1 - a * a / (c * c))
    return 2 * math.pi * a * a * (1 + c / (a * e) * math.asin(e))


SHAPES = {  # kind: (keys, levels, exact area, exact volume)
    "sphere": ({"radius": 1.0}, (1, 2, 3), 4 * math.pi, 4 * math.pi / 3),
    "ellipsoid": ({"axes": [1.0, 1.0, 1.6]}, (1, 2, 3), _prolate_area(1.0, 1.6),
                  4 * math.pi * 1.6 / 3),
    "torus": ({"radii": [2.0, 1.0]}, (0, 1, 2), 8 * math.pi ** 2, 4 * math.pi ** 2),
}


@pytest.mark.parametrize("degree,expected", [(1, 2.0), (2, 4.0)])
@pytest.mark.parametrize("kind", list(SHAPES))
def test_area_and_volume_converge(kind, degree, expected):
    """|A_h - A| and |V_h - V| = O(h^{2k}) for geometry degree k (nodes on the exact surface;
    the interpolation error of the surface is O(h^{k+1}), its area and volume superconverge)."""
    keys, levels, A, Vol = SHAPES[kind]
    eA, eV, h = [], [], []
    for lv in levels:
        S = build_surface(kind, lv, degree, **keys)
        geo = SurfaceGeometry(S.mesh, S.chart, None, 2 * degree + 2)
        eA.append(abs(scalar(1.0 * geo.dA) - A) / A)
        eV.append(abs(scalar(geo.vector_integral(geo.X / 3.0)) - Vol) / Vol)
        h.append(S.h)
    assert min(orders(eA, h)) > expected - 0.25, (eA, orders(eA, h))
    assert min(orders(eV, h)) > expected - 0.25, (eV, orders(eV, h))


def _project(V, a, L) -> fem.Function:
    A = fem_petsc.assemble_matrix(compat.compile_form(a))
    A.assemble()
    b = fem_petsc.assemble_vector(compat.compile_form(L))
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    f = fem.Function(V)
    ksp = PETSc.KSP().create(V.mesh.comm)
    ksp.setOperators(A)
    ksp.setType("cg")
    ksp.getPC().setType("jacobi")
    ksp.setTolerances(rtol=1e-13, atol=1e-15)
    ksp.solve(b, compat.petsc_vec(f))
    f.x.scatter_forward()
    return f


def curvature_errors(S, axes, degree):
    """L2 errors of the package's mean-curvature vector H_v = Delta_S X (forms.auxiliary) and
    of its shape operator II_h = -P_h grad_S n_h P_h (forms.geometry) on the ellipsoid
    x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 (a sphere if a = b = c), against the closed forms
    grad_S n = P D P / |D x| (D = diag(2/a^2, ...)), H = tr grad_S n, Delta_S X = -H n."""
    V = compat.function_space(S.mesh, compat.element(S.mesh, "Lagrange", degree, shape=(3,)))
    z, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    geo0 = SurfaceGeometry(S.mesh, S.chart, None, 2 * degree + 4)
    n_h = _project(V, *ProjectedNormal.projection_forms(geo0, z, w))
    H_v = _project(V, *MeanCurvatureVector.projection_forms(geo0, z, w))
    geo = SurfaceGeometry(S.mesh, S.chart, None, 2 * degree + 4, normal_field=n_h)
    x = ufl.SpatialCoordinate(S.mesh)
    D = ufl.as_matrix([[2.0 / a ** 2 if i == j else 0.0 for j, a in enumerate(axes)]
                       for i in range(3)])
    grad_phi = D * x
    length = ufl.sqrt(ufl.dot(grad_phi, grad_phi))
    n = grad_phi / length
    P = ufl.Identity(3) - ufl.outer(n, n)
    B = P * D * P / length                      # grad_S n, symmetric
    H_exact = -ufl.tr(B) * n
    II = geo.shape_operator()                   # = -B in the limit
    eH = math.sqrt(scalar(ufl.inner(H_v - H_exact, H_v - H_exact) * geo.dA))
    eII = math.sqrt(scalar(ufl.inner(II + B, II + B) * geo.dA))
    return eH, eII


@pytest.mark.parametrize("kind,keys,axes", [("sphere", {"radius": 1.0}, (1.0, 1.0, 1.0)),
                                             ("ellipsoid", {"axes": [1.0, 1.0, 1.6]},
                                              (1.0, 1.0, 1.6))])
@pytest.mark.parametrize("degree", [1, 2])
def test_mean_curvature_and_shape_operator_converge(kind, keys, axes, degree):
    """Measured orders in L2 (levels 1-4): H_v, P1 1.0 / P2 2.0; II_h, P2 2.0-2.5, P1 only about
    0.5-0.7 (the gradient of the L2-projected, cellwise-constant normal: the curvature of a
    flat-faceted surface lives on its edges). The extrinsic term K/2|II q|^2 inherits this:
    use geometry and field degree 2 where it matters (README, limitations)."""
    eH, eII, h = [], [], []
    for lv in (1, 2, 3, 4):
        S = build_surface(kind, lv, degree, **keys)
        a, b = curvature_errors(S, axes, degree)
        eH.append(a)
        eII.append(b)
        h.append(S.h)
    rH, rII = orders(eH, h), orders(eII, h)
    if degree == 1:
        assert min(rH[1:]) > 0.9 and rH[0] > 0.75, (eH, rH)
        assert min(rII[1:]) > 0.45 and eII[-1] < 0.2, (eII, rII)   # slow but converging
    else:
        assert min(rH) > 1.85, (eH, rH)
        assert min(rII) > 1.9, (eII, rII)


# -- mean curvature flow --------------------------------------------------------------------------
def mcf_area_ratio(level, dt, scheme, out):
    """A(0.2)/A(0) of the unit sphere under surface tension sigma = 1 (lambda = 1); exact:
    R(t)^2/R0^2 = 1 - 4 t = 0.2."""
    sc = curved_scene(surface={"kind": "sphere", "refinement": level}, field={"kind": "none"},
                      energy={"sigma": 1.0},
                      time={"t_end": 0.2, "dt": dt, "adaptive": False, "scheme": scheme})
    rows = run(sc, out).log.rows
    assert rows[-1]["t"] == pytest.approx(0.2)
    # a sphere stays a sphere: its reduced volume (that of the faceted sphere, 0.977 at
    # level 1) does not change
    assert abs(rows[-1]["reduced_volume"] - rows[0]["reduced_volume"]) < 2e-3, \
        (rows[0]["reduced_volume"], rows[-1]["reduced_volume"])
    return rows[-1]["area"] / rows[0]["area"]


def test_mean_curvature_flow_converges_in_h(shared_tmp):
    """BDF2 with tau = 1e-3 (time error ~1e-5): |A/A0 - 0.2| = 0.077, 0.020, 0.0063 at levels
    1, 2, 3 (observed order 1.9 then 1.7 in h: the area ratio feels H^2 = 4/R^2 of the
    faceted sphere, O(h^2))."""
    err, h = [], []
    for lv in (1, 2, 3):
        err.append(abs(mcf_area_ratio(lv, 1e-3, "bdf2", shared_tmp / f"h{lv}") - 0.2))
        h.append(build_surface("sphere", lv, 1, radius=1.0).h)
    assert err[-1] < 0.01, err
    assert min(orders(err, h)) > 1.5, (err, orders(err, h))


def test_mean_curvature_flow_converges_in_tau(shared_tmp):
    """Implicit Euler at level 2: successive differences of A(0.2)/A0 for tau = 4e-3, 2e-3,
    1e-3, 5e-4 halve (first order, self-convergence at fixed h)."""
    r = [mcf_area_ratio(2, dt, "euler", shared_tmp / f"t{k}")
         for k, dt in enumerate((4e-3, 2e-3, 1e-3, 5e-4))]
    d = np.abs(np.diff(r))
    ratios = np.log2(d[:-1] / d[1:])
    assert min(ratios) > 0.85 and max(ratios) < 1.2, (r, ratios)


# -- Helfrich ----------------------------------------------------------------------------------------
def test_round_sphere_is_a_helfrich_equilibrium(shared_tmp):
    """E_H(sphere) -> 8 pi kappa at O(h^2), and the sphere stays round: the flow only relaxes
    the faceted sphere to the nearby discrete equilibrium, whose distance from a round sphere
    (largest deviation of |X| from its mean) goes to zero (measured 0.011, 0.0047, 0.0017 at
    levels 1-3). At t = 0 the L2 representative of dE/dX of the faceted sphere is grid-scale
    (its norm grows like h^-2), so |V| itself is not a useful measure at the start; it decays
    within a few implicit steps (t ~ h^4)."""
    kappa = 1.0
    eE0, eE, dev, h = [], [], [], []
    for lv in (1, 2, 3):
        sc = curved_scene(surface={"kind": "sphere", "refinement": lv}, field={"kind": "none"},
                          energy={"kappa": kappa}, time={"t_end": 0.1, "dt": 1e-4, "dt_max": 0.02})
        r = run(sc, shared_tmp / f"s{lv}")
        rows = r.log.rows
        E = np.array([row["energy"] for row in rows])
        assert np.all(np.diff(E) <= 1e-12 * E[0])
        eE0.append(abs(E[0] - 8 * math.pi * kappa) / (8 * math.pi * kappa))
        eE.append(abs(E[-1] - 8 * math.pi * kappa) / (8 * math.pi * kappa))
        p = r.problem
        X = p.Vc.tabulate_dof_coordinates()[:, :3] + p.block("u")
        rad = np.linalg.norm(X, axis=1)
        mean = r.comm.allreduce(float(rad.sum()), op=MPI.SUM) / r.comm.allreduce(
            rad.size, op=MPI.SUM)
        dev.append(r.comm.allreduce(float(np.abs(rad - mean).max()), op=MPI.MAX))
        h.append(p.surface.h)
        assert rows[-1]["dissipation"] < 1e-3 * rows[1]["dissipation"]
    assert eE0[-1] < 2e-3 and min(orders(eE0, h)) > 1.7, (eE0, orders(eE0, h))
    assert eE[-1] < 1.2e-3 and min(orders(eE, h)) > 1.7, (eE, orders(eE, h))
    assert dev[-1] < 2.5e-3 and min(orders(dev, h)) > 1.1, (dev, orders(dev, h))


def test_ellipsoid_relaxes_monotonically_towards_the_sphere(shared_tmp):
    sc = curved_scene(surface={"kind": "ellipsoid", "axes": [1.0, 1.0, 1.6], "refinement": 2},
                      field={"kind": "none"}, energy={"kappa": 1.0},
                      time={"t_end": 1.0, "dt": 1e-4, "dt_max": 0.05})
    rows = run(sc, shared_tmp / "e").log.rows
    E = np.array([r["energy"] for r in rows])
    assert len(E) > 10 and np.all(np.diff(E) <= 1e-12 * E[0]), np.diff(E).max()
    target = 8 * math.pi
    assert E[0] - target > 2.0                        # it starts well away from the sphere
    assert E[-1] - target < 0.1 * (E[0] - target)     # and ends close to 8 pi (h-error ~0.2 %)
    assert rows[-1]["reduced_volume"] > 0.99 > rows[0]["reduced_volume"]


def test_area_and_volume_constraints_keep_the_reduced_volume(shared_tmp):
    """With the penalties (stiffness 1e6) area and volume drift by ~1e-6 and the reduced volume
    of the ellipsoid stays where it started, while the energy still decreases."""
    sc = curved_scene(surface={"kind": "ellipsoid", "axes": [1.0, 1.0, 1.6], "refinement": 2},
                      field={"kind": "none"}, energy={"kappa": 1.0},
                      constraints={"area": True, "volume": True},
                      flow={"motion": "normal"},
                      time={"t_end": 0.5, "dt": 1e-4, "dt_max": 0.05})
    rows = run(sc, shared_tmp / "c").log.rows
    v0 = rows[0]["reduced_volume"]
    assert max(abs(r["reduced_volume"] - v0) for r in rows) < 1e-4 * v0
    assert max(abs(r["area_drift"]) for r in rows) < 1e-5
    assert max(abs(r["volume_drift"]) for r in rows) < 1e-5
    E = [r["energy"] for r in rows]
    assert E[-1] < E[0] and np.all(np.diff(E) <= 1e-12 * E[0])
    # without the constraints the same flow changes the reduced volume
    free = curved_scene(surface={"kind": "ellipsoid", "axes": [1.0, 1.0, 1.6],
                                 "refinement": 2},
                        field={"kind": "none"}, energy={"kappa": 1.0}, flow={"motion": "normal"},
                        time={"t_end": 0.5, "dt": 1e-4, "dt_max": 0.05})
    rows_free = run(free, shared_tmp / "f").log.rows
    assert abs(rows_free[-1]["reduced_volume"] - v0) > 100 * max(
        abs(r["reduced_volume"] - v0) for r in rows)


# -- only the unknowns a scene calls for -----------------------------------------------------------
@pytest.mark.parametrize("sections,blocks", [
    ({"flow": {"motion": "none"}}, ["q", "mu"]),
    ({}, ["u", "q", "mu", "nh", "Ln"]),
    ({"energy": {"kappa": 1.0}}, ["u", "q", "mu", "nh", "Ln", "H"]),
    ({"field": {"kind": "none"}, "energy": {"K": 0.5, "kappa": 1.0}}, None),
    ({"field": {"kind": "none"}, "energy": {"kappa": 1.0}}, ["u", "H"]),
    ({"field": {"kind": "none"}, "energy": {"sigma": 1.0}}, ["u"]),
], ids=["fixed-surface", "moving-no-bending", "bending", "no-field-with-K", "willmore", "mcf"])
def test_only_the_unknowns_a_scene_calls_for(sections, blocks):
    base = {"surface": {"kind": "sphere", "refinement": 1}}
    base.update(sections)
    if blocks is None:
        with pytest.raises(InputError, match="needs a field"):
            curved_scene(**base)
        return
    sc = curved_scene(**base)
    model = sc.model()
    assert [b[0] for b in model.block_list()] == blocks
    assert sc.unknowns_per_node == 3 * len(blocks)


# -- bad curved inputs ------------------------------------------------------------------------------
@pytest.mark.parametrize("sections,words", [
    ({"surface": {"kind": "sphere", "cells": [4, 4]}}, "only applies to the flat"),
    ({"surface": {"kind": "torus", "radius": 2.0}}, "belongs to surface.kind = \"sphere\""),
    ({"surface": {"kind": "torus", "radii": [1.0, 2.0]}}, "ring torus"),
    ({"surface": {"kind": "sphere", "geometry_degree": 3}}, "geometry_degree"),
    ({"surface": {"kind": "sphere"}, "energy": {"kappa": 1.0}, "flow": {"motion": "none"}},
     "no effect on a fixed surface"),
    ({"surface": {"kind": "sphere"}, "energy": {"H0": 1.0}}, "needs a bending rigidity"),
    ({"surface": {"kind": "sphere"}, "constraints": {"stiffness": 10.0}}, "neither"),
    ({"surface": {"kind": "sphere"}, "field": {"initial": ["1", "0"]}}, "three expressions"),
    ({"energy": {"kappa": 1.0}}, "only applies to a closed surface"),
    ({"flow": {"motion": "normal"}}, "no normal motion"),
    ({"surface": {"kind": "mesh"}}, "surface.file"),
], ids=["cells-on-sphere", "radius-on-torus", "torus-radii", "geometry-degree",
        "kappa-fixed", "H0-without-kappa", "stiffness-alone", "two-components",
        "kappa-flat", "normal-flat", "mesh-without-file"])
def test_bad_curved_inputs_are_named(sections, words):
    with pytest.raises(InputError, match=None) as e:
        curved_scene(**sections)
    assert words in str(e.value), str(e.value)


# -- Taylor: the residual against the Jacobian TS uses, on curved meshes ----------------------------
TAYLOR_CASES = {
    # every energy term, spontaneous curvature, both constraints, full motion
    "full-all-terms": {"energy": {"K": 0.1, "omega": 1.0, "kappa": 0.1, "H0": 0.5,
                                  "sigma": 0.2},
                       "flow": {"gauge": "jaumann"},
                       "constraints": {"area": True, "volume": True}},
    # normal motion, an inconsistent pair (its (Phi - Psi)[V] q terms)
    "normal-material-upper": {"energy": {"kappa": 0.1},
                              "flow": {"motion": "normal", "gauge": "material",
                                       "time_derivative": "upper"}},
    # fixed surface, the field alone
    "fixed-lower": {"flow": {"motion": "none", "gauge": "lower"}},
}


@pytest.mark.mpi
@pytest.mark.parametrize("case", list(TAYLOR_CASES))
def test_residual_jacobian_taylor_curved(case):
    """F(y + h d, ydot + shift h d) - F(y, ydot) - h J d = O(h^2) with J the assembled
    Jacobian of the TS callback (block rows on curved meshes, the constraints' rank-one part
    through the shell), at a generic state: a deformed sphere, a noisy field, a random ydot."""
    sections = {"surface": {"kind": "sphere", "refinement": 1,
                            "displacement": ["0.1*x*y", "0.05*z", "-0.08*x*x"]},
                "field": {"initial": ["1", "0", "0.8*x"], "noise": 0.3, "seed": 2},
                "solver": {"jacobian": "assembled"}}
    for sec, table in TAYLOR_CASES[case].items():
        sections.setdefault(sec, {}).update(table)
    from run.problem import build_problem, set_initial_state
    from run.solvers.schemes import SCHEMES
    from run.solvers.stepper import TimeStepper
    sc = curved_scene(**sections)
    p = build_problem(sc)
    set_initial_state(p, sc)
    tm = sc.time
    st = TimeStepper(p, SCHEMES[tm.scheme], tm.dt, tm.adaptive, tm.rtol, tm.atol, tm.dt_min,
                     tm.dt_max, matrix_free=False)
    rng = np.random.default_rng(5 + MPI.COMM_WORLD.rank)
    x = st.x.copy()
    compat.petsc_vec(p.y).copy(x)
    xdot = x.duplicate()
    xdot.setArray(0.3 * rng.standard_normal(xdot.getLocalSize()))
    d = x.duplicate()
    d.setArray(rng.standard_normal(d.getLocalSize()))
    for v in (xdot, d):
        v.assemble()
    shift = 7.0
    J = st.shell if st.rank_one is not None else st.J_mat
    st._ijacobian(st.ts, 0.0, x, xdot, shift, J, st.P_mat if st.reuse > 1 else st.J_mat)
    Jd = x.duplicate()
    J.mult(d, Jd)
    F = x.duplicate()

    def residual(h):
        xh, xdh = x.copy(), xdot.copy()
        xh.axpy(h, d)
        xdh.axpy(shift * h, d)
        st._ifunction(st.ts, 0.0, xh, xdh, F)
        return F.copy()

    F0 = residual(0.0)
    assert np.isfinite(F0.norm())
    second, first = [], []
    for h in [1e-3 / 2 ** k for k in range(4)]:
        rh = residual(h)
        rh.axpy(-1.0, F0)
        first.append(rh.norm())
        rh.axpy(-h, Jd)
        second.append(rh.norm())
    st.release_options()     # what a run does at its end (no options left in the database)
    assert min(np.log2(np.array(second[:-1]) / second[1:])) > 1.9, second
    assert np.log2(first[0] / first[-1]) / 3 == pytest.approx(1.0, abs=0.1)   # a real O(h)


# -- the energy law on a moving curved surface ---------------------------------------------------
from gauges.vector import GAUGES, TIME_DERIVATIVES  # noqa: E402

CURVED_PAIRS = [(g, t) for g in GAUGES for t in TIME_DERIVATIVES]


def moving_sphere(gauge, td, **time):
    """The FO energy (with its extrinsic part) and the double well on a unit sphere that moves
    in every direction (no bending: the field's stresses drive normal and tangential motion)."""
    return curved_scene(surface={"kind": "sphere", "refinement": 1},
                        field={"initial": ["1", "0", "0.8*x"]},
                        energy={"K": 0.1, "omega": 1.0},
                        flow={"gauge": gauge, "time_derivative": td,
                              "check_well_posed": False},
                        time=time)


def rate_mismatch(rows):
    m = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:])
    return m / max(abs(r["rate_predicted"]) for r in rows)


@pytest.mark.parametrize("gauge,td", CURVED_PAIRS)
def test_energy_law_all_pairs_on_a_moving_sphere(gauge, td, shared_tmp):
    """(E_n - E_{n-1})/tau -> -lambda ||grad E||^2 + <mu, (Phi - Psi)[V] q> + the tangency
    term, at first order in tau (implicit Euler), for all 16 pairs; the extra rate is exactly
    zero for the consistent pairs and a real part of the rate for the others."""
    ms, extra = [], []
    for k, dt in enumerate((4e-4, 2e-4, 1e-4)):
        sc = moving_sphere(gauge, td, t_end=2e-3, dt=dt, adaptive=False)
        rows = run(sc, shared_tmp / f"r{k}").log.rows
        assert rows[-1]["t"] == pytest.approx(2e-3)
        ms.append(rate_mismatch(rows))
        extra.append(max(abs(r["gauge_rate"]) / r["dissipation"] for r in rows))
    if gauge == td:
        assert max(extra) == 0.0
    else:
        assert min(extra) > 1e-4, extra
    assert ms[-1] < 0.05, ms
    r = np.log2(np.array(ms[:-1]) / ms[1:])
    assert min(r) > 0.8, (ms, r)


@pytest.mark.parametrize("gauge", list(GAUGES))
def test_consistent_pairs_dissipate_on_a_moving_sphere(gauge, shared_tmp):
    rows = run(moving_sphere(gauge, gauge, t_end=1.0, dt=1e-3, dt_max=0.1),
               shared_tmp / "m").log.rows
    E = np.array([r["energy"] for r in rows])
    assert len(E) > 10 and np.all(np.diff(E) <= 1e-12 * E[0]), np.diff(E).max()
    assert all(r["dissipation"] > 0 for r in rows[:-1])
    assert E[-1] < E[0]


# -- defects ----------------------------------------------------------------------------------------
def test_defects_of_a_known_field_are_found_where_they_are():
    """q = P d (d a fixed direction) vanishes exactly at +-d with index +1 each; on a torus
    the total index of any field is 0 (Poincare-Hopf)."""
    from run.output import defects
    from run.surfaces import meshes
    p, c = meshes.sphere(1.0, 3, 1)
    n = p / np.linalg.norm(p, axis=1)[:, None]
    rng = np.random.default_rng(3)
    for _ in range(3):
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        found = defects.find(p, c, d - (n @ d)[:, None] * n)
        assert sorted(x["charge"] for x in found) == [1, 1]
        for x in found:
            v = np.array([x["x"], x["y"], x["z"]])
            assert np.degrees(np.arccos(min(1.0, abs(v @ d) / np.linalg.norm(v)))) < 0.1
    p, c = meshes.torus(2.0, 1.0, 48, 24, 1)
    fn = np.cross(p[c[:, 1]] - p[c[:, 0]], p[c[:, 2]] - p[c[:, 0]])
    N = np.zeros_like(p)
    for k in range(3):
        np.add.at(N, c[:, k], fn)
    N /= np.linalg.norm(N, axis=1)[:, None]
    for _ in range(3):
        d = rng.standard_normal(3)
        q = d - (N @ d)[:, None] * N
        found = defects.find(p, c, q)
        assert len(found) >= 2 and sum(x["charge"] for x in found) == 0


def test_field_on_a_fixed_sphere_coarsens_to_two_antipodal_defects(tmp_path):
    """run/scenes/sphere_fo_fixed.toml to t = 10: 20 defects at t = 0 (noise), total charge
    2 = chi(S^2) at every snapshot, two +1 defects at the end, 178.7 degrees apart (measured;
    the repulsion of two +1 defects vanishes as they approach antipodes, so the last degrees
    are slow)."""
    from conftest import ROOT
    sc = scene_mod.load(ROOT / "run/scenes/sphere_fo_fixed.toml",
                        ["output.vtk=false", "output.plots=false", "time.t_end=10.0",
                         "time.dt_max=2.0", "output.times=[0.0, 0.5, 5.0, 10.0]"])
    r = run(sc, tmp_path / "f")
    summary = r.snapshots.defects
    if r.comm.rank != 0:
        return
    assert [s["total_charge"] for s in summary] == [2, 2, 2, 2]
    assert summary[0]["count"] > 10
    assert summary[-1]["by_charge"] == {"+1": 2}
    last = [d for d in r.snapshots.states[-1]["defects"]]
    a, b = (np.array([d["x"], d["y"], d["z"]]) for d in last)
    angle = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert angle > 177.0, angle
    E = [row["energy"] for row in r.log.rows]
    assert np.all(np.diff(E) <= 1e-12 * E[0])


def test_total_charge_on_a_torus_is_zero(tmp_path):
    sc = curved_scene(surface={"kind": "torus", "radii": [2.0, 1.0], "refinement": 1},
                      field={"initial": ["-0.1*y/sqrt(x*x + y*y)", "0.1*x/sqrt(x*x + y*y)", "0"],
                             "noise": 0.8, "seed": 4},
                      energy={"K": 0.1, "omega": 1.0}, flow={"motion": "none"},
                      time={"t_end": 0.5, "dt": 1e-3, "dt_max": 0.1},
                      output={"times": [0.0, 0.05, 0.5]})
    r = run(sc, tmp_path / "t")
    if r.comm.rank != 0:
        return
    summary = r.snapshots.defects
    assert summary[0]["count"] >= 2                 # the noise made defects
    assert all(s["total_charge"] == 0 for s in summary), summary


# -- the field stays tangential -------------------------------------------------------------------
def test_tangential_defect_converges_under_refinement(tmp_path):
    """q is kept in the tangent space of the continuous normal n_h (the (q . dn_h/dt) n_h term
    and P_h^2 mu); its normal component against the exact (cell) normal of the moving
    surface, ||q . n|| / ||q|| after the FO-Helfrich flow to t = 0.05, goes to zero with h."""
    defect, h = [], []
    for lv in (1, 2, 3):
        sc = curved_scene(surface={"kind": "sphere", "refinement": lv},
                          field={"initial": ["1", "0", "0.8*x"]},
                          energy={"K": 0.1, "omega": 1.0, "kappa": 0.1},
                          flow={"gauge": "jaumann"},
                          time={"t_end": 0.05, "dt": 1e-3, "dt_max": 0.01})
        r = run(sc, tmp_path / f"q{lv}")
        p = r.problem
        q = p.flow.parts["q"]
        qn = math.sqrt(scalar(ufl.dot(q, p.geo.n) ** 2 * p.geo.dA))
        qq = math.sqrt(scalar(ufl.dot(q, q) * p.geo.dA))
        defect.append(qn / qq)
        h.append(p.surface.h)
    assert defect[-1] < 0.04 and min(orders(defect, h)) > 0.9, (defect, orders(defect, h))


# -- serial and 2 ranks -------------------------------------------------------------------------------
SERIAL_VS_MPI = """
[surface]
kind = "sphere"
refinement = 2
[field]
initial = ["1", "0", "0.8*x"]
noise = 0.2
seed = 7
[energy]
K = 0.1
omega = 1.0
kappa = 0.1
[flow]
gauge = "jaumann"
[constraints]
area = true
[time]
t_end = 0.006
dt = 1e-3
adaptive = false
[output]
times = [0.0, 0.006]
plots = false
"""


def test_serial_equals_two_ranks_on_a_sphere(tmp_path):
    """The FO-Helfrich sphere with an area constraint, 6 equal steps, through the command line
    serially and under mpirun -n 2: the same energies per step (matrix-free Newton to 1e-9:
    agreement to 1e-8 relative) and the same defects."""
    import test_faults as tf
    (tmp_path / "cwd").mkdir()
    (tmp_path / "cwd" / "s.toml").write_text(SERIAL_VS_MPI)
    one = tf.run(tmp_path, ["s.toml"], out="one", timeout=900)
    two = tf.run(tmp_path, ["s.toml"], out="two", nproc=2, timeout=900)
    assert one.code == 0 and two.code == 0, (one.err, two.err)
    r1, r2 = one.rows("one"), two.rows("two")
    assert len(r1) == len(r2) == 7
    for a, b in zip(r1, r2):
        for k in ("energy", "E_frank_oseen", "E_helfrich", "area", "volume", "dissipation"):
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-8, abs=1e-12), (k, a, b)
    d1 = (tmp_path / "cwd" / "one" / "defects.csv").read_text().splitlines()
    d2 = (tmp_path / "cwd" / "two" / "defects.csv").read_text().splitlines()
    assert len(d1) == len(d2) > 1
    for a, b in zip(d1[1:], d2[1:]):
        va, vb = np.array(a.split(","), float), np.array(b.split(","), float)
        assert np.allclose(va[:5], vb[:5], rtol=0, atol=1e-6), (a, b)


# -- the UFL-derived shape variation against the paper's closed form --------------------------------
@pytest.mark.parametrize("degree,normal_rate,tangential_rate", [(1, 1.8, 2.2), (2, 3.5, 3.3)])
def test_helfrich_variation_matches_f_H_on_a_torus(degree, normal_rate, tangential_rate):
    r"""dE_H/dX[W] = -\int f_H n . W dA with f_H = -kappa(Delta H + H (H^2 - 4 K)/2) of eq.
    FOModel (V = ... + f_H n). The paper's H has the opposite sign of ours (H = k1 + k2 > 0 on
    a sphere with the outward normal, H = -H_v . n), and f_H is odd in H, so in our convention
    dE_H/dX[phi n] = kappa \int (-Delta H - H (H^2 - 4 K)/2) phi dA: the package's variation (from
    ufl.derivative of the Helfrich Lagrangian with the mixed H_v, the velocity functional of
    the flow) against the closed form on the ring torus R = 2, r = 1, where
    H = 1/r + c/(R + r c), K = c/(r (R + r c)), Delta_S H = -R (R c + r)/(r^2 (R + r c)^3)
    with c = cos(tube angle). For W = phi n the relative error, for a tangential W (not a
    symmetry) the value relative to the normal one, go to zero; measured P1: 0.29, 0.063,
    0.015 and 7e-3, 1e-3, 2e-4; P2: 3e-3, 2e-4, 1.7e-5 and 7e-4, 6e-5, 4e-6."""
    from run.problem import build_problem, set_initial_state
    R, r = 2.0, 1.0
    a = np.array([0.3, 0.5, 0.8])
    err_n, err_t, h = [], [], []
    for lv in (0, 1, 2):
        sc = curved_scene(surface={"kind": "torus", "radii": [R, r], "refinement": lv,
                                   "geometry_degree": degree},
                          field={"kind": "none"}, energy={"kappa": 1.0},
                          discretization={"degree": degree})
        p = build_problem(sc)
        set_initial_state(p, sc)
        b = fem_petsc.assemble_vector(p.forms["L_V"])     # -lambda dE/dX[w], lambda = 1
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        x = ufl.SpatialCoordinate(p.mesh)
        rho = ufl.sqrt(x[0] ** 2 + x[1] ** 2)
        c = (rho - R) / r
        H = 1 / r + c / (R + r * c)
        K = c / (r * (R + r * c))
        lap_H = -R * (R * c + r) / (r ** 2 * (R + r * c) ** 3)
        density = -lap_H - 0.5 * H * (H ** 2 - 4 * K)     # -f_H/kappa in the paper's sign of H
        phi_ufl = 1 + 0.5 * x[0] * x[2] / R
        exact = scalar(density * phi_ufl * p.geo.dA)
        P = p.Vc.tabulate_dof_coordinates()[:, :3]
        rho_n = np.hypot(P[:, 0], P[:, 1])
        er = np.column_stack([P[:, 0] / rho_n, P[:, 1] / rho_n, 0 * rho_n])
        n = ((rho_n - R) / r)[:, None] * er + (P[:, 2] / r)[:, None] * np.array([0, 0, 1.0])
        phi = 1 + 0.5 * P[:, 0] * P[:, 2] / R
        W = fem.Function(p.Vc)
        values = []
        for Wv in (phi[:, None] * n, phi[:, None] * (a - (n @ a)[:, None] * n)):
            W.x.array[:] = Wv.reshape(-1)
            W.x.scatter_forward()
            values.append(-b.dot(compat.petsc_vec(W)))
        err_n.append(abs(values[0] - exact) / abs(exact))
        err_t.append(abs(values[1]) / abs(exact))
        h.append(p.surface.h)
    assert min(orders(err_n, h)) > normal_rate, (err_n, orders(err_n, h))
    assert min(orders(err_t, h)) > tangential_rate, (err_t, orders(err_t, h))


# -- Taylor tests of every energy term on a curved surface -----------------------------------------
@pytest.mark.parametrize("block", ["u", "q", "nh", "H"])
@pytest.mark.parametrize("term", ["frank_oseen", "extrinsic", "double_well", "helfrich",
                                  "helfrich-H0", "surface_tension"])
def test_energy_term_taylor_curved(term, block):
    """|E(f + h d) - E(f) - h dE[d]| = O(h^2) for every term, in the displacement u, the field
    q, the normal field n_h and the mean-curvature vector H_v, on a deformed icosphere at a
    generic state (a term that does not depend on a block has dE = 0 and E unchanged)."""
    from forms.energies import TERMS
    name = term.split("-")[0]
    cls = TERMS[name]
    kw = {cls.coefficients[0]: 0.7}
    if term == "helfrich-H0":
        kw["H0"] = 0.4
    S = build_surface("sphere", 1, 1, radius=1.0)
    V = compat.function_space(S.mesh, compat.element(S.mesh, "Lagrange", 1, shape=(3,)))
    P = V.tabulate_dof_coordinates()[:, :3]
    f = {k: fem.Function(V) for k in ("u", "q", "nh", "H")}
    rng = np.random.default_rng(11)
    f["u"].x.array[:] = (0.05 * np.column_stack([P[:, 0] * P[:, 1], P[:, 2], -P[:, 0] ** 2])
                         ).reshape(-1)
    nrm = P / np.linalg.norm(P, axis=1)[:, None]
    f["nh"].x.array[:] = (nrm * (1 + 0.02 * P[:, [0]])).reshape(-1)
    f["q"].x.array[:] = (np.column_stack([1 + 0 * P[:, 0], 0.3 * P[:, 2], 0.8 * P[:, 0]])
                         + 0.2 * rng.standard_normal(P.shape)).reshape(-1)
    f["H"].x.array[:] = (-2 * nrm + 0.1 * rng.standard_normal(P.shape)).reshape(-1)
    d = fem.Function(V)
    d.x.array[:] = rng.standard_normal(d.x.array.size)
    for g in list(f.values()) + [d]:
        g.x.scatter_forward()
    geo = SurfaceGeometry(S.mesh, S.chart, f["u"], 4, normal_field=f["nh"],
                          mean_curvature=f["H"])
    E_form = cls(**kw).form(geo, f["q"])
    dE = scalar(ufl.derivative(E_form, f[block], d))
    E0 = scalar(E_form)
    base = f[block].x.array.copy()
    rem = []
    for hh in [2e-3 / 2 ** k for k in range(4)]:
        f[block].x.array[:] = base + hh * d.x.array
        rem.append(abs(scalar(E_form) - E0 - hh * dE))
    f[block].x.array[:] = base
    if max(rem) < 1e-12 * max(abs(E0), 1.0):
        return   # affine in this block (or independent of it): the expansion is exact
    assert min(np.log2(np.array(rem[:-1]) / rem[1:])) > 1.9, rem


DEGENERATING = """
[surface]
kind = "sphere"
refinement = 2
[field]
initial = ["-y", "x", "0"]
noise = 0.5
seed = 1
[energy]
K = 0.1
omega = 1.0
[time]
t_end = 1.0
dt = 1e-4
dt_max = 0.05
[output]
times = []
plots = false
min_angle = 25.0
"""


def test_a_degenerating_lagrangian_mesh_stops_cleanly(tmp_path):
    """A random field on a deforming sphere drags the total-Lagrangian mesh tangentially
    (grid-scale Ericksen stresses); the run stops with the time, the place and the smallest
    angle, exit 3, every accepted step in energy.csv and the last state written."""
    import test_faults as tf
    (tmp_path / "cwd").mkdir()
    (tmp_path / "cwd" / "s.toml").write_text(DEGENERATING)
    r = tf.run(tmp_path, ["s.toml"], timeout=600)
    assert r.code == 3, r.err
    line = [x for x in r.err.splitlines() if x.startswith("gaugeflow: stopped")]
    assert len(line) == 1 and "smallest angle fell to" in line[0] and "near the reference " \
        "point" in line[0] and "Traceback" not in r.err, r.err
    s = r.summary()
    assert s["status"] == "stopped" and s["stop"]["kind"] == "degenerate-mesh"
    rows = r.rows()
    # the step that degenerated is not accepted: the last row (and surface_last.vtu) is the
    # last state that still had every angle above the bound
    assert float(rows[-1]["t"]) < s["stop"]["t"] and len(rows) > 3
    assert float(rows[0]["min_angle_deg"]) > float(rows[-1]["min_angle_deg"]) >= 25
    assert (r.cwd / "out" / "surface_last.vtu").exists()


# -- the FO energy: the tangential part of the variation against eq. FOModel_tangential -----------
def _gauge_stress(gauge, mu, q):
    """The paper's table tab:gauge_stress (first row), written out here independently of
    gauges/vector.py: 0, mu (x) q, -q (x) mu, mu ^ q = (mu (x) q - q (x) mu)/2."""
    return {"material": None, "upper": ufl.outer(mu, q), "lower": -ufl.outer(q, mu),
            "jaumann": 0.5 * (ufl.outer(mu, q) - ufl.outer(q, mu))}[gauge]


@pytest.mark.parametrize("kind,degree,gauge,rate", [
    ("sphere", 2, "material", 3.5), ("sphere", 2, "upper", 3.5), ("sphere", 2, "lower", 3.5),
    ("sphere", 2, "jaumann", 3.5), ("sphere", 1, "material", 1.8),
    ("ellipsoid", 1, "material", 1.3)])
def test_fo_variation_tangential_part_matches_FOModel_tangential(kind, degree, gauge, rate):
    r"""For tangential W, eq. FOModel_tangential (v = div sigma + (dE/dq) nabla q, lambda = 1,
    V = -dE/dX) says dE/dX[W] = <sigma, nabla W> - <dE/dq, nabla_W q> on a closed surface,
    sigma the gauge stress. The package's dE/dX (ufl.derivative of the FO energy with its
    extrinsic part and the double well, plus the injected gauge term of the registry) against
    the right-hand side built from the discrete q and mu, for a smooth non-symmetric q and W:
    measured relative differences P2 sphere 6.8e-3, 5.0e-4, 3.3e-5 (material), P1 sphere
    0.36, 0.084, 0.020, P1 ellipsoid 0.33, 0.13, 0.036."""
    from run.problem import build_problem, set_initial_state
    keys = {"radius": 1.0} if kind == "sphere" else {"axes": [1.0, 1.0, 1.6]}
    scale = np.array([1.0, 1.0, 1.0]) if kind == "sphere" else np.array([1.0, 1.0, 1.6 ** 2])
    a = np.array([0.3, -0.5, 0.8])
    err, h = [], []
    for lv in (1, 2, 3):
        sc = curved_scene(surface={"kind": kind, "refinement": lv, "geometry_degree": degree,
                                   **keys},
                          field={"initial": ["1", "0.3*z", "0.8*x"]},
                          energy={"K": 0.1, "omega": 1.0}, flow={"gauge": gauge},
                          discretization={"degree": degree})
        p = build_problem(sc)
        set_initial_state(p, sc)
        b = fem_petsc.assemble_vector(p.forms["L_V"])     # -dE/dX[w] (lambda = 1)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        X = p.Vc.tabulate_dof_coordinates()[:, :3]
        n = X / scale
        n /= np.linalg.norm(n, axis=1)[:, None]
        W = fem.Function(p.Vc)
        W.x.array[:] = ((1 + 0.5 * X[:, [0]] * X[:, [1]]) * (a - (n @ a)[:, None] * n)
                        ).reshape(-1)
        W.x.scatter_forward()
        lhs = -b.dot(compat.petsc_vec(W))
        geo, q, mu = p.geo, p.flow.parts["q"], p.flow.parts["mu"]
        rhs_form = -ufl.dot(mu, geo.P_field * geo.grad_S(q) * W) * geo.dA
        sigma = _gauge_stress(gauge, mu, q)
        if sigma is not None:
            nabla_W = geo.P_field * geo.grad_S(W) * geo.P_field
            rhs_form = rhs_form + ufl.inner(sigma, nabla_W) * geo.dA
        rhs = scalar(rhs_form)
        err.append(abs(lhs - rhs) / abs(rhs))
        h.append(p.surface.h)
    assert min(orders(err, h)) > rate, (err, orders(err, h))
