"""Which time scheme buys accuracy cheapest: the work-precision diagram of the paper's 1D
scene (flat twist, P2, material gauge and the other consistent pairs), every scheme of
run.solvers.schemes.SCHEMES against tolerance, mesh and step cap, and the start-up of a run.

All runs are in this one process (like the members of a batch: the forms are compiled once,
after that each run finds them in the process and the disk cache), and are timed by their
own time-stepping wall clock. Errors are relative errors of the energy at t = 0.016, 1 and 10
against a reference computed here (400 P2 cells, BDF5, rtol = atol = 1e-11, steps <= 0.02,
error control on u and q: time.error_control = "differential"), checked by a second one with
BDF4; their difference bounds the reference error and is printed with the table.

The baseline (the settings of docs/accuracy.md that issue 10 quotes: BDF2, tolerance 1e-5,
100 cells) runs in the same command, so the ratios in docs/performance.md compare like with
like on the same machine and load.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from run.outdir import atomic_text
from run.output.formats import md_table

from .common import machine, run, scene

SNAP = (0.016, 1.0, 10.0)
KEYS = [f"E({t:g})" for t in SNAP]
TARGET = {"E(0.016)": 1e-5, "E(1)": 1e-5, "E(10)": 1e-2}
REF = dict(ny=400, scheme="bdf5", tol=1e-11, dt_max=0.02)
CHECK = dict(ny=400, scheme="bdf4", tol=1e-11, dt_max=0.02)
BASELINE = dict(ny=100, scheme="bdf2", tol=1e-5, dt_max=0.45)


def overrides(ny, scheme, tol, dt_max, gauge="material", error_control="all"):
    return [f"surface.cells=[4, {ny}]", "discretization.degree=2", f"time.scheme={scheme}",
            f"time.rtol={tol!r}", f"time.atol={tol!r}", f"time.dt_max={dt_max!r}",
            f"flow.gauge={gauge}", f"time.error_control={error_control}",
            f"output.times={list(SNAP)!r}", "time.t_end=10.0"]


def one(work: Path, gauge="material", error_control="all", **cfg) -> dict:
    name = "_".join(f"{v}" for v in (gauge, cfg["scheme"], cfg["ny"], cfg["tol"],
                                      cfg["dt_max"]))
    r = run(scene("flat_twist_1d", overrides(gauge=gauge, error_control=error_control,
                                             **cfg)), work / name)
    s = r.summary
    c = s.get("counters", {})
    E = {f"E({x['t']:g})": x["energy"] for x in s.get("snapshots", [])}
    return dict(cfg, gauge=gauge, status=r.status, steps=c.get("steps"),
                newton=c.get("newton_iterations"),
                stepping_s=s["wall_time_s"].get("time_stepping", math.nan),
                build_s=s["wall_time_s"].get("build_and_compile", math.nan), **E)


def errors(row: dict, ref: dict) -> dict:
    return {k: (abs(row[k] / ref[k] - 1.0) if row.get(k) is not None else math.nan)
            for k in KEYS}


def meets(err: dict) -> bool:
    return all(err[k] <= TARGET[k] for k in KEYS)


def startup(work: Path) -> dict:
    """Wall time of the user's command for a run with (almost) no steps, minus its time
    stepping: interpreter, imports (MPI, PETSc, DOLFINx), scene checks, mesh, cached forms,
    output folder. Three processes, the median."""
    root = Path(__file__).resolve().parents[2]
    walls = []
    for i in range(3):
        out = work / f"startup{i}"
        cmd = [sys.executable, "-m", "run", "run/scenes/flat_twist_1d.toml", "--out", str(out),
               "--overwrite", "--set", "discretization.degree=2", "--set", "time.t_end=1e-4",
               "--set", "output.vtk=false", "--set", "output.plots=false"]
        t0 = time.perf_counter()
        # the environment the process started with (a shell's): Open MPI, initialized here,
        # adds its singleton's PMIx variables (PMIX_RANK, ...) to the C environment, and a
        # child that inherits them takes itself for a rank under a launcher (no singleton
        # defaults, run.process.bootstrap) and connects to this process's PMIx server
        subprocess.run(cmd, cwd=root, capture_output=True, check=True, env=dict(os.environ))
        wall = time.perf_counter() - t0
        s = json.loads((out / "summary.json").read_text())
        walls.append((wall, wall - s["wall_time_s"]["time_stepping"],
                      s["wall_time_s"]["build_and_compile"]))
    walls.sort()
    w, st, b = walls[1]
    return {"process_s": w, "startup_s": st, "inside_run_s": b}


def main(quick: bool, docs: Path, work: Path):
    sfx = "_quick" if quick else ""
    gauges = ["material"] if quick else ["material", "upper", "lower", "jaumann"]
    schemes = ["euler", "bdf2", "bdf3", "bdf4", "bdf5"]
    tols = [1e-4, 1e-6, 1e-8] if quick else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9]
    meshes = [50] if quick else [50, 100]
    caps = [0.45, 0.2]
    t0 = time.perf_counter()
    refs, checks = {}, {}
    for g in gauges:
        rr = one(work, gauge=g, error_control="differential", **REF)
        rc = one(work, gauge=g, error_control="differential", **CHECK)
        refs[g] = {k: rr[k] for k in KEYS}
        checks[g] = errors(rc, refs[g])
    rows = []
    base = one(work, **BASELINE)
    base.update(role="baseline", **errors(base, refs["material"]))
    rows.append(base)
    for ny in meshes:
        for cap in caps:
            for sch in schemes:
                for tol in tols:
                    if sch == "euler" and tol < 1e-6:
                        continue    # (first order: 1e6 steps and more)
                    r = one(work, ny=ny, scheme=sch, tol=tol, dt_max=cap)
                    r.update(role="grid", **errors(r, refs["material"]))
                    rows.append(r)
    # the cheapest setting that meets the targets for every consistent pair: candidates in
    # the order of their cost on the material pair, each run for the other pairs in turn
    ok = sorted((r for r in rows if r["role"] == "grid" and r["status"] == "completed"
                 and meets(r)), key=lambda r: r["stepping_s"])
    best, per_model = None, []
    for cand in ok[:8]:
        cfg = {k: cand[k] for k in ("ny", "scheme", "tol", "dt_max")}
        trial = []
        for g in gauges:
            r = one(work, gauge=g, **cfg)
            r.update(role="per-model", **errors(r, refs[g]))
            trial.append(r)
            if not meets(r):
                break
        else:
            best, per_model = cand, trial
            break
        per_model += [dict(r, role="per-model (rejected candidate)") for r in trial]
    if best is not None:
        for g in gauges:
            b = one(work, gauge=g, **BASELINE)
            b.update(role="per-model baseline", **errors(b, refs[g]))
            per_model.append(b)
    st = startup(work)
    d = {"machine": machine(), "refs": refs, "checks": checks, "rows": rows,
         "per_model": per_model, "best": best, "startup": st,
         "bench_s": time.perf_counter() - t0}
    atomic_text(docs / f"schemes{sfx}.json", json.dumps(d, indent=1))
    plot(rows, docs / f"schemes{sfx}.png")
    atomic_text(docs / f"schemes{sfx}.md", report(d))


def plot(rows, path):
    from run.output import plots  # noqa: F401  (sets the Agg backend)
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    colors = {"euler": "tab:gray", "bdf2": "tab:blue", "bdf3": "tab:green",
              "bdf4": "tab:orange", "bdf5": "tab:red"}
    grid = [r for r in rows if r["role"] == "grid" and r["status"] == "completed"]
    for ax, k in zip(axes, KEYS):
        for (sch, ny, cap) in sorted({(r["scheme"], r["ny"], r["dt_max"]) for r in grid}):
            pts = sorted((r["stepping_s"], r[k]) for r in grid if (r["scheme"], r["ny"],
                         r["dt_max"]) == (sch, ny, cap) and r[k] > 0)
            if pts:
                x, y = zip(*pts)
                ax.loglog(x, y, "o-" if cap == 0.2 else "s--", color=colors.get(sch, "k"),
                          ms=3, lw=1, alpha=1.0 if ny == 50 else 0.5,
                          label=f"{sch}, {ny} cells, dt_max {cap}")
        b = [r for r in rows if r["role"] == "baseline"][0]
        ax.loglog([b["stepping_s"]], [b[k]], "k*", ms=10, label="baseline (bdf2, 1e-5)")
        ax.axhline(TARGET[k], color="k", lw=0.8, ls=":")
        ax.set_title(f"relative error of {k}", fontsize=9)
        ax.set_xlabel("time stepping [s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=5, ncol=2)
    fig.tight_layout()
    plots.save(fig, path)


def report(d) -> str:
    rows, best, st = d["rows"], d["best"], d["startup"]
    fmt = {k: (lambda v: f"{v:.1e}") for k in KEYS}
    fmt.update(tol=lambda v: f"{v:.0e}", stepping_s=lambda v: f"{v:.2f}")
    cols = ["scheme", "ny", "dt_max", "tol", "status", "steps", "newton", "stepping_s"] + KEYS
    out = [f"# Time schemes: accuracy per second\n\nMachine: {d['machine']}.\n",
           "Produced by `python3 -m run.bench schemes` (run/bench/schemes.py) in "
           f"{d['bench_s']:.0f} s. Scene: `run/scenes/flat_twist_1d.toml` (the paper's 1D "
           "scene), P2, consistent pairs, t = 0 to 10; relative errors of E at t = 0.016, 1, "
           "10 against a reference (400 P2 cells, BDF5, tolerance 1e-11, steps <= 0.02, "
           "`time.error_control = \"differential\"`). Reference check (BDF4 at the same "
           "settings), per model: " + "; ".join(
               f"{g}: " + ", ".join(f"{k} {v:.1e}" for k, v in c.items())
               for g, c in d["checks"].items()) + ".\n",
           "Targets (issue 10): E(0.016) and E(1) to 1e-5 and E(10) to 1e-2 in at most 1 s "
           "of time stepping.\n",
           "## Baseline and the cheapest setting that meets the targets\n"]
    base = [r for r in rows if r["role"] == "baseline"][0]
    sel = [base] + ([best] if best else [])
    out.insert(-1, "The best setting is the cheapest on the material pair among those that meet "
               "every target for all four consistent pairs.\n")
    out.append(md_table([dict(r, setting="baseline" if r is base else "best") for r in sel],
                        ["setting"] + cols, fmt=fmt))
    if best:
        out.append(f"\nThe best setting takes {best['stepping_s']:.2f} s of time stepping "
                   f"against {base['stepping_s']:.2f} s for the baseline (ratio "
                   f"{best['stepping_s'] / base['stepping_s']:.2f}), with errors "
                   + ", ".join(f"{k} {best[k]:.1e} (baseline {base[k]:.1e})" for k in KEYS)
                   + ".\n")
    if d["per_model"]:
        out.append("\n## Every consistent pair: rejected candidates (a pair missed a target), "
                   "the best setting, and the baseline\n")
        out.append(md_table(d["per_model"], ["gauge", "role", "scheme", "ny", "dt_max", "tol",
                                             "steps", "stepping_s"] + KEYS, fmt=fmt))
    out.append("\n## Start-up\n")
    out.append(f"`python3 -m run run/scenes/flat_twist_1d.toml` with almost no steps (median of "
               f"3 processes, warm form cache): {st['process_s']:.2f} s in all, of which "
               f"{st['startup_s']:.2f} s before and after the time stepping; "
               f"{st['inside_run_s']:.2f} s of it inside the run (scene, mesh, cached forms), "
               "the rest is the interpreter and the imports of MPI, PETSc, DOLFINx and UFL.\n")
    out.append("\n## Work-precision\n\n![work-precision](schemes.png)\n")
    out.append(md_table([r for r in rows if r["role"] == "grid"], cols, fmt=fmt))
    return "\n".join(out) + "\n"
