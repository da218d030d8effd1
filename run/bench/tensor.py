"""Fields of order 0 and 2: the flat Q-tensor scene's six consistent models, accuracy against
cost, hard cases, and the LdG-Helfrich sphere for two gauges (docs/tensor.md).

1. flat_qtensor_1d for the six consistent models: E at the snapshot times, steps, wall time.
2. Accuracy against cost: E(1) of the flat Q-tensor scene (jaumann) against a reference
   (P2, 800 cells, adaptive BDF2 at 1e-8), by degree and cells, adaptive implicit Euler
   (the scene's scheme) and BDF2.
3. Hard cases: isotropic melting (a > 0), a deep quench (a = -50, c = 100), defects that
   annihilate on the fixed sphere (strong noise: the count at the snapshots), the ill-posed
   Q-tensor pairs (stopped at t = 0; with the check off, the blow-up time against h), the
   material gauge with a fully upper time derivative, strong coupling to the shape (the
   LdG-Helfrich vesicle with weak bending), and the scalar Ginzburg-Landau vesicle.
4. The LdG-Helfrich sphere (run/extensions/ldg_helfrich.py, as a user runs it) for the
   material and the Jaumann gauge: energy per term at start and end, final shape (area and
   volume drift, reduced volume, displacement range), defect positions and their angles.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from run import scene as scene_mod
from run.outdir import atomic_text
from run.output.formats import md_table, read_energy_csv

from .common import machine, scene
from .curved import resumable
from .hard import analyse

ROOT = Path(__file__).resolve().parents[2]
SIX = ["material", "upper-upper", "lower-lower", "upper-lower", "lower-upper", "jaumann"]


def consistent(work: Path, quick: bool) -> list[dict]:
    rows = []
    for g in SIX:
        sc = scene("flat_qtensor_1d", [f"flow.gauge={g}"] + (["time.t_end=1"] if quick else []))
        r = resumable(sc, work / f"six_{g}")
        e = read_energy_csv(Path(r.out) / "energy.csv")
        row = {"model": f"{g}/{g}", "status": r.status, "steps": len(e["t"]) - 1,
               "wall_s": r.summary["wall_time_s"].get("time_stepping", float("nan"))}
        for t in sc.output.times:
            k = int(np.argmin(np.abs(e["t"] - t)))
            row[f"E({t:g})"] = float(e["energy"][k]) if abs(e["t"][k] - t) < 1e-9 + 1e-6 * t \
                else float("nan")
        rows.append(row)
    return rows


def accuracy(work: Path, quick: bool) -> list[dict]:
    # reference: P2, 800 cells, adaptive BDF2 at rtol = atol = 1e-8 (400 cells at 1e-7 agree
    # to 6e-7 relative)
    ref_sc = scene("flat_qtensor_1d", ["flow.gauge=jaumann", "time.t_end=1",
                                       "output.times=[1.0]", "discretization.degree=2",
                                       f"surface.cells=[4,{200 if quick else 800}]",
                                       "time.scheme=\"bdf2\"", "time.rtol=1e-8",
                                       "time.atol=1e-8"])
    ref = resumable(ref_sc, work / "acc_ref")
    if ref.status != "completed":
        raise RuntimeError(f"the reference run of the accuracy benchmark did not complete: "
                           f"{ref.summary.get('stop')}")
    E_ref = float(read_energy_csv(Path(ref.out) / "energy.csv")["energy"][-1])
    rows = []
    for deg in (1, 2):
        for n in ((25, 50, 100) if quick else (25, 50, 100, 200, 400)):
            for scheme, extra in (("euler", []), ("bdf2", ["time.scheme=\"bdf2\""])):
                sc = scene("flat_qtensor_1d", ["flow.gauge=jaumann", "time.t_end=1",
                                               "output.times=[1.0]",
                                               f"discretization.degree={deg}",
                                               f"surface.cells=[4,{n}]", "time.rtol=1e-4",
                                               "time.atol=1e-4"] + extra)
                r = resumable(sc, work / f"acc_p{deg}_{n}_{scheme}")
                e = read_energy_csv(Path(r.out) / "energy.csv")
                rows.append({"degree": deg, "cells": n, "scheme": scheme,
                             "dofs": r.summary["dofs"], "steps": len(e["t"]) - 1,
                             "error_E1": abs(float(e["energy"][-1]) - E_ref) / abs(E_ref),
                             "wall_s": r.summary["wall_time_s"].get("time_stepping")})
    return rows, E_ref


def _defects(out: Path) -> dict:
    f = Path(out) / "defects.csv"
    if not f.exists():
        return {}
    by_t = {}
    for r in list(csv.reader(f.open()))[1:]:
        by_t.setdefault(float(r[0]), []).append(float(r[4]))
    return {t: (len(c), sum(c)) for t, c in sorted(by_t.items())}


def hard(work: Path, quick: bool) -> list[dict]:
    cases = [
        ("isotropic melting (a = +0.5)", "flat_qtensor_1d", ["energy.a=0.5"], "S -> 0"),
        ("deep quench (a = -50, c = 100)", "flat_qtensor_1d",
         ["energy.a=-50", "energy.c=100"], "S_eq = 1, Landau 100x stiffer"),
        ("ill-posed (upper-upper, lower-lower)", "flat_qtensor_1d",
         ["flow.gauge=upper-upper", "flow.time_derivative=lower-lower"], "stopped at t = 0"),
        ("material gauge / upper-upper rate", "flat_qtensor_1d",
         ["flow.time_derivative=upper-upper"], "Psi = 0 against +(div V) q"),
        ("defects annihilate (noise 1.0)", "sphere_qtensor_fixed",
         ["field.noise=1.0", "time.t_end=100", "output.times=[0.0,1.0,10.0,100.0]"],
         "defect count at the snapshots"),
        ("scalar Ginzburg-Landau vesicle", "sphere_scalar", ["time.t_end=2"], "phase separation"),
    ]
    rows = []
    for name, sc_name, sets, note in cases:
        if quick and "annihilate" in name:
            sets = sets[:1] + ["time.t_end=10", "output.times=[0.0,1.0,10.0]"]
        sc = scene(sc_name, sets + (["time.t_end=1"] if quick and "flat" in sc_name else []))
        if "annihilate" in name:
            sc = scene_mod.with_changes(sc, {"output": {"vtk": False}})
        r = resumable(sc, work / ("hard_" + "".join(c if c.isalnum() else "_" for c in name)))
        a = analyse(r)
        d = _defects(r.out)
        extra = note
        if d:
            extra += ": " + ", ".join(f"t={t:g}: {n} ({c:+g})" for t, (n, c) in d.items())
        if "melting" in name or "quench" in name:
            Q = read_energy_csv(Path(r.out) / "energy.csv")
            extra += f"; E_landau(end) = {float(Q['E_landau'][-1]):.4g}"
        rows.append({"case": name, "outcome": a["outcome"], "stop": a["stop_kind"],
                     "t_reached": a["t_reached"], "E_final": a["E_final"],
                     "worst_rate_mismatch": a["worst_rate_mismatch"],
                     "energy_balance_error": a["energy_balance_error"], "note": extra,
                     "wall_s": r.summary["wall_time_s"].get("total")})
    # the ill-posed pair with the check off: the blow-up comes sooner on finer meshes
    for n in ((50, 100) if quick else (50, 100, 200)):
        sc = scene("flat_qtensor_1d", ["flow.gauge=upper-upper", "flow.time_derivative=lower-lower",
                                       "flow.check_well_posed=false", f"surface.cells=[4,{n}]",
                                       "time.t_end=0.1"])
        r = resumable(sc, work / f"hard_illposed_off_{n}")
        a = analyse(r)
        rows.append({"case": f"ill-posed, check off, {n} cells", "outcome": a["outcome"],
                     "stop": a["stop_kind"], "t_reached": a["t_reached"], "E_final": a["E_final"],
                     "worst_rate_mismatch": a["worst_rate_mismatch"],
                     "energy_balance_error": a["energy_balance_error"],
                     "note": "blow-up time against h", "wall_s": r.summary["wall_time_s"].get("total")})
    return rows


def script_run(out: Path, sets: list[str]) -> dict:
    """The extension script as a user runs it (a subprocess); its summary and files (with
    GAUGEFLOW_BENCH_RESUME=1 a completed run of the same settings is kept)."""
    import os
    f = out / "summary.json"
    if os.environ.get("GAUGEFLOW_BENCH_RESUME") == "1" and f.exists():
        s = json.loads(f.read_text())
        if s.get("status") == "completed" and s.get("bench_sets") == sets:
            return {"code": 0, "summary": s, "wall": s["wall_time_s"]["total"], "line": ""}
    script = ROOT / "run/extensions/ldg_helfrich.py"
    sc = ROOT / "run/scenes/sphere_ldg_helfrich.toml"
    cmd = [sys.executable, str(script), str(sc), "--out", str(out), "--overwrite",
           "--set", "output.plots=false"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    if s:
        s["bench_sets"] = sets
        atomic_text(out / "summary.json", json.dumps(s, indent=1))
    return {"code": p.returncode, "summary": s, "wall": wall, "line": p.stdout.strip()[-300:]}


def final_defects(out: Path):
    """(rows of defects.csv, the last time in it, the sorted pairwise angles in degrees of
    the defects at that time seen from their centroid: 109.5 for a tetrahedron)."""
    d = list(csv.reader((out / "defects.csv").open()))[1:] if (out / "defects.csv").exists() \
        else []
    t_last = max(float(x[0]) for x in d) if d else float("nan")
    P = np.array([[float(v) for v in x[1:4]] for x in d if float(x[0]) == t_last])
    ang = []
    if len(P) > 1:
        c = P - P.mean(axis=0)
        c /= np.linalg.norm(c, axis=1)[:, None]
        ang = sorted(float(np.degrees(np.arccos(np.clip(c[i] @ c[j], -1, 1))))
                     for i in range(len(c)) for j in range(i + 1, len(c)))
    return d, t_last, ang


def ldg(work: Path, quick: bool) -> list[dict]:
    rows = []
    # material and upper-upper: under normal motion G[V] = -v II is symmetric, so A[V] = 0 and
    # Jaumann coincides with material (up to the penalized tangential velocity)
    for g in ("material", "upper-upper"):
        out = work / f"ldg_{g}"
        sets = [f"flow.gauge={g}"] + (["time.t_end=2", "output.times=[0.0,2.0]"] if quick else [])
        res = script_run(out, sets)
        e = read_energy_csv(out / "energy.csv")
        terms = [k for k in e if k.startswith("E_")]
        d, t_last, ang = final_defects(out)
        geo = res["summary"].get("geometry") or {}
        rows.append({"gauge": g, "exit": res["code"], "status": res["summary"].get("status"),
                     "t_end": float(e["t"][-1]), "steps": len(e["t"]) - 1,
                     "E_start": {k[2:]: float(e[k][0]) for k in terms},
                     "E_end": {k[2:]: float(e[k][-1]) for k in terms},
                     "area_drift": float(e["area_drift"][-1]) if "area_drift" in e else None,
                     "reduced_volume": float(e["reduced_volume"][-1]) if "reduced_volume" in e
                     else None,
                     "ranges": {k: v for k, v in (res["summary"].get("final") or {}).items()
                                if k.endswith("_range")},
                     "defects": [dict(zip(("x", "y", "z", "charge"), map(float, x[1:5])))
                                 for x in d if float(x[0]) == t_last],
                     "angles": ang, "wall_s": res["wall"], "geometry": geo})
    return rows


def main(quick: bool, docs: Path, work: Path):
    t0 = time.perf_counter()
    six = consistent(work, quick)
    acc, E_ref = accuracy(work, quick)
    hc = hard(work, quick)
    lh = ldg(work, quick)
    sfx = "_quick" if quick else ""
    cols = ["model", "status", "steps", "wall_s"] + [k for k in six[0] if k.startswith("E(")]
    text = [f"# Fields of order 0 and 2 (`python3 -m run.bench tensor{' --quick' if quick else ''}`)",
            "", f"Machine: {machine()}. Total {time.perf_counter() - t0:.0f} s.", "",
            "## The flat Q-tensor scene, six consistent models",
            "", "`run/scenes/flat_qtensor_1d.toml` (P1, 100 cells, adaptive implicit Euler). On "
            "Q-tensors upper-lower, lower-upper and Jaumann are the same transport "
            "(gauges/tensor.py), so their rows agree to round-off.", "",
            md_table(six, cols, float_fmt=".10g"), "",
            "## Accuracy against cost (E(1), Jaumann)", "",
            f"Reference E(1) = {E_ref:.12g} (P2, {200 if quick else 800} cells, adaptive BDF2 at "
            "rtol = atol = 1e-8). "
            "rtol = atol = 1e-4 for the adaptive schemes; wall_s is the time stepping alone.", "",
            md_table(acc, ["degree", "cells", "scheme", "dofs", "steps", "error_E1", "wall_s"]),
            "", "## Hard cases", "",
            md_table(hc, ["case", "outcome", "stop", "t_reached", "E_final",
                          "worst_rate_mismatch", "energy_balance_error", "wall_s", "note"]),
            "", "## The LdG-Helfrich sphere (run/extensions/ldg_helfrich.py)", ""]
    for r in lh:
        text += [f"### gauge {r['gauge']} (exit {r['exit']}, {r['status']}, t = {r['t_end']:g}, "
                 f"{r['steps']} steps, {r['wall_s']:.0f} s)", "",
                 md_table([{"term": k, "start": r["E_start"][k], "end": r["E_end"][k]}
                           for k in r["E_start"]], ["term", "start", "end"], float_fmt=".6g"),
                 "", f"area drift {r['area_drift']}, reduced volume {r['reduced_volume']}, "
                 f"ranges {r['ranges']}", "",
                 "defects at the end: " + "; ".join(
                     f"({d['x']:.3f}, {d['y']:.3f}, {d['z']:.3f}) {d['charge']:+g}"
                     for d in r["defects"]),
                 "", "pairwise angles of the defects seen from the centroid: " +
                 ", ".join(f"{a:.1f}" for a in r["angles"]), ""]
    atomic_text(docs / f"tensor{sfx}.md", "\n".join(text) + "\n")
    atomic_text(docs / f"tensor{sfx}.json", json.dumps({"six": six, "accuracy": acc,
                                                       "E_ref": E_ref, "hard": hc, "ldg": lh},
                                                      indent=1, default=str))
