"""Time per step against the number of unknowns, for the direct solver and the block
preconditioner (solver.linear), with fitted exponents, Krylov counts, peak memory and the
speed-up on 2 ranks (docs/scaling.{md,json}).

Ladders: the flat rectangle and the sphere with a P1 field on the fixed surface (flow.motion
= "none", y = (q | mu): the structure on which "auto" picks the fieldsplit, run.solvers.linear), at
large steps (3 steps of dt = 0.1 from t = 0, where the Hessian dominates the mass matrix and
an iterative solver is tested hardest). Plain LU (MUMPS on OpenBLAS) runs the whole ladder.
Results are written after every point, so a run cut short keeps what it measured.
Each point is a fresh process (python3 -m run.bench.profile_one).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from run.outdir import atomic_text
from run.output.formats import md_table

from .common import machine, profile_process

FIXED = "flow.motion=\"none\""

#: name -> (profile_one arguments without the size, size flag, sizes, sizes for plain LU)
LADDERS = {
    "flat, fixed, P1": (["--scene", "flat_twist_2d", "--set", FIXED], "--cells",
                        (50, 100, 200, 400), (50, 100, 200, 400)),
    "sphere, fixed, P1": (["--scene", "sphere_fo_fixed"], "--refinement",
                          (3, 4, 5, 6), (3, 4, 5, 6)),
}
QUICK = {k: (a, f, s[:3], l[:2]) for k, (a, f, s, l) in LADDERS.items()}
SOLVERS = {"fieldsplit-amg": ["--set", "solver.linear=\"fieldsplit-amg\""],
           "lu": ["--set", "solver.linear=\"lu\"", "--set", "solver.reuse_preconditioner=1"]}
STEPS = {"large steps (dt = 0.1)": (3, 0.1)}


def one(args: list, ranks: int = 1, timeout: float = 3600) -> dict:
    return profile_process(args, ranks, timeout=timeout)


def exponent(rows: list) -> float:
    """Least-squares slope of log(s/step) against log(unknowns)."""
    pts = [(r["dofs"], r["per_step_s"]) for r in rows if "error" not in r]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def main(quick: bool, docs: Path, work: Path, echo=print):
    ladders = QUICK if quick else LADDERS
    rows, fits = [], []
    for lname, (base, flag, sizes, lu_sizes) in ladders.items():
        for sname, (steps, dt) in STEPS.items():
            for solver, sargs in SOLVERS.items():
                if solver == "lu" and not sname.startswith("large"):
                    continue
                ladder = []
                for n in (sizes if solver != "lu" else lu_sizes):
                    echo(f"  {lname}, {sname}, {solver}, {flag[2:]} {n}")
                    d = one(base + sargs + [flag, str(n), "--steps", str(steps), "--dt",
                                            repr(dt)], timeout=1200)
                    d.update(ladder=lname, steps_kind=sname, solver=solver, size=n, ranks=1)
                    ladder.append(d)
                    _write(docs, quick, rows + ladder, fits, [])
                rows += ladder
                _write(docs, quick, rows, fits, [])
                fits.append({"ladder": lname, "steps_kind": sname, "solver": solver,
                             "exponent": exponent(ladder),
                             "exponent_last_two": exponent(ladder[-2:])})
    # 2 ranks: the largest fieldsplit point of each ladder, large steps, and plain LU at its
    # largest flat size
    par = []
    for lname, (base, flag, sizes, lu_sizes) in ladders.items():
        for solver, n in (("fieldsplit-amg", sizes[-1]),) + (
                (("lu", lu_sizes[-1]),) if lname.startswith("flat") else ()):
            steps, dt = STEPS["large steps (dt = 0.1)"]
            echo(f"  {lname}, {solver}, {flag[2:]} {n}, 2 ranks")
            d = one(base + SOLVERS[solver] + [flag, str(n), "--steps", str(steps), "--dt",
                                              repr(dt)], ranks=2)
            one_rank = next(r for r in rows if r["ladder"] == lname and r["solver"] == solver
                            and r["size"] == n and r["steps_kind"].startswith("large"))
            d.update(ladder=lname, solver=solver, size=n, ranks=2,
                     speedup=(one_rank["per_step_s"] / d["per_step_s"]
                              if "error" not in d and "error" not in one_rank else None),
                     energy_1rank=one_rank.get("energy"))
            par.append(d)
            _write(docs, quick, rows, fits, par)
    _write(docs, quick, rows, fits, par)


def _write(docs: Path, quick: bool, rows, fits, par):
    out = {"machine": machine(), "rows": rows, "fits": fits, "two_ranks": par}
    stem = "scaling_quick" if quick else "scaling"
    atomic_text(docs / f"{stem}.json", json.dumps(out, indent=1, default=str))
    atomic_text(docs / f"{stem}.md", report(out))


def _table(head: list, body: list) -> list:
    return md_table([dict(zip(head, b)) for b in body], head).splitlines()


def _g(x, fmt="{:.3g}"):
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


def report(out: dict) -> str:
    lines = ["# Time per step against unknowns: plain LU and the Schur fieldsplit",
             "", f"Machine: {out['machine']}. Written by `python3 -m run.bench scaling`; each point "
             "is `python3 -m run.bench.profile_one --scene S --cells N | --refinement L --steps 3 "
             "--dt DT --set solver.linear=...` in a fresh process (LU: plain MUMPS LU every "
             "Newton iteration). Fixed surfaces (flow.motion = \"none\"): y = (q | mu). \"load\" is "
             "the 1-minute load average at the end of the point: a single rank runs MUMPS's "
             "BLAS on all cores, so up to the number of cores it is the point itself; above, "
             "another process ran and the time is an upper bound.", ""]
    head = ["ladder", "steps", "solver", "size", "unknowns", "s/step", "linear solve s",
            "newton", "krylov/newton", "peak MB", "kB/unknown", "load"]
    body = []
    for r in out["rows"]:
        if "error" in r:
            body.append([r["ladder"], r["steps_kind"], r["solver"], r["size"], "", r["error"],
                         "", "", "", "", "", ""])
            continue
        kpn = r["krylov"] / max(r["newton"], 1)
        body.append([r["ladder"], r["steps_kind"], r["solver"], r["size"], r["dofs"],
                     _g(r["per_step_s"]), _g(r["linear_solve_s"]), r["newton"], _g(kpn, "{:.1f}"),
                     _g(r["peak_rss_mb"], "{:.0f}"), _g(1024 * r["peak_rss_mb"] / r["dofs"], "{:.1f}"),
                     _g(r.get("load_1min"), "{:.1f}")])
    lines += _table(head, body) + [""]
    lines += ["## Fitted exponents (s/step ~ unknowns^p)", ""]
    lines += _table(["ladder", "steps", "solver", "p (all sizes)", "p (largest two)"],
                      [[f["ladder"], f["steps_kind"], f["solver"], _g(f["exponent"], "{:.2f}"),
                        _g(f["exponent_last_two"], "{:.2f}")] for f in out["fits"]]) + [""]
    lines += ["## Two ranks (large steps)", ""]
    lines += _table(["ladder", "solver", "size", "unknowns", "s/step (2 ranks)", "speed-up",
                       "krylov/newton", "energy rel. diff. to 1 rank"],
                      [[p["ladder"], p["solver"], p["size"], p.get("dofs", ""),
                        _g(p.get("per_step_s")), _g(p.get("speedup"), "{:.2f}"),
                        _g(p["krylov"] / max(p["newton"], 1), "{:.1f}") if "krylov" in p else
                        p.get("error", ""),
                        _g(abs(p["energy"] - p["energy_1rank"]) / abs(p["energy_1rank"]), "{:.1e}")
                        if p.get("energy") is not None and p.get("energy_1rank") else ""]
                       for p in out["two_ranks"]]) + [""]
    return "\n".join(lines) + "\n"
