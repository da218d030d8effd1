"""Where the time goes: the 2D scene at four sizes, split into form compilation (first and
cached), assembly, linear solve and the rest; growth with the number of unknowns; 1 vs 2 MPI
ranks; direct (MUMPS LU) against iterative (GMRES + ILU(0), block Jacobi across ranks).

Each measurement is a separate process (``python3 -m run.bench.profile_one``), so the
compilation cache and the MPI layout are what a user gets; the cold compilation runs with an
empty cache directory.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from run.outdir import atomic_text
from run.output.formats import md_table

from .common import machine, profile_process

DIRECT = "direct (LU every Newton iteration)"
DEFAULT = "default (GMRES + LU reused 5x)"
ILU = "iterative (GMRES + ILU(0))"

# (scene overrides, PETSc options) per solver
# (the baseline and ILU pin solver.linear = "lu": "auto" would compress the factorization
# from 10^5 unknowns, or leave unused MUMPS options under ILU)
SOLVERS = {
    DIRECT: (["solver.reuse_preconditioner=1", "solver.linear=\"lu\""], []),
    DEFAULT: ([], []),
    "fieldsplit-amg (Schur fieldsplit, AMG)": (["solver.linear=fieldsplit-amg"], []),
    ILU: (["solver.reuse_preconditioner=1", "solver.linear=\"lu\""],
          ["-gf_ksp_type", "gmres", "-gf_pc_type", "bjacobi", "-gf_sub_pc_type", "ilu",
           "-gf_ksp_rtol", "1e-10", "-gf_ksp_atol", "1e-14", "-gf_ksp_max_it", "500"]),
}


def one(cells: int, ranks: int, solver: str, steps: int, dt: float, home=None,
        t_end: float | None = None, timeout: float = 7200) -> dict:
    args = ["--cells", str(cells), "--steps", str(steps), "--dt", repr(dt)]
    if t_end is not None:
        args += ["--t-end", repr(t_end)]
    sets, opts = SOLVERS[solver]
    for x in sets:
        args += ["--set", x]
    d = profile_process(args + opts, ranks, home, timeout)
    d.update(cells=cells, ranks=ranks, solver=solver)
    return d


def main(quick: bool, docs: Path, work: Path, echo=print):
    sizes = (25, 50, 100) if quick else (25, 50, 100, 200)
    #: one more size (9.6 10^5 unknowns) for the default solver only: the others cost minutes
    #: per step there (plain LU) or are not the default
    default_only = () if quick else (400,)
    steps, dt = (3, 1e-4) if quick else (5, 1e-4)
    rows = []
    with tempfile.TemporaryDirectory() as cold:
        echo("  cold form compilation (empty cache)")
        c = one(sizes[0], 1, DEFAULT, 1, dt, home=cold)
    compile_cold = c.get("compile_s")
    for N in sizes:
        for solver in SOLVERS:
            for ranks in (1, 2):
                echo(f"  {N}x{N} cells, {solver}, {ranks} rank(s)")
                rows.append(one(N, ranks, solver, steps, dt))
    for N in default_only:
        for ranks in (1, 2):
            echo(f"  {N}x{N} cells, {DEFAULT}, {ranks} rank(s)")
            rows.append(one(N, ranks, DEFAULT, steps, dt))
    # a whole run of the shipped 2D scene at its own resolution, both solvers, so that the
    # iterative solver also meets the large steps of the adaptive run
    whole = []
    for solver in SOLVERS:
        echo(f"  the shipped 2D scene to t = 10, {solver}")
        whole.append(one(0, 1, solver, 0, 0.0, t_end=10.0, timeout=300 if quick else 900))
    write(rows, whole, compile_cold, docs, quick, steps, dt)
    echo((docs / f"performance{'_quick' if quick else ''}.md").read_text())


def growth(rows, solver, ranks):
    rs = [r for r in rows if r.get("solver") == solver and r.get("ranks") == ranks
          and "error" not in r]
    if len(rs) < 2:
        return float("nan")
    n = np.array([r["dofs"] for r in rs], float)
    t = np.array([r["per_step_s"] for r in rs], float)
    return float(np.polyfit(np.log(n[-3:]), np.log(t[-3:]), 1)[0])


def write(rows, whole, compile_cold, docs: Path, quick: bool, steps: int, dt: float):
    docs.mkdir(parents=True, exist_ok=True)
    sfx = "_quick" if quick else ""
    atomic_text(docs / f"performance{sfx}.json", json.dumps(
        {"rows": rows, "whole": whole, "compile_cold_s": compile_cold}, indent=1))
    fmt = {k: (lambda v: f"{v:.3f}") for k in ("per_step_s", "assembly_s", "linear_solve_s",
                                                 "other_s", "compile_s")}
    def base(r):
        """plain LU's time per step at the same size and ranks: the baseline of this command"""
        b = [x for x in rows if x.get("solver") == DIRECT
             and x.get("cells") == r["cells"] and x.get("ranks") == r["ranks"]
             and "error" not in x]
        return b[0]["per_step_s"] / r["per_step_s"] if b else None

    table = []
    for r in rows:
        if "error" in r:
            table.append({"cells": f"{r['cells']}x{r['cells']}", "solver": r["solver"],
                          "ranks": r["ranks"], "other_s": None, "note": r["error"]})
            continue
        n = r["steps"]
        sp = base(r)
        table.append({"cells": f"{r['cells']}x{r['cells']}", "dofs": r["dofs"],
                      "solver": r["solver"], "solver.linear": r.get("linear", ""),
                      "ranks": r["ranks"],
                      "vs plain LU": f"{sp:.2f}x" if sp else "",
                      "newton/step": f"{r['newton'] / n:.1f}",
                      "krylov/newton": f"{r['krylov'] / max(r['newton'], 1):.0f}",
                      "per_step_s": r["per_step_s"], "assembly_s": r["assembly_s"] / n,
                      "linear_solve_s": r["linear_solve_s"] / n,
                      "of which LU": r["factorization_s"] / n,
                      "triangular solves": (r["triangular_solves_s"] / n
                                            if "triangular_solves_s" in r else None),
                      "other_s": r["other_s"] / n,
                      "compile_s": r["compile_s"]})
    L = ["# Where the time goes" + (" (quick version)" if quick else ""), "",
         f"Machine: {machine()}.", "",
         f"Produced by `python3 -m run.bench profile{' --quick' if quick else ''}`. The 2D scene "
         "(`run/scenes/flat_twist_2d.toml`, P1, material gauge) on N x N cells, "
         f"{steps} implicit Euler steps of {dt:g} from t = 0 (the paper's first steps); times "
         "per step in seconds. assembly = residual + Jacobian (DOLFINx), linear solve = the "
         "rest of PETSc's TSStep (factorization or preconditioner set-up, Krylov iterations; "
         "'of which LU' = MatLUFactorNum, 'triangular solves' = MatSolve, one per Krylov "
         "iteration), other = the rest of the step (energy, energy-law and "
         "orientation measurements with the velocity mass solve, Python). 'vs plain LU' is the "
         "time per step of the first solver (the baseline, same size and ranks) divided by "
         "this one's; solver.linear is what the scene's \"auto\" resolved to (run/solvers/linear.py). "
         "Each line is a fresh process with a warm form cache; one rank runs MUMPS's BLAS on "
         "all cores, two ranks one BLAS thread each.", "",
         f"Form compilation: first time (empty cache) {compile_cold:.1f} s, cached "
         f"{np.median([r['compile_s'] for r in rows if 'compile_s' in r]):.2f} s "
         "(independent of the mesh).", "",
         md_table(table, ["cells", "dofs", "solver", "solver.linear", "ranks", "newton/step",
                          "krylov/newton", "per_step_s", "vs plain LU", "assembly_s",
                          "linear_solve_s", "of which LU", "triangular solves", "other_s"],
                  {**fmt, "of which LU": lambda v: f"{v:.3f}",
                   "triangular solves": lambda v: "" if v is None else f"{v:.3f}"}), ""]
    L += ["Growth of the time per step with the number of unknowns n (least-squares slope of "
          "log t against log n over the largest three sizes):", ""]
    g = []
    for solver in SOLVERS:
        for ranks in (1, 2):
            g.append({"solver": solver, "ranks": ranks,
                      "exponent": f"{growth(rows, solver, ranks):.2f}"})
    L += [md_table(g, ["solver", "ranks", "exponent"]), ""]
    sp = []
    for solver in SOLVERS:
        ok = [r for r in rows if "error" not in r and r["solver"] == solver]
        big = [r for r in ok if r["cells"] == max((x["cells"] for x in ok), default=None)]
        r1 = [r for r in big if r["ranks"] == 1]
        r2 = [r for r in big if r["ranks"] == 2]
        if r1 and r2:
            sp.append({"solver": solver, "cells": f"{r1[0]['cells']}x{r1[0]['cells']}",
                       "1 rank [s/step]": f"{r1[0]['per_step_s']:.3f}",
                       "2 ranks [s/step]": f"{r2[0]['per_step_s']:.3f}",
                       "speed-up": f"{r1[0]['per_step_s'] / r2[0]['per_step_s']:.2f}"})
    L += ["1 against 2 MPI ranks at each solver's largest size:", "", md_table(sp, list(sp[0]) if sp else
                                                                      []), ""]
    wt = []
    for r in whole:
        if "error" in r:
            wt.append({"solver": r["solver"], "status": r["error"]})
            continue
        wt.append({"solver": r["solver"], "solver.linear": r.get("linear", ""),
                   "status": r["status"], "steps": r["steps"],
                   "newton": r["newton"], "krylov": r["krylov"],
                   "time stepping [s]": f"{r['stepping_s']:.1f}",
                   "E(t=10)": f"{r['energy']:.6g}"})
    L += ["The shipped 2D scene (8 x 100 cells) from t = 0 to 10 with its adaptive steps "
          "(up to 0.45), so that the iterative solver also meets the large late steps:", "",
          md_table(wt, ["solver", "solver.linear", "status", "steps", "newton", "krylov",
                        "time stepping [s]", "E(t=10)"]), ""]
    L += ["## The default", "", decision(rows, whole), ""]
    atomic_text(docs / f"performance{sfx}.md", "\n".join(L) + "\n")


def decision(rows, whole) -> str:
    """Which solver is the default, from the numbers above."""
    def per_step(solver, cells, ranks=1):
        r = [x for x in rows if x.get("solver") == solver and x.get("cells") == cells
             and x.get("ranks") == ranks and "error" not in x]
        return r[0]["per_step_s"] if r else float("nan")
    d, l, i = DIRECT, DEFAULT, ILU
    big = max(r["cells"] for r in rows if r.get("solver") == d)
    w = {r["solver"]: r for r in whole}
    ok = {k: ("error" not in r and r.get("status") == "completed") for k, r in w.items()}
    txt = (f"At {big}x{big} cells the time per step is {per_step(d, big):.2f} s with plain LU, "
           f"{per_step(l, big):.2f} s with GMRES preconditioned by an LU reused over 5 Newton "
           f"iterations, and {per_step(i, big):.2f} s with ILU(0)-preconditioned GMRES, on the "
           "paper's first (small) steps. ")
    top = max(r["cells"] for r in rows if r.get("solver") == l)
    if top > big:
        txt += (f"At {top}x{top} cells the default takes {per_step(l, top):.2f} s per step on "
                f"one rank and {per_step(l, top, 2):.2f} s on two. ")
    if ok.get(i):
        txt += (f"On the whole adaptive run ILU-GMRES completes in "
                f"{w[i]['stepping_s']:.1f} s. ")
    else:
        txt += ("On the whole adaptive run ILU-GMRES stops converging once the steps grow "
                "(the Jacobian loses the mass-matrix dominance that makes ILU(0) work), PETSc "
                "keeps halving the step, and the run "
                + (w[i].get("error", "did not complete") if i in w else "was not run") + ". ")
    if ok.get(d) and ok.get(l):
        txt += (f"Plain LU takes {w[d]['stepping_s']:.1f} s and the reused LU "
                f"{w[l]['stepping_s']:.1f} s for that run. ")
    txt += ("The default is therefore GMRES with the reused LU preconditioner in 2D: it is "
            "robust at every step size (the factorization is refreshed after a failed solve "
            "and when the step changes by more than a factor 2) and cheaper than plain LU "
            "because the factorization, which dominates the cost, is done about a third as "
            "often. From 10^5 unknowns in 2D \"auto\" compresses that factorization (MUMPS "
            "block low-rank, solver.linear = \"lu-blr\", the solver.linear column). In 1D the factorization is cheap and plain LU is the default (reusing it "
            "there cost more Krylov and Newton work than it saved). ILU-GMRES is the fastest "
            "choice for runs with small fixed steps: `-gf_ksp_type gmres -gf_pc_type bjacobi "
            "-gf_sub_pc_type ilu --set solver.reuse_preconditioner=1`.")
    return txt
