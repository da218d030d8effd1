"""Forms compile once (issue 20): a second process on the same form cache compiles nothing.

On DOLFINx 0.5 / FFCx 0.5 a cache miss wrote variant="equispaced" into the mesh's shared
ufl.Mesh, so every form signed after it had another signature than in a process where the
same form was a hit: each later process compiled one module again (run.process.compat
.create_mesh builds the coordinate element with that variant from the start)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from mpi4py import MPI

from run.process import compat

from conftest import ROOT


def _modules(cache):
    """The complete modules in a form cache (FFCx writes X.c.cached once X is compiled)."""
    return {p.name[:-len(".c.cached")] for p in cache.glob("*.c.cached")}


def _run_once(scene, cache, out):
    cmd = [sys.executable, "-m", "run", str(ROOT / "run/scenes" / scene), "--out", str(out),
           "--set", "limits.max_steps=1", "--set", "output.vtk=false",
           "--set", "output.plots=false"]
    env = dict(os.environ, GAUGEFLOW_JIT_CACHE=str(cache))
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 3, p.stdout + p.stderr          # stopped by limits.max_steps
    assert json.loads((out / "summary.json").read_text())["stop"]["kind"] == "max-steps"
    return _modules(cache)


def test_a_second_process_on_the_same_cache_compiles_nothing(tmp_path):
    cache = tmp_path / "jit"
    first = _run_once("flat_twist_1d.toml", cache, tmp_path / "first")
    assert len(first) >= 5        # forms, expressions and elements were compiled into it
    second = _run_once("flat_twist_1d.toml", cache, tmp_path / "second")
    assert second == first, f"the second process compiled {sorted(second - first)}"


def test_compiling_a_form_leaves_the_mesh_coordinate_element_alone(tmp_path, monkeypatch):
    """The in-process cause of the above: what the mesh's ufl.Mesh says before and after a
    form on it was compiled (a cache miss, in a new cache)."""
    import ufl
    monkeypatch.setenv("GAUGEFLOW_JIT_CACHE", str(tmp_path / "jit"))
    mesh = compat.create_mesh(MPI.COMM_SELF, [[0, 1, 2], [0, 2, 3]],
                              [[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 0]], "triangle", 3)
    before = repr(mesh.ufl_domain().ufl_coordinate_element())
    u = ufl.TrialFunction(compat.function_space(mesh, compat.element(mesh, "Lagrange", 1)))
    compat.compile_form(u * ufl.TestFunction(u.ufl_function_space()) * ufl.dx)
    assert repr(mesh.ufl_domain().ufl_coordinate_element()) == before
