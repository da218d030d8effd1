"""Observer parameterizations (forms/observers.py): flow.observer = normal | ale.

On the flat rectangle both are the fixed (Eulerian) grid: the material velocity is an
algebraic unknown, the force is -<mu, nabla_W q> + <mu, Psi[W] q> and the field is carried by
nabla_V q. The semi-discrete energy law is then exact (no observer defect), so it is checked
like the material observer's: for every pair at first order in tau, monotone for the
consistent pairs. Observer invariance: material and normal runs agree to discretization
error, with the difference falling like h^2 (P1) where the material run completes; where the
material map folds, the fixed grid goes on.
"""
from __future__ import annotations

import numpy as np
import pytest

from gauges.tensor import GAUGES as TENSOR_GAUGES, TIME_DERIVATIVES as TENSOR_TDS
from gauges.vector import GAUGES, TIME_DERIVATIVES
from run.driver.run import Run
from run.process.errors import InputError

from conftest import make_scene, rates

PAIRS = [(g, t) for g in GAUGES for t in TIME_DERIVATIVES]
ILL_POSED = {("upper", "lower"), ("lower", "upper")}
BLOWUP = ILL_POSED | {("upper", "jaumann"), ("jaumann", "upper")}
STRONG = ["(1 - 0.5*sin(pi*y)**2)*cos(pi/2*sin(pi*y)**2)",
          "(1 - 0.5*sin(pi*y)**2)*sin(pi/2*sin(pi*y)**2)"]


def run(scene, out):
    r = Run(scene, out)
    r.execute()
    return r


def mismatch(rows, t_from=0.0):
    m = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:]
            if r["t"] > t_from)
    return m / max(abs(r["rate_predicted"]) for r in rows)


def energy_at(rows, t):
    ts = np.array([r["t"] for r in rows])
    return float(np.interp(t, ts, [r["energy"] for r in rows]))


def sphere(*overrides):
    """run/scenes/sphere_fo_helfrich.toml with overrides, without pictures."""
    from conftest import ROOT
    from run import scene as scene_mod
    return scene_mod.load(ROOT / "run/scenes/sphere_fo_helfrich.toml",
                          ["output.vtk=false", "output.plots=false", *overrides])


def world_and_serial_energies(sc, folder):
    """The energies of a run on all ranks and of the same scene on rank 0 alone
    (COMM_SELF), broadcast: serial = parallel is asserted on them."""
    from mpi4py import MPI
    world = MPI.COMM_WORLD
    E = [r["energy"] for r in run(sc, folder / "world").log.rows]
    serial = None
    if world.rank == 0:
        r = Run(sc, folder / "self", comm=MPI.COMM_SELF)
        r.execute()
        serial = [row["energy"] for row in r.log.rows]
    return E, world.bcast(serial, root=0)


@pytest.mark.parametrize("gauge,td", PAIRS)
def test_fixed_grid_energy_law_all_pairs_first_order(gauge, td, shared_tmp):
    """Every vector pair on the fixed grid: measured rate -> predicted at first order in tau,
    with the predicted rate the material observer's terms only (O = 0 on the fixed grid)."""
    ms = []
    t_end, dts = (4e-6, (1e-6, 5e-7, 2.5e-7)) if (gauge, td) in BLOWUP else \
        (5e-3, (2.5e-4, 1.25e-4, 6.25e-5))
    for k, dt in enumerate(dts):
        sc = make_scene(flow={"gauge": gauge, "time_derivative": td, "observer": "normal",
                              "check_well_posed": (gauge, td) not in BLOWUP},
                        time={"t_end": t_end, "dt": dt})
        r = run(sc, shared_tmp / f"run{k}")
        rows = r.log.rows
        assert rows[-1]["t"] == pytest.approx(t_end)
        assert "observer_rate" not in rows[-1]
        assert all(row["orientation_min"] == 1.0 for row in rows)   # the grid does not move
        ms.append(mismatch(rows))
    assert ms[-1] < 0.05, ms
    # first order; the first refinement may be pre-asymptotic (lower/material: 0.60, 0.82)
    assert min(rates(ms)) > 0.5 and rates(ms)[-1] > 0.8, (ms, rates(ms))


@pytest.mark.parametrize("gauge", list(GAUGES))
@pytest.mark.parametrize("observer", ["normal", "ale"])
def test_fixed_grid_consistent_pairs_dissipate_monotonically(gauge, observer, shared_tmp):
    sc = make_scene(flow={"gauge": gauge, "observer": observer},
                    time={"t_end": 2.0, "dt": 1e-4, "adaptive": True},
                    surface={"cells": [4, 50]})
    rows = run(sc, shared_tmp / "run").log.rows
    E = np.array([r["energy"] for r in rows])
    assert len(E) > 20
    assert np.all(np.diff(E) <= 1e-14 * E[0]), np.max(np.diff(E))
    assert E[-1] < 0.05 * E[0]


@pytest.mark.parametrize("gauge,td", [(g, t) for g in TENSOR_GAUGES for t in TENSOR_TDS])
def test_fixed_grid_tensor_pairs_energy_law(gauge, td, shared_tmp):
    """The 36 pairs of the general 2-tensor field on the fixed grid (flat 1D): the energy law
    at first order in tau (a short window: some inconsistent pairs blow up), consistent pairs
    dissipating."""
    ms = []
    for k, dt in enumerate((2e-6, 1e-6)):
        sc = make_scene(field={"kind": "tensor", "initial": []},
                        flow={"gauge": gauge, "time_derivative": td, "observer": "normal",
                              "check_well_posed": False},
                        time={"t_end": 8e-6, "dt": dt})
        rows = run(sc, shared_tmp / f"run{k}").log.rows
        assert rows[-1]["t"] == pytest.approx(8e-6)
        ms.append(mismatch(rows))
        if gauge == td:
            E = [r["energy"] for r in rows]
            assert np.all(np.diff(E) <= 1e-14 * E[0])
    assert ms[-1] < 0.05, ms
    assert rates(ms)[-1] > 0.7, (ms, rates(ms))


def test_observer_invariance_flat_1d_converges_in_h(shared_tmp):
    """Material and fixed-grid runs of the same flow (Jaumann, which the material run
    completes) differ by discretization error: |E_material - E_normal| at t = 0.05 falls
    like h^2 (P1; measured 1.9e-3, 4.9e-4, 1.2e-4 for 20, 40, 80 cells). BDF2, so that the
    two observers' different O(tau) errors do not hide the h^2."""
    diffs = []
    for ny in (20, 40, 80):
        E = {}
        for obs in ("material", "normal"):
            sc = make_scene(flow={"gauge": "jaumann", "observer": obs},
                            surface={"cells": [4, ny]},
                            time={"t_end": 0.05, "dt": 1e-4, "scheme": "bdf2"})
            E[obs] = energy_at(run(sc, shared_tmp / f"{obs}{ny}").log.rows, 0.05)
        diffs.append(abs(E["material"] - E["normal"]) / E["material"])
    assert diffs[-1] < 1e-2, diffs
    assert min(rates(diffs)) > 1.8, (diffs, rates(diffs))


@pytest.mark.parametrize("gauge", list(GAUGES))
def test_strong_twist_runs_past_the_material_fold(gauge, shared_tmp):
    """theta = (pi/2) sin^2(pi y), |q| = 1 - sin^2(pi y)/2: the material map folds for some
    gauges at t ~ 0.005-0.01 (design.md); on the fixed grid all four consistent models go on
    to t = 1, dissipating."""
    sc = make_scene(field={"initial": STRONG}, flow={"gauge": gauge, "observer": "normal"},
                    surface={"cells": [4, 100]},
                    time={"t_end": 1.0, "dt": 1e-4, "adaptive": True})
    r = run(sc, shared_tmp / "run")
    rows = r.log.rows
    assert r.status == "completed", r.status
    assert rows[-1]["t"] == pytest.approx(1.0)
    E = np.array([row["energy"] for row in rows])
    assert np.all(np.diff(E) <= 1e-14 * E[0])


@pytest.mark.mpi
def test_fixed_grid_serial_equals_two_ranks(shared_tmp):
    """The run on all ranks (2 under mpirun) gives the energies of a serial run of the same
    scene on rank 0 alone (COMM_SELF), to round-off."""
    sc = make_scene(flow={"gauge": "upper", "observer": "normal"},
                    time={"t_end": 0.01, "dt": 1e-3})
    E, serial = world_and_serial_energies(sc, shared_tmp)
    assert E[-1] < E[0]
    assert np.allclose(E, serial, rtol=1e-10, atol=0), (E, serial)


BAD = [
    ({"flow": {"observer": "eulerian"}}, ["flow.observer", "material, normal, ale"]),
    ({"flow": {"observer": "ale", "ale_time": -1.0}}, ["flow.ale_time"]),
    ({"flow": {"ale_time": 0.1}}, ["flow.ale_time", "not \"ale\""]),
    ({"flow": {"material_points": True}}, ["flow.material_points", "material observer"]),
    ({"flow": {"observer": "normal", "motion": "none"}}, ["flow.observer", "fixed surface"]),
    ({"flow": {"observer": "normal"}, "surface": {"displacement": ["0", "0.1*sin(2*pi*y)"]}},
     ["surface.displacement", "grid is fixed"]),
]


@pytest.mark.parametrize("sections,needles", BAD, ids=[str(b[0]) for b in BAD])
def test_bad_observer_keys(sections, needles):
    with pytest.raises(InputError) as e:
        make_scene(**sections)
    for n in needles:
        assert n in str(e.value), str(e.value)


@pytest.mark.parametrize("observer", ["normal", "ale"])
def test_moving_sphere_energy_law_with_the_observer_defect(observer, shared_tmp):
    """sphere_fo_helfrich.toml (FO + bending + area constraint, full motion; refinement 2):
    with the observer defect in the prediction the measured rate follows it at first order
    in tau, the defect is reported and smaller than the rate, and the mesh keeps its angles
    (it moves normally)."""
    ms = []
    for k, dt in enumerate((4e-5, 2e-5)):
        sc = sphere("output.times=[]", "surface.refinement=2", f"flow.observer={observer}",
                    "time.t_end=2e-4", f"time.dt={dt}", "time.adaptive=false")
        rows = run(sc, shared_tmp / f"s{k}").log.rows
        assert rows[-1]["t"] == pytest.approx(2e-4)
        assert all(np.isfinite(r["observer_rate"]) for r in rows)
        assert max(abs(r["observer_rate"]) / abs(r["rate_predicted"]) for r in rows) < 0.5
        assert rows[-1]["min_angle_deg"] > 0.99 * rows[0]["min_angle_deg"]
        ms.append(mismatch(rows, t_from=1e-4))
    assert ms[-1] < 0.05, ms
    assert rates(ms)[-1] > 0.7, (ms, rates(ms))


def test_transported_material_displacement_matches_the_material_mesh(shared_tmp):
    """flow.material_points: f carried with the material points on the fixed grid gives the
    material displacement's range of the material observer (whose mesh nodes are material
    points): f2_range at t = 0.05 agrees to 1 % at 20, 40, 80 cells (measured 0.7 %, 0.9 %,
    0.07 %; the extremes are sampled at different points, grid nodes against material
    nodes)."""
    for ny in (20, 40, 80):
        R = {}
        for obs in ("material", "normal"):
            flow = {"gauge": "jaumann", "observer": obs}
            if obs != "material":
                flow["material_points"] = True
            sc = make_scene(flow=flow, surface={"cells": [4, ny]},
                            time={"t_end": 0.05, "dt": 1e-4, "scheme": "bdf2"})
            R[obs] = run(sc, shared_tmp / f"{obs}{ny}").problem.ranges()["f2_range"]
        assert R["material"][1] > 0.02
        assert R["normal"] == pytest.approx(R["material"], rel=1e-2), (ny, R)


def test_noisy_field_on_the_moving_sphere_keeps_the_mesh(shared_tmp):
    """The issue's hard case, one refinement coarser (162 vertices; docs in the README for
    642): a random field (noise 0.5) on sphere_fo_helfrich.toml with full motion. The material
    mesh's smallest angle falls below 20 degrees within t = 0.05; the normal observer runs to
    t = 2 with the energy decreasing and every angle above 20 degrees."""
    base = ["output.times=[]", "surface.refinement=2", "field.noise=0.5"]
    sc = sphere(*base, "time.t_end=0.05")
    rows = run(sc, shared_tmp / "material").log.rows
    assert min(r["min_angle_deg"] for r in rows) < 20.0
    sc = sphere(*base, "flow.observer=normal", "time.t_end=2.0")
    r = run(sc, shared_tmp / "normal")
    rows = r.log.rows
    assert r.status == "completed" and rows[-1]["t"] == pytest.approx(2.0)
    assert min(row["min_angle_deg"] for row in rows) > 20.0
    E = np.array([row["energy"] for row in rows])
    assert np.all(np.diff(E) <= 1e-12 * E[0]) and E[-1] < 0.5 * E[0]


def test_moving_sphere_material_velocity_is_observer_invariant():
    """The semi-discrete material velocity V = -lambda grad_L2 E at the same state
    (sphere_fo_helfrich.toml at t = 0) from the material observer's force and from the
    observers' (normal shape derivative + -<mu, nabla_W q>): the nodal difference falls like
    h^2 (measured 8.2 %, 1.8 %, 0.35 %, 0.10 % for refinements 1-4)."""
    from run.problem.compose import build_problem
    from run.problem.initial import set_initial_state
    d = []
    for ref in (1, 2, 3):
        V = {}
        for obs in ("material", "normal"):
            sc = sphere(f"surface.refinement={ref}", f"flow.observer={obs}")
            p = build_problem(sc)
            set_initial_state(p, sc)
            p.energy_law()
            V[obs] = p.comm.allgather(p.V.x.array[:p.V.function_space.dofmap.index_map.size_local
                                                  * 3].copy())
        a, b = np.concatenate(V["material"]), np.concatenate(V["normal"])
        d.append(np.linalg.norm(a - b) / np.linalg.norm(a))
    assert d[-1] < 0.01, d
    assert min(rates(d)) > 1.8, (d, rates(d))


@pytest.mark.parametrize("gauge", ["upper", "jaumann"])
def test_fixed_grid_2d_equals_the_1d_reduction(gauge, shared_tmp):
    """The observers' forms in 2D (the y1-invariant scene on a 3 x 20 periodic grid) give the
    1D reduction's energies to round-off (P1: both quadratures are exact), like the material
    observer's (test_reduction)."""
    E = {}
    for sym, cells in (("y1", [4, 20]), ("none", [3, 20])):
        sc = make_scene(flow={"gauge": gauge, "observer": "normal"},
                        surface={"symmetry": sym, "cells": cells},
                        time={"t_end": 0.05, "dt": 5e-3})
        E[sym] = np.array([r["energy"] for r in run(sc, shared_tmp / sym).log.rows])
    assert len(E["y1"]) == len(E["none"]) == 11
    assert np.max(np.abs(E["y1"] - E["none"])) < 1e-11 * E["y1"][0]
    assert E["y1"][-1] < 0.9 * E["y1"][0]


@pytest.mark.mpi
def test_moving_sphere_observer_serial_equals_two_ranks(shared_tmp):
    """The normal observer on the moving sphere (162 vertices, t = 0.01): the run on all
    ranks gives a serial run's energies (measured: the same 7 steps, 1e-15 apart)."""
    sc = sphere("output.times=[]", "surface.refinement=2", "flow.observer=normal",
                "time.t_end=0.01")
    E, serial = world_and_serial_energies(sc, shared_tmp)
    assert len(E) == len(serial) and E[-1] < E[0]
    assert np.allclose(E, serial, rtol=1e-9, atol=0), (E, serial)
