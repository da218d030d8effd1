"""Closed curved surfaces: accuracy against cost, hard cases, time per step (docs/curved.md).

1. Accuracy against cost: mean curvature flow of the unit sphere (error of A(0.2)/A(0)
   against 1 - 4t = 0.2) and the Willmore energy of the round sphere (E_H against 8 pi kappa,
   at t = 0 and after relaxing to the discrete equilibrium), by icosphere level, geometry
   degree and unknowns' degree, with the wall time of the run.
2. Hard cases: near-extinction MCF, a strongly elongated ellipsoid, large kappa/K and K/kappa
   ratios, a random field on a deforming sphere, a mesh that degenerates: each completes with
   its energy law or stops cleanly with the reason.
3. Time per step against unknowns for the FO-Helfrich sphere (P1 and P2, several levels),
   fixed steps, with Newton and GMRES iterations and the share of Jacobian assembly.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from run import scene as scene_mod
from run.outdir import atomic_text
from run.output.formats import md_table, read_energy_csv

from .common import machine, run
from .hard import analyse

QUIET = {"vtk": False, "plots": False, "progress": 1e9, "times": []}


def resumable(sc, out: Path):
    """run(sc, out), or with GAUGEFLOW_BENCH_RESUME=1 the finished run already in ``out``
    (same scene, completed or stopped): a long benchmark cut short is finished without
    recomputing its cases."""
    import json
    import os
    from types import SimpleNamespace
    from run.process.errors import RunStopped
    f = Path(out) / "summary.json"
    if os.environ.get("GAUGEFLOW_BENCH_RESUME") == "1" and f.exists():
        s = json.loads(f.read_text())
        if s.get("scene") == json.loads(json.dumps(sc.as_dict())) and s.get("status") in (
                "completed", "stopped") and "total" in s.get("wall_time_s", {}) and \
                (s.get("stop") or {}).get("kind") != "killed":
            stop = RunStopped(s["stop"]["kind"], s["stop"]["message"], s["stop"].get("t")) \
                if s.get("stop") else None
            return SimpleNamespace(out=out, summary=s, status=s["status"], stop=stop,
                                   wall=s["wall_time_s"], problem=None)
    return run(sc, out)


def make(**sections):
    data = {"output": dict(QUIET)}
    for sec, table in sections.items():
        data.setdefault(sec, {}).update(table)
    return scene_mod.validate(data)


def _sphere(level, gdeg, deg, **more):
    s = {"surface": {"kind": "sphere", "refinement": level, "geometry_degree": gdeg},
         "discretization": {"degree": deg}}
    for k, v in more.items():
        s.setdefault(k, {}).update(v)
    return s


# -- 1. accuracy against cost --------------------------------------------------------------------
def accuracy(work: Path, quick: bool) -> list[dict]:
    rows = []
    levels = (1, 2, 3) if quick else (1, 2, 3, 4)
    for gdeg, deg in ((1, 1), (2, 2), (1, 2)):
        for lv in levels:
            sc = make(**_sphere(lv, gdeg, deg, field={"kind": "none"}, energy={"sigma": 1.0},
                                time={"t_end": 0.2, "dt": 5e-4, "adaptive": False,
                                      "scheme": "bdf2"}))
            r = resumable(sc, work / f"mcf_l{lv}_g{gdeg}_p{deg}")
            e = read_energy_csv(Path(r.out) / "energy.csv")
            rows.append({"flow": "MCF", "level": lv, "geometry": gdeg, "degree": deg,
                         "dofs": r.summary["dofs"],
                         "error": abs(e["area"][-1] / e["area"][0] - 0.2),
                         "quantity": "A(0.2)/A(0) - 0.2",
                         "wall_s": r.summary["wall_time_s"]["time_stepping"],
                         "compile_s": r.summary["wall_time_s"]["form_compilation"]})
            print(f"  MCF  level {lv} geometry P{gdeg} P{deg}: error {rows[-1]['error']:.3g}, "
                  f"{rows[-1]['wall_s']:.2f} s", flush=True)
    for gdeg, deg in ((1, 1), (2, 2), (1, 2)):
        for lv in levels:
            sc = make(**_sphere(lv, gdeg, deg, field={"kind": "none"}, energy={"kappa": 1.0},
                                time={"t_end": 0.1, "dt": 1e-4, "dt_max": 0.02}))
            r = resumable(sc, work / f"willmore_l{lv}_g{gdeg}_p{deg}")
            e = read_energy_csv(Path(r.out) / "energy.csv")
            target = 8 * math.pi
            rows.append({"flow": "Willmore", "level": lv, "geometry": gdeg, "degree": deg,
                         "dofs": r.summary["dofs"],
                         "error": abs(e["energy"][-1] - target) / target,
                         "error_t0": abs(e["energy"][0] - target) / target,
                         "quantity": "E_H(0.1)/(8 pi) - 1",
                         "wall_s": r.summary["wall_time_s"]["time_stepping"],
                         "compile_s": r.summary["wall_time_s"]["form_compilation"]})
            print(f"  Willmore level {lv} geometry P{gdeg} P{deg}: error {rows[-1]['error']:.3g}"
                  f" (t=0: {rows[-1]['error_t0']:.3g}), {rows[-1]['wall_s']:.2f} s", flush=True)
    return rows


# -- 2. hard cases ---------------------------------------------------------------------------------
def hard_cases(quick: bool):
    fo = {"field": {"initial": ["1", "0", "0.8*x"]}, "flow": {"gauge": "jaumann"}}
    lv = 2 if quick else 3
    return [
        ("near-extinction MCF", "the unit sphere under surface tension to t = 0.249 (extinction "
         "at 0.25: the radius falls to 0.03)",
         {"surface": {"kind": "sphere", "refinement": lv}, "field": {"kind": "none"},
          "energy": {"sigma": 1.0}, "time": {"t_end": 0.249, "dt": 1e-3, "dt_max": 0.005}}),
        ("elongated ellipsoid", "Willmore flow of an ellipsoid with axes [1, 1, 3]",
         {"surface": {"kind": "ellipsoid", "axes": [1.0, 1.0, 3.0], "refinement": lv},
          "field": {"kind": "none"}, "energy": {"kappa": 1.0},
          "time": {"t_end": 1.0, "dt": 1e-4, "dt_max": 0.05}}),
        ("kappa/K = 1000", "FO-Helfrich sphere, kappa = 10, K = 0.01 (bending dominates)",
         {"surface": {"kind": "sphere", "refinement": lv}, "energy": {"K": 0.01, "omega": 1.0,
                                                                      "kappa": 10.0},
          "time": {"t_end": 0.5, "dt": 1e-4, "dt_max": 0.05}, **fo}),
        ("K/kappa = 100", "FO-Helfrich sphere, K = 1, kappa = 0.01 (the field's stresses "
         "deform a soft membrane)",
         {"surface": {"kind": "sphere", "refinement": lv}, "energy": {"K": 1.0, "omega": 1.0,
                                                                      "kappa": 0.01},
          "time": {"t_end": 0.5, "dt": 1e-4, "dt_max": 0.05}, **fo}),
        ("random field, deforming sphere", "noise 0.5 on a rotation field, full motion: "
         "grid-scale stresses drag the Lagrangian mesh (stops when an angle < 1 degree)",
         {"surface": {"kind": "sphere", "refinement": lv},
          "field": {"initial": ["-y", "x", "0"], "noise": 0.5, "seed": 1},
          "energy": {"K": 0.1, "omega": 1.0},
          "time": {"t_end": 1.0, "dt": 1e-4, "dt_max": 0.05}}),
        ("random field, normal motion", "the same with flow.motion = normal",
         {"surface": {"kind": "sphere", "refinement": lv},
          "field": {"initial": ["-y", "x", "0"], "noise": 0.5, "seed": 1},
          "energy": {"K": 0.1, "omega": 1.0}, "flow": {"motion": "normal"},
          "time": {"t_end": 1.0, "dt": 1e-4, "dt_max": 0.05}}),
    ]


def hard(work: Path, quick: bool) -> list[dict]:
    out = []
    for name, what, sections in hard_cases(quick):
        t0 = time.perf_counter()
        r = resumable(make(**sections), work / ("hard_" + name.replace(" ", "_").replace("/", "_")
                                          .replace(",", "")))
        a = analyse(r)
        e = read_energy_csv(Path(r.out) / "energy.csv")
        a.update(case=name, what=what, wall_s=r.wall.get("total", time.perf_counter() - t0),
                 min_angle=float(np.min(e["min_angle_deg"])) if "min_angle_deg" in e else None,
                 stop=(r.stop.args[1] if r.stop is not None and len(r.stop.args) > 1
                       else (str(r.stop) if r.stop else "")))
        out.append(a)
        print(f"  {name}: {a['outcome']} at t = {a['t_reached']:.4g} ({a['wall_s']:.0f} s)",
              flush=True)
    return out


# -- 3. time per step --------------------------------------------------------------------------------
def scaling(work: Path, quick: bool) -> list[dict]:
    # (level 4 with P2, 184 000 unknowns, took 12 GB for its LU and minutes per factorization)
    cases = [(3, 1), (4, 1), (3, 2)] if quick else [(3, 1), (4, 1), (5, 1), (2, 2), (3, 2)]
    out = []
    for lv, deg in cases:
        for jac in ("matrix-free", "assembled"):
            if jac == "assembled" and (lv, deg) not in ((3, 1), (4, 1), (2, 2), (3, 2)):
                continue
            # P2 unknowns on curved (6-node) triangles: on flat ones the P2 curvature of the
            # facets oscillates (E_H 2.5x too large at t = 0, docs/curved.md)
            sc = make(surface={"kind": "sphere", "refinement": lv, "geometry_degree": deg},
                      field={"initial": ["1", "0", "0.8*x"]},
                      energy={"K": 0.1, "omega": 1.0, "kappa": 0.1},
                      flow={"gauge": "jaumann"}, constraints={"area": True},
                      discretization={"degree": deg}, solver={"jacobian": jac},
                      time={"t_end": 5e-3, "dt": 1e-3, "adaptive": False})
            r = resumable(sc, work / f"step_l{lv}_p{deg}_{jac}")
            s = r.summary
            c = s["counters"]
            steps = max(c["steps"], 1)
            out.append({"level": lv, "vertices": 10 * 4 ** lv + 2, "degree": deg,
                        "jacobian": jac, "dofs": s["dofs"],
                        "s_per_step": s["wall_time_s"]["time_stepping"] / steps,
                        "newton_per_step": c["newton_iterations"] / steps,
                        "gmres_per_newton": c["linear_iterations"]
                        / max(c["newton_iterations"], 1),
                        "preconditioner_builds": c["preconditioner_builds"],
                        "compile_s": s["wall_time_s"]["form_compilation"]})
            print(f"  level {lv} P{deg} {jac}: {s['dofs']} dofs, "
                  f"{out[-1]['s_per_step']:.2f} s/step", flush=True)
    return out


# -- 4. the FO-Helfrich sphere scene: full against normal motion, material against Jaumann --------
def fo_helfrich(work: Path, quick: bool) -> list[dict]:
    """run/scenes/sphere_fo_helfrich.toml for flow.motion in {full, normal} and the consistent
    material and Jaumann pairs: energy per term at t = 0 and at the end, final shape (aspect
    ratio of the inertia ellipsoid of the nodes, area, volume, reduced volume), defects."""
    from .common import scene
    out = []
    for motion in ("full", "normal"):
        for gauge in ("material", "jaumann"):
            over = [f"flow.motion={motion}", f"flow.gauge={gauge}"]
            if quick:
                over += ["time.t_end=0.5", "surface.refinement=2"]
            r = run(scene("sphere_fo_helfrich", over), work / f"foh_{motion}_{gauge}")
            e = read_energy_csv(Path(r.out) / "energy.csv")
            p = r.problem
            X = p.Vc.tabulate_dof_coordinates()[:, :3] + p.block("u")
            Xc = X - X.mean(axis=0)
            ev = np.linalg.eigvalsh(Xc.T @ Xc / len(Xc))
            row = {"motion": motion, "gauge": gauge, "t_end": float(e["t"][-1]),
                   "status": r.status, "wall_s": r.wall["total"],
                   "aspect": float(math.sqrt(ev[-1] / ev[0])),
                   "area": float(e["area"][-1]), "area_drift": float(e["area_drift"][-1]),
                   "volume": float(e["volume"][-1]),
                   "reduced_volume": float(e["reduced_volume"][-1]),
                   "min_angle": float(e["min_angle_deg"][-1])}
            for k in ("E_frank_oseen", "E_extrinsic", "E_double_well", "E_helfrich"):
                row[k + "_0"] = float(e[k][0])
                row[k + "_end"] = float(e[k][-1])
            row["energy_0"], row["energy_end"] = float(e["energy"][0]), float(e["energy"][-1])
            d = r.snapshots.states[-1].get("defects", []) if r.snapshots.states else []
            row["defects"] = "; ".join(f"{x['charge']:+d} at ({x['x']:.3f}, {x['y']:.3f}, "
                                      f"{x['z']:.3f})" for x in d)
            if len(d) == 2:
                a = np.array([d[0][k] for k in "xyz"])
                b = np.array([d[1][k] for k in "xyz"])
                row["defect_angle"] = float(np.degrees(np.arccos(
                    a @ b / np.linalg.norm(a) / np.linalg.norm(b))))
            out.append(row)
            print(f"  {motion} {gauge}: E {row['energy_0']:.5g} -> {row['energy_end']:.5g}, "
                  f"aspect {row['aspect']:.4f}, {row['wall_s']:.0f} s", flush=True)
    return out


def _fit(rows, deg, jac):
    pts = [(r["dofs"], r["s_per_step"]) for r in rows if r["degree"] == deg
           and r["jacobian"] == jac]
    if len(pts) < 2:
        return None
    n, t = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(n, t, 1)[0])


def main(quick: bool, docs: Path, work: Path):
    print("accuracy against cost", flush=True)
    acc = accuracy(work, quick)
    print("hard cases", flush=True)
    hc = hard(work, quick)
    print("time per step", flush=True)
    sc = scaling(work, quick)
    print("the FO-Helfrich sphere", flush=True)
    foh = fo_helfrich(work, quick)
    text = ["# Closed curved surfaces: accuracy, hard cases, time per step\n",
            f"`python3 -m run.bench curved{' --quick' if quick else ''}` on {machine()}, "
            f"1 rank.\n",
            "## Accuracy against cost\n",
            "MCF: error of A(0.2)/A(0) against the exact 0.2 (BDF2, tau = 5e-4, so the time "
            "error is ~1e-6); Willmore: |E_H - 8 pi|/(8 pi) of the round sphere at t = 0 "
            "(the faceted sphere) and after relaxing to t = 0.1 (the discrete equilibrium). "
            "`wall_s` is the time stepping alone; forms are compiled once per family.\n",
            md_table(acc, ["flow", "level", "geometry", "degree", "dofs", "error",
                           "error_t0", "wall_s", "compile_s"]),
            "\n## Hard cases\n",
            "Each case completes (to t_end, energy law holding) or stops cleanly with the "
            "reason; `min_angle` is the smallest angle of the Lagrangian mesh over the run.\n",
            md_table(hc, ["case", "what", "outcome", "t_reached", "stop_kind",
                          "worst_rate_mismatch", "energy_balance_error", "monotone",
                          "min_angle", "wall_s"]),
            "\n## Time per step (FO-Helfrich sphere with area constraint, tau = 1e-3)\n",
            md_table(sc, ["level", "vertices", "degree", "jacobian", "dofs", "s_per_step",
                          "newton_per_step", "gmres_per_newton", "preconditioner_builds",
                          "compile_s"])]
    text += ["\n## run/scenes/sphere_fo_helfrich.toml: full and normal motion, material and "
             "Jaumann\n",
             "Energy per term at t = 0 and at the end; the final shape (aspect ratio of the "
             "inertia ellipsoid of the nodes, area with its drift under the penalty, enclosed "
             "and reduced volume, smallest mesh angle); the defects at the end.\n",
             md_table(foh, ["motion", "gauge", "t_end", "status", "energy_0", "energy_end",
                            "E_frank_oseen_0", "E_frank_oseen_end", "E_extrinsic_0",
                            "E_extrinsic_end", "E_double_well_0", "E_double_well_end",
                            "E_helfrich_0", "E_helfrich_end", "wall_s"],
                      float_fmt=".5g"),
             "",
             md_table(foh, ["motion", "gauge", "aspect", "area", "area_drift", "volume",
                            "reduced_volume", "min_angle", "defects", "defect_angle"],
                      float_fmt=".5g")]
    for deg in (1, 2):
        for jac in ("matrix-free", "assembled"):
            k = _fit(sc, deg, jac)
            if k is not None:
                text.append(f"\nP{deg}, {jac}: time per step ~ N^{k:.2f} (fit over the "
                            "levels above).")
    name = "curved_quick.md" if quick else "curved.md"
    atomic_text(docs / name, "\n".join(text) + "\n")
