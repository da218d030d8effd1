"""The moving FO-Helfrich sphere: the fully implicit default step against the linearly implicit
schemes (run.solvers.schemes), by mesh level (docs/linear_implicit.{md,json}).

1. Fixed steps: ``STEPS`` steps of ``DT`` from t = 0 at icosphere levels 3, 4, 5 (642, 2 562,
   10 242 vertices; --quick: 3 and 4), each in a fresh process (run.bench.profile_one): time
   per step, Newton and Krylov iterations, factorization and assembly, peak memory and memory
   per unknown, E(t_end) (the accuracy: both schemes against each other), and the exponent
   of time per step against vertices fitted between consecutive levels.
2. Whole adaptive runs on level 3, t = 0 to ``T_WHOLE``: steps, Newton and Krylov
   iterations, wall time and E at the end.
3. The LdG-Helfrich vesicle (run/extensions/ldg_helfrich.py, 642 vertices, t = 0 to 100; as
   a user runs it) with the default and the linearly implicit Euler step: wall time, steps,
   the energy terms at the end and the defects' pairwise angles (--quick: t = 0 to 2).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from run.outdir import atomic_text
from run.output.formats import md_table

from .common import machine, profile_process
from .tensor import final_defects, script_run

SCENE = "sphere_fo_helfrich"
STEPS, DT = 3, 1e-4
T_WHOLE = 0.5
VARIANTS = {  # name -> profile_one --set overrides
    "euler (default: Newton, matrix-free GMRES, reused LU)": [],
    "linear-euler (matrix-free)": ["time.scheme=linear-euler"],
    "linear-euler (assembled, fresh LU + Woodbury)": [
        "time.scheme=linear-euler", "solver.jacobian=assembled",
        "solver.reuse_preconditioner=1"],
}
VERTICES = {3: 642, 4: 2562, 5: 10242, 6: 40962, 7: 163842}


def _sets(sets):
    return [a for s in sets for a in ("--set", s)]


def _fixed(levels):
    rows = []
    for level in levels:
        for name, sets in VARIANTS.items():
            r = profile_process(["--scene", SCENE, "--refinement", str(level), "--steps",
                                 str(STEPS), "--dt", repr(DT)] + _sets(sets))
            r.update(variant=name, level=level, vertices=VERTICES[level])
            rows.append(r)
            print(f"  level {level} {name}: {r.get('per_step_s', r.get('error'))}",
                  flush=True)
    return rows


def _whole():
    rows = []
    for name, sets in VARIANTS.items():
        r = profile_process(["--scene", SCENE, "--t-end", repr(T_WHOLE)] + _sets(sets))
        r.update(variant=name)
        rows.append(r)
        print(f"  whole run {name}: {r.get('stepping_s', r.get('error'))}", flush=True)
    return rows


def _ldg(work: Path, quick: bool):
    rows = []
    for name, sets in (("euler (default)", []), ("linear-euler", ["time.scheme=linear-euler"])):
        out = work / f"ldg_{sets[0].split('=')[1] if sets else 'euler'}"
        res = script_run(out, sets + ["output.vtk=false"]
                         + (["time.t_end=2", "output.times=[0.0,2.0]"] if quick else []))
        s = res["summary"]
        _, t_last, ang = final_defects(out)
        rows.append({"variant": name, "exit": res["code"], "status": s.get("status"),
                     "t_end": t_last, "counters": s.get("counters", {}),
                     "stepping_s": (s.get("wall_time_s") or {}).get("time_stepping"),
                     "E_end": {k: v for k, v in (s.get("final") or {}).items()
                               if k.startswith("E_") or k == "energy"},
                     "angles": ang})
        print(f"  LdG-Helfrich {name}: {rows[-1]['stepping_s']}", flush=True)
    return rows


def _exponents(rows):
    """log(t2/t1)/log(N2/N1) of time per step between consecutive levels, per variant."""
    out = {}
    for name in VARIANTS:
        rs = sorted((r for r in rows if r["variant"] == name and "per_step_s" in r),
                    key=lambda r: r["level"])
        out[name] = [(a["level"], b["level"],
                      math.log(b["per_step_s"] / a["per_step_s"])
                      / math.log(b["vertices"] / a["vertices"])) for a, b in zip(rs, rs[1:])]
    return out


def main(quick: bool, docs: Path, work: Path):
    levels = (3, 4) if quick else (3, 4, 5)
    fixed = _fixed(levels)
    whole = [] if quick else _whole()
    ldg = _ldg(work, quick)
    suffix = "_quick" if quick else ""
    atomic_text(docs / f"linear_implicit{suffix}.json",
                json.dumps({"fixed": fixed, "whole": whole, "ldg": ldg, "machine": machine()},
                           indent=1))
    default = next(iter(VARIANTS))
    lines = [f"# Linearly implicit steps on the moving FO-Helfrich sphere ({machine()})", "",
             f"Command: `python3 -m run.bench steps{' --quick' if quick else ''}`. Scene "
             f"`run/scenes/{SCENE}.toml` (all terms, area penalty, full motion, material "
             "observer). Times are single measurements on a 2-core machine; `load` is the "
             "1-minute load average when each run ended (above 1: another process shared "
             "the cores).", "",
             f"## {STEPS} fixed steps of {DT:g} from t = 0", ""]
    head = ["level", "vertices", "unknowns", "variant", "s/step", "ratio to default",
            "Newton", "Krylov", "factorization s", "assembly s", "peak MB", "kB/unknown",
            "E(t_end)", "load"]
    body = []
    for r in fixed:
        if "per_step_s" not in r:
            body.append(dict(zip(head, [r["level"], r["vertices"], "", r["variant"],
                                        r.get("error", "?")])))
            continue
        ref = next((d for d in fixed if d["level"] == r["level"] and d["variant"] == default
                    and "per_step_s" in d), None)
        body.append(dict(zip(head, [r["level"], r["vertices"], r["dofs"], r["variant"],
                     f"{r['per_step_s']:.2f}",
                     f"{ref['per_step_s'] / r['per_step_s']:.2f}" if ref else "",
                     r["newton"], r["krylov"], f"{r['factorization_s']:.1f}",
                     f"{r['assembly_s']:.1f}", f"{r['peak_rss_mb']:.0f}",
                     f"{r['peak_rss_mb'] * 1024 / r['dofs']:.1f}", f"{r['energy']:.12g}",
                     f"{r['load_1min']:.1f}"])))
    lines += [md_table(body, head), "", "Fitted exponents of time per step against vertices "
                                     "(consecutive levels):", ""]
    for name, ex in _exponents(fixed).items():
        lines.append(f"- {name}: " + ", ".join(f"levels {a}-{b}: N^{e:.2f}" for a, b, e in ex))
    if whole:
        lines += ["", f"## Whole adaptive runs, level 3, t = 0 to {T_WHOLE:g}", ""]
        head = ["variant", "steps", "Newton", "Krylov", "time stepping s", "ratio to default",
                "E(t_end)", "load"]
        ref = next((w for w in whole if w["variant"] == default and "stepping_s" in w), None)
        body = [dict(zip(head, [w["variant"], w.get("steps", ""), w.get("newton", ""), w.get("krylov", ""),
                 f"{w['stepping_s']:.1f}" if "stepping_s" in w else w.get("error", "?"),
                 f"{ref['stepping_s'] / w['stepping_s']:.2f}" if ref and "stepping_s" in w
                 else "", f"{w['energy']:.8g}" if "energy" in w else "",
                 f"{w.get('load_1min', float('nan')):.1f}"])) for w in whole]
        lines += [md_table(body, head)]
    lines += ["", "## The LdG-Helfrich vesicle (run/extensions/ldg_helfrich.py "
              "run/scenes/sphere_ldg_helfrich.toml, 642 vertices)", ""]
    head = ["variant", "exit", "t_end", "steps", "Newton", "Krylov", "failed solves",
            "time stepping s", "ratio to default", "energy", "defect angles (deg)"]
    ref = ldg[0].get("stepping_s")
    body = [dict(zip(head, [r["variant"], r["exit"], r["t_end"], r["counters"].get("steps"),
                            r["counters"].get("newton_iterations"),
                            r["counters"].get("linear_iterations"),
                            r["counters"].get("failed_nonlinear_solves"),
                            f"{r['stepping_s']:.1f}" if r["stepping_s"] else "",
                            f"{ref / r['stepping_s']:.2f}" if ref and r["stepping_s"] else "",
                            f"{r['E_end'].get('energy', float('nan')):.8g}",
                            ", ".join(f"{a:.1f}" for a in r["angles"])])) for r in ldg]
    lines += [md_table(body, head)]
    atomic_text(docs / f"linear_implicit{suffix}.md", "\n".join(lines) + "\n")
