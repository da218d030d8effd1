"""Form compilation per scene family, in the first, second and third process on one new JIT
cache (docs/compile.{md,json}): every shipped scene is started in its own process with
GAUGEFLOW_JIT_CACHE pointing to a fresh folder, stopped after one step, and started twice
more with the same cache. Each Debian release writes its own entry of docs/compile.json
(the other one's is kept) and docs/compile.md shows both.

Measured per process: summary.json's wall_time_s.form_compilation (FFCx, the C compiler,
loading the modules of the problem's forms), the whole process's wall time, and how many
modules it added to the cache (``X.c.cached`` files: forms, expressions, elements, also those
compiled outside form_compilation, e.g. the solvers' forms). A second or third process that
adds a module compiled something again; on DOLFINx 0.5 that was FFCx 0.5 rewriting the mesh's
coordinate element on a cache miss (run.process.compat.create_mesh)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from run.outdir import atomic_text
from run.output.formats import md_table

from .common import machine

ROOT = Path(__file__).resolve().parents[2]
SCENES = ["flat_twist_1d", "flat_twist_2d", "flat_qtensor_1d", "sphere_mcf",
          "ellipsoid_willmore", "sphere_fo_fixed", "sphere_fo_helfrich", "torus_fo_helfrich",
          "mesh_file", "sphere_qtensor_fixed", "sphere_scalar", "sphere_ldg_helfrich"]
EXTENSIONS = {"sphere_ldg_helfrich": "run/extensions/ldg_helfrich.py"}
ORDINALS = ("first", "second", "third")
TIMEOUT = 1800.0      # s per process (the slowest family compiles for about a minute)


def _modules(cache: Path) -> set[str]:
    return {p.name for p in cache.glob("*.c.cached")}


def _once(name: str, cache: Path, out: Path) -> dict:
    scene = ROOT / "run/scenes" / f"{name}.toml"
    entry = [str(ROOT / EXTENSIONS[name])] if name in EXTENSIONS else ["-m", "run"]
    cmd = [sys.executable] + entry + [str(scene), "--out", str(out), "--overwrite",
                                      "--set", "limits.max_steps=1", "--set", "output.vtk=false",
                                      "--set", "output.plots=false"]
    env = dict(os.environ, GAUGEFLOW_JIT_CACHE=str(cache))
    before = _modules(cache)
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=TIMEOUT)
        code = p.returncode
    except subprocess.TimeoutExpired:
        code = "timeout"
    wall = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return {"code": code, "wall": wall, "new": len(_modules(cache) - before),
            "compile": (s.get("wall_time_s") or {}).get("form_compilation"),
            "dofs": s.get("dofs"), "stop": (s.get("stop") or {}).get("kind")}


def measure(name: str, work: Path) -> dict:
    row = {"scene": name, "load": os.getloadavg()[0]}   # (2 shared cores: times follow it)
    with tempfile.TemporaryDirectory(prefix="gaugeflow-jit-") as cache:
        runs = [_once(name, Path(cache), work / f"{name}_{o}") for o in ORDINALS]
    row["dofs"] = runs[0]["dofs"]
    for o, r in zip(ORDINALS, runs):
        row[f"compile_{o}_s"] = r["compile"]
        row[f"process_{o}_s"] = r["wall"]
        row[f"modules_{o}"] = r["new"]
    bad = [f"{o}: {r['stop'] or r['code']}" for o, r in zip(ORDINALS, runs)
           if r["stop"] not in (None, "max-steps")]
    row["ok"] = "yes" if not bad else "; ".join(bad)
    return row


COLS = ["scene", "dofs", "load"] + [f"compile_{o}_s" for o in ORDINALS] + \
    [f"modules_{o}" for o in ORDINALS] + [f"process_{o}_s" for o in ORDINALS] + ["ok"]


def render(results: dict) -> str:
    text = ["# Form compilation per scene family (`python3 -m run.bench compile`)", "",
            "Every shipped scene in three processes, one after the other, on one new JIT cache "
            "(`GAUGEFLOW_JIT_CACHE`), each stopped after one step. compile = summary.json "
            "wall_time_s.form_compilation (FFCx + C compiler + loading the problem's forms); "
            "modules = entries the process added to the cache (forms, expressions, elements, "
            "including those compiled outside form_compilation); process = the whole process "
            "(imports, mesh, compilation, one step, output); load = the machine's 1-minute load "
            "average when the first process started (2 cores, shared: the first compilation "
            "is mostly the C compiler and slows down in proportion). A second or third "
            "process that adds modules compiled again.", ""]
    for key in sorted(results):
        res = results[key]
        text += [f"## {key.replace('debian', 'Debian ')}", "", f"Machine: {res['machine']}.",
                 f"Measured {res['date']}.", "", md_table(res["rows"], COLS), ""]
    return "\n".join(text)


def main(quick: bool, docs: Path, work: Path):
    rows = []
    for name in (SCENES[:3] if quick else SCENES):
        row = measure(name, work)
        rows.append(row)
        times = " / ".join("-" if row[f"compile_{o}_s"] is None else f"{row[f'compile_{o}_s']:.2f}"
                           for o in ORDINALS)
        mods = " / ".join(str(row[f"modules_{o}"]) for o in ORDINALS)
        print(f"  {name}: compile {times} s, modules {mods}, {row['ok']}", flush=True)
    deb = Path("/etc/debian_version").read_text().strip().split(".")[0]
    stem = "compile_quick" if quick else "compile"
    path = docs / f"{stem}.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    results[f"debian{deb}"] = {"machine": machine(), "date": time.strftime("%Y-%m-%d"),
                               "rows": rows}
    atomic_text(path, json.dumps(results, indent=1) + "\n")
    atomic_text(docs / f"{stem}.md", render(results))
