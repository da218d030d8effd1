"""Every linear solver of the registry (run.solvers.linear.LINEAR, solver.linear) gives the solution of
plain LU to the solver tolerance on the flat 2D twist (u, q | mu), with small and large
steps, and on fixed surfaces (q | mu: flat and the sphere, where "auto" picks the
fieldsplit), serially and on 2 ranks (the whole module is in the mpi subset); the fieldsplit
preconditioner is refused on a moving closed surface (its algebraic block also holds the
curvature unknowns, u, q | mu, nh, H) with one line; "auto" picks it exactly for P1 on the
fixed flat rectangle from AUTO_MIN_UNKNOWNS unknowns."""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from run import scene as scene_mod
from run.process.errors import InputError
from run.driver.run import Run
from run.process import compat
from run.solvers.linear import LINEAR, block_index_sets, split_fields

from conftest import make_scene

pytestmark = pytest.mark.mpi

QUIET = {"times": [], "vtk": False, "plots": False, "progress": 1e9}

CASES = {
    # flat 2D: small steps (mass-dominated), then steps of 0.05 (the stiffness dominates)
    "flat-small-steps": dict(surface={"cells": [8, 8], "symmetry": "none"},
                             time={"t_end": 5e-4, "dt": 1e-4, "adaptive": False}),
    "flat-large-steps": dict(surface={"cells": [8, 8], "symmetry": "none"},
                             time={"t_end": 0.15, "dt": 0.05, "adaptive": False}),
    # fixed surfaces (y = q | mu; on the flat one "auto" picks the fieldsplit), steps of 0.1
    # (the Hessian dominates the mass matrix)
    "flat-fixed-large-steps": dict(surface={"cells": [8, 8], "symmetry": "none"},
                                   flow={"motion": "none"},
                                   time={"t_end": 0.3, "dt": 0.1, "adaptive": False}),
    "sphere-fixed-large-steps": dict(surface={"kind": "sphere", "refinement": 2},
                                     field={"initial": ["-y", "x", "0"], "noise": 0.5},
                                     energy={"K": 0.1, "omega": 1.0}, flow={"motion": "none"},
                                     time={"t_end": 0.3, "dt": 0.1, "adaptive": False}),
    # a closed surface with curvature blocks and the area penalty: FO-Helfrich on the sphere
    "sphere-helfrich": dict(surface={"kind": "sphere", "refinement": 1},
                            field={"initial": ["1", "0", "0.8*x"]},
                            energy={"K": 0.1, "omega": 1.0, "kappa": 0.1},
                            flow={"gauge": "jaumann"}, constraints={"area": True},
                            time={"t_end": 3e-3, "dt": 1e-3, "adaptive": False},
                            solver={"jacobian": "assembled"}),
}


def scene(sections: dict):
    if sections["surface"].get("kind", "periodic-rectangle") == "periodic-rectangle":
        return make_scene(output=dict(QUIET), **sections)
    return scene_mod.validate(dict(sections, output=dict(QUIET)))


def final_state(case: str, linear: str, tmp):
    sections = {k: dict(v) for k, v in CASES[case].items()}
    sections.setdefault("solver", {})["linear"] = linear
    if linear == "lu":
        # plain LU: the reference (unless the case asks for a reuse)
        sections["solver"].setdefault("reuse_preconditioner", 1)
    sc = scene(sections)
    r = Run(sc, tmp / linear, MPI.COMM_WORLD, echo=lambda *a, **k: None, overwrite=True)
    r.execute()
    assert r.status == "completed", (case, linear, r.status)
    # nodal values sorted by node position: two meshes built one after the other may be
    # partitioned differently on 2 ranks, so the state vectors are not comparable entry-wise
    p = r.problem
    n_owned = p.Vc.dofmap.index_map.size_local
    X = p.Vc.tabulate_dof_coordinates()[:n_owned]
    Y = p.y.x.array.reshape(-1, p.bs)[:n_owned]
    X = np.concatenate(MPI.COMM_WORLD.allgather(X))
    Y = np.concatenate(MPI.COMM_WORLD.allgather(Y))
    order = np.lexsort(np.round(X, 10).T[::-1])
    pc = r.stepper.ts.getSNES().getKSP().getPC()
    preset = LINEAR[linear].options(p)
    out = dict(r.stepper.counters(), pc=pc.getType(), expected_pc=preset.get("pc_type", "lu"))
    if "mat_mumps_icntl_35" in preset:
        # the compression was in force in the factorization itself, not only in the database
        F = pc.getFactorMatrix()
        out.update(blr=(F.getMumpsIcntl(35), F.getMumpsCntl(7)),
                   expected_blr=(preset["mat_mumps_icntl_35"], preset["mat_mumps_cntl_7"]))
    return Y[order], out


@pytest.mark.parametrize("case", [c for c in CASES if c != "sphere-helfrich"])
@pytest.mark.parametrize("linear", [n for n in LINEAR if n != "lu"])
def test_linear_solver_matches_lu(linear, case, shared_tmp):
    ref, _ = final_state(case, "lu", shared_tmp / case)
    y, counters = final_state(case, linear, shared_tmp / case)
    scale = np.abs(ref).max()
    diff = np.abs(ref - y).max()
    # Newton stops at |F| <= 1e-9 |F0| (snes_rtol), GMRES at 1e-8 of its residual
    assert diff <= 1e-7 * scale, (linear, case, diff, scale)
    assert counters["linear_iterations"] > counters["newton_iterations"]   # (GMRES ran)
    assert counters["pc"] == counters["expected_pc"], counters
    assert counters.get("blr") == counters.get("expected_blr"), counters


@pytest.mark.parametrize("scheme", ["euler", "linear-euler"])
def test_constraint_woodbury_preconditioner_is_exact(scheme, shared_tmp):
    """The area penalty's rank-one Jacobian part goes into the LU by the Woodbury identity
    (run.solvers.woodbury): with the assembled operator every Newton step takes exactly one
    Krylov iteration (fully and linearly implicit steps), and the fully implicit state equals
    that of the matrix-free operator around the reused LU of the sparse part (another
    operator, another preconditioner) to the solver tolerance."""
    states, counters = {}, {}
    for jac in ("assembled", "matrix-free"):
        sections = {k: dict(v) for k, v in CASES["sphere-helfrich"].items()}
        # assembled: a fresh factorization at every Newton iteration, so that the corrected
        # one is exact; matrix-free: reused over 5 (it needs a reused preconditioner)
        sections["solver"] = {"jacobian": jac,
                              "reuse_preconditioner": 1 if jac == "assembled" else 5}
        sections["time"]["scheme"] = scheme
        CASES[f"_{jac}_{scheme}"] = sections
        try:
            states[jac], counters[jac] = final_state(f"_{jac}_{scheme}", "lu",
                                                     shared_tmp / jac / scheme)
        finally:
            del CASES[f"_{jac}_{scheme}"]
    c = counters["assembled"]
    assert c["pc"] == "python" and c["linear_iterations"] == c["newton_iterations"], c
    # (matrix-free: GMRES on differenced residuals, no Woodbury correction)
    assert counters["matrix-free"]["pc"] == "lu", counters["matrix-free"]
    if scheme == "euler":
        # (a linearly implicit step is defined by its operator: lagged, the assembled one
        # stays J(y~) and the differenced one follows the iterate, two different schemes
        # of the same order, run.solvers.schemes)
        scale = np.abs(states["assembled"]).max()
        assert np.abs(states["assembled"] - states["matrix-free"]).max() <= 1e-7 * scale


def test_fieldsplit_is_refused_on_closed_surfaces(shared_tmp):
    with pytest.raises(InputError, match="fieldsplit-amg.*fixed surface.*moving.*lu"):
        final_state("sphere-helfrich", "fieldsplit-amg", shared_tmp)


def _problem(case):
    from run.problem import build_problem
    return build_problem(scene({k: dict(v) for k, v in CASES[case].items()}))


def test_fieldsplit_separates_algebraic_blocks():
    """mu and the curvature unknowns are the Schur block; u and q the differential ones."""
    p = _problem("sphere-helfrich")
    alg, diff = split_fields(p)
    off = p.flow.blocks.offsets
    assert sorted(alg + diff) == list(range(p.bs))
    for name in p.names:
        comps = set(range(off[name], off[name] + p.sizes[name]))
        assert comps <= set(diff if name in ("u", "q") else alg), name
    assert {"u", "q", "mu"} <= set(p.names) and len(p.names) > 3
    # and the index sets of the fieldsplit hold exactly those entries of y (global numbering)
    start = compat.petsc_vec(p.y).getOwnershipRange()[0]
    is_alg, is_diff = block_index_sets(p)
    n_owned = compat.petsc_vec(p.y).getLocalSize()
    for ix, names in ((is_alg, [n for n in p.names if n not in ("u", "q")]), (is_diff, ["u", "q"])):
        want = np.sort(np.concatenate([p.maps[n][p.maps[n] < n_owned] for n in names]))
        assert np.array_equal(ix.getIndices() - start, want), names


@pytest.mark.parametrize("case, motion, degree, expected", [
    ("flat-small-steps", "full", 1, "lu"), ("flat-small-steps", "none", 1, "fieldsplit-amg"),
    ("sphere-fixed-large-steps", "none", 1, "lu"),
    ("sphere-fixed-large-steps", "none", 2, "lu"), ("sphere-helfrich", "full", 1, "lu")])
def test_auto_picks_the_fieldsplit_on_the_fixed_p1_rectangle_only(case, motion, degree, expected,
                                                             monkeypatch):
    import run.solvers.linear
    from run.solvers.linear import resolve
    monkeypatch.setattr(run.solvers.linear, "AUTO_MIN_UNKNOWNS", 0)   # (small meshes here)
    sections = {k: dict(v) for k, v in CASES[case].items()}
    sections.setdefault("flow", {})["motion"] = motion
    sections["discretization"] = {"degree": degree}
    sc = scene(sections)
    assert sc.solver.linear == "auto"
    from run.problem import build_problem
    assert resolve(sc, build_problem(sc)) == expected


def test_auto_keeps_lu_on_small_meshes():
    """(below AUTO_MIN_UNKNOWNS the reused LU is as fast: the Jacobian assembly dominates)"""
    from run.problem import build_problem
    from run.solvers.linear import AUTO_MIN_UNKNOWNS, resolve
    sections = {k: dict(v) for k, v in CASES["flat-fixed-large-steps"].items()}
    sc = scene(sections)
    p = build_problem(sc)
    assert p.describe()["dofs"] < AUTO_MIN_UNKNOWNS
    assert resolve(sc, p) == "lu"


@pytest.mark.parametrize("margin, expected", [(0, "fieldsplit-amg"), (1, "lu")])
def test_auto_fieldsplit_threshold_counts_unknowns_times_ranks(monkeypatch, margin, expected):
    """(one MUMPS rank already uses every core through BLAS threads; the fieldsplit gains
    from ranks: the threshold is on unknowns x ranks, exactly)"""
    import run.solvers.linear
    from run.problem import build_problem
    sections = {k: dict(v) for k, v in CASES["flat-fixed-large-steps"].items()}
    sc = scene(sections)
    p = build_problem(sc)
    monkeypatch.setattr(run.solvers.linear, "AUTO_MIN_UNKNOWNS",
                        p.describe()["dofs"] * MPI.COMM_WORLD.size + margin)
    assert run.solvers.linear.resolve(sc, p) == expected


def test_auto_keeps_lu_in_1d(monkeypatch):
    """(the banded LU of the 1D reduction is O(N) already)"""
    import run.solvers.linear
    from run.problem import build_problem
    from run.solvers.linear import resolve
    monkeypatch.setattr(run.solvers.linear, "AUTO_MIN_UNKNOWNS", 0)
    sc = make_scene(output=dict(QUIET), flow={"motion": "none"})
    assert sc.surface.symmetry == "y1"
    assert resolve(sc, build_problem(sc)) == "lu"


@pytest.mark.parametrize("motion, dt, definite", [("none", 0.1, True), ("full", 1e-4, True),
                                                  ("full", 0.1, False)])
def test_schur_complement_is_definite_exactly_where_auto_takes_the_fieldsplit(motion, dt,
                                                                              definite):
    """The reason for "auto" (run.bench.schur_spectrum): on a fixed surface, and with motion
    at small steps, S = A - B D^-1 C is symmetric positive definite and selfp's Sp is
    spectrally close (eig(Sp^-1 S) a positive cluster); with motion at dt = 0.1 the material
    gauge's S is indefinite (24 negative eigenvalues at 16 x 16 cells, 66 at 24 x 24: more
    with refinement; here at 8 x 8, 2)."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("a dense serial computation")
    from run.bench.schur_spectrum import spectrum
    from run.problem import build_problem, set_initial_state
    sc = scene({"surface": {"cells": [8, 8], "symmetry": "none"}, "flow": {"motion": motion}})
    p = build_problem(sc)
    set_initial_state(p, sc)
    p.ydot.x.array[:] = 0.0
    p.shift.value = 1.0 / dt
    J = p.create_jacobian()
    p.assemble_jacobian(J)
    out = spectrum(J, *block_index_sets(p))
    assert out["S_asymmetry"] < 1e-10, out          # (material gauge: a Hessian)
    lo, hi = out["eig_Sp_inv_S_real_range"]
    if definite:
        assert out["S_negative_eigenvalues"] == 0 and 0.2 < lo and hi < 3.0, out
    else:
        assert out["S_negative_eigenvalues"] > 0, out


def test_auto_compresses_the_lu_of_large_2d_problems(monkeypatch):
    """From BLR_MIN_UNKNOWNS, 2D problems that are not the fixed rectangle get the
    block-low-rank LU; 1D keeps the plain banded LU."""
    import run.solvers.linear
    from run.problem import build_problem
    from run.solvers.linear import resolve
    sc2 = scene({k: dict(v) for k, v in CASES["flat-small-steps"].items()})
    sc1 = make_scene(output=dict(QUIET))
    p2, p1 = build_problem(sc2), build_problem(sc1)
    assert resolve(sc2, p2) == "lu"                       # (small: below the threshold)
    monkeypatch.setattr(run.solvers.linear, "BLR_MIN_UNKNOWNS", 0)
    assert resolve(sc2, p2) == "lu-blr"
    assert resolve(sc1, p1) == "lu"


@pytest.mark.parametrize("case", ["sphere-helfrich", "flat-large-steps"])
def test_jacobian_skipping_zeros_keeps_the_pattern_and_the_values(case):
    """The Jacobian's assembly skips zero values (GradientFlow.create_jacobian inserts the
    whole pattern first): at a second, generic state (random y, ydot and shift) it equals a
    fresh assembly that inserts every entry (bitwise on one rank, to round-off on several),
    the pattern stays the whole preallocated one, and a new matrix assembled at that state
    equals the reused one bitwise on any number of ranks (a restart's first assembly is
    another run's n-th). Skipping zeros without the pattern inserted first would compress it
    to the nonzeros of the symmetric initial state and drop entries later (on the sphere at
    642 vertices: 0.27 of the 1.45 million entries, 90 % of the norm lost)."""
    import dolfinx.fem.petsc as fem_petsc
    from petsc4py import PETSc
    from run.problem import build_problem, set_initial_state
    sc = scene({k: dict(v) for k, v in CASES[case].items()})
    p = build_problem(sc)
    set_initial_state(p, sc)
    A = p.create_jacobian()
    p.assemble_jacobian(A)
    rng = np.random.default_rng(7 + MPI.COMM_WORLD.rank)
    for f in (p.y, p.ydot):
        f.x.array[:] += 1e-2 * rng.standard_normal(f.x.array.shape)
        f.x.scatter_forward()
    p.shift.value = 1e3
    p.assemble_jacobian(A)
    new = p.create_jacobian()
    p.assemble_jacobian(new)
    full = fem_petsc.create_matrix(p.J_parts[0])
    full.zeroEntries()
    for a in p.J_parts:
        fem_petsc.assemble_matrix(full, a)
    full.assemble()
    nz = [M.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_used"] for M in (A, new, full)]
    assert nz[0] == nz[1] == nz[2], nz
    D = new.copy()
    D.axpy(-1.0, A)
    assert D.norm() == 0.0
    D = full.copy()
    D.axpy(-1.0, A)
    assert full.norm() > 0
    if MPI.COMM_WORLD.size == 1:
        assert D.norm() == 0.0
    else:
        # (off-process contributions reach their owner without the zeros, and are summed in
        # another order: 2.7e-17 relative on 2 ranks)
        assert D.norm() <= 1e-14 * full.norm()


def test_the_jacobian_cost_benchmark_compares_the_same_matrices():
    """python3 -m run.bench.jacobian_cost (the README's residuals per Jacobian) runs on a
    scene with --set overrides and finds the zero-skipping matrix equal to the one that
    inserts every entry (its times are printed, not asserted: a benchmark, not a timed test)."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("a serial subprocess (a singleton MPI start inside mpirun fails)")
    import json
    import subprocess
    import sys
    from conftest import ROOT
    r = subprocess.run([sys.executable, "-m", "run.bench.jacobian_cost",
                        "run/scenes/sphere_fo_helfrich.toml", "--set", "surface.refinement=1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("JACOBIAN_COST ")]
    assert len(line) == 1, r.stdout
    out = json.loads(line[0].split(" ", 1)[1])
    assert out["dofs"] == 42 * 18 and out["ranks"] == 1
    assert out["matrix_norm"] > 0 and out["difference_norm"] == 0.0
    assert all(out[k] > 0 for k in ("residual_ms", "jacobian_skipping_zeros_ms",
                                    "jacobian_every_entry_ms"))
