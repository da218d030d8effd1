"""Form compilation per scene family, first run (an empty JIT cache) and cached
(docs/compile_<debian>.md): every shipped scene is started in its own process with
GAUGEFLOW_JIT_CACHE pointing to a fresh folder, stopped after one step, and started twice
more with the same cache. (On Debian 12 / DOLFINx 0.5 some forms are compiled again in
every process: one of them, the velocity functional L_V of sphere_mcf, had a different UFL
signature in two consecutive processes, and every run adds a module to the cache; the cause
is not found yet (issue 10). Debian 13 caches everything.) The times are summary.json's wall_time_s.form_compilation (FFCx, the C
compiler, loading the modules) and the whole process's wall time."""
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


def _once(name: str, cache: Path, out: Path) -> dict:
    scene = ROOT / "run/scenes" / f"{name}.toml"
    entry = [str(ROOT / EXTENSIONS[name])] if name in EXTENSIONS else ["-m", "run"]
    cmd = [sys.executable] + entry + [str(scene), "--out", str(out), "--overwrite",
                                      "--set", "limits.max_steps=1", "--set", "output.vtk=false",
                                      "--set", "output.plots=false"]
    env = dict(os.environ, GAUGEFLOW_JIT_CACHE=str(cache))
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return {"code": p.returncode, "wall": wall,
            "compile": (s.get("wall_time_s") or {}).get("form_compilation"),
            "dofs": s.get("dofs"), "stop": (s.get("stop") or {}).get("kind")}


def main(quick: bool, docs: Path, work: Path):
    rows = []
    for name in (SCENES[:3] if quick else SCENES):
        with tempfile.TemporaryDirectory(prefix="gaugeflow-jit-") as cache:
            first = _once(name, Path(cache), work / f"{name}_first")
            cached = _once(name, Path(cache), work / f"{name}_cached")
            third = _once(name, Path(cache), work / f"{name}_third")
        rows.append({"scene": name, "dofs": first["dofs"],
                     "compile_first_s": first["compile"], "process_first_s": first["wall"],
                     "compile_cached_s": cached["compile"], "process_cached_s": cached["wall"],
                     "compile_third_s": third["compile"], "process_third_s": third["wall"],
                     "ok": "yes" if first["stop"] in (None, "max-steps") and
                     cached["stop"] in (None, "max-steps") else f"{first['stop']}/{cached['stop']}"})
        print(f"  {name}: first {first['compile']:.1f} s, cached {cached['compile']:.2f} s, "
              f"third {third['compile']:.2f} s", flush=True)
    deb = Path("/etc/debian_version").read_text().strip().split(".")[0]
    sfx = "_quick" if quick else ""
    text = ["# Form compilation per scene family (`python3 -m run.bench compile`)", "",
            f"Machine: {machine()}.", "",
            "compile = summary.json wall_time_s.form_compilation (FFCx + C compiler + loading); "
            "process = the whole process (imports, mesh, compilation, one step, output); first "
            "= an empty JIT cache, cached = the same cache again, third = once more.", "",
            md_table(rows, ["scene", "dofs", "compile_first_s", "compile_cached_s",
                            "compile_third_s", "process_first_s", "process_cached_s",
                            "process_third_s", "ok"]), ""]
    atomic_text(docs / f"compile_debian{deb}{sfx}.md", "\n".join(text))
