"""The Landau-de Gennes-Helfrich extension script (run/extensions/ldg_helfrich.py) through
the public API only: its new term's Taylor remainders and closed form, the script run as a
script (serial and mpirun -n 2, the same energies), the run's energy law, and no trace of it
in the package."""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from run import api

from conftest import ROOT, ldg_extension

SCRIPT = ROOT / "run/extensions/ldg_helfrich.py"
SCENE = ROOT / "run/scenes/sphere_ldg_helfrich.toml"
SHORT = ["--set", "time.adaptive=false", "--set", "time.dt=1e-3", "--set", "time.t_end=3e-3",
         "--set", "output.plots=false", "--set", "output.vtk=false", "--set", "output.times=[]"]


extension = ldg_extension


@pytest.mark.parametrize("block", ["q", "u", "nh"])
def test_coupling_term_taylor(block):
    term = extension().LdGCurvatureCoupling(L=0.3, beta=0.4)
    assert api.taylor_rate(term, block, "qtensor", "sphere") > 1.9


def test_coupling_term_closed_form_on_sphere():
    """On a sphere of radius R: <B^2, q> = tr q / R^2 = 0 and |B|^2 = 2/R^2, so the term is
    9/4 L beta^2 * 8 pi = 18 pi L beta^2; the discrete value converges to it."""
    from run.problem import build_problem, set_initial_state
    ext = extension()  # noqa: F841  (registers the term)
    errs = []
    for level in (2, 3):
        sc = api.load_scene(SCENE, [f"surface.refinement={level}", "flow.motion=\"none\"",
                                    "energy.kappa=0", "constraints.area=false"])
        p = build_problem(sc)
        set_initial_state(p, sc)
        E = p.energies()["ldg_coupling"]
        c = {t.name: t.values for t in sc.terms}["ldg_coupling"]
        exact = 18 * math.pi * c["L"] * c["beta"] ** 2
        errs.append(abs(E - exact) / exact)
    assert errs[-1] < 0.02 and errs[0] / errs[1] > 2.5, errs


def test_extension_run_energy_law(tmp_path):
    extension()
    sc = api.load_scene(SCENE, [a for a in SHORT if a != "--set"])
    r = api.short_run(sc, steps=10 ** 6, out=tmp_path / "r")
    rows = r["rows"]
    assert rows[-1]["t"] == pytest.approx(3e-3)
    E = [x["energy"] for x in rows]
    assert all(b < a for a, b in zip(E, E[1:]))
    assert r["law"]["worst_rate_mismatch"] < 0.05, r["law"]
    assert "E_ldg_coupling" in (tmp_path / "r" / "energy.csv").read_text().splitlines()[0]


def _run_script(out, mpi=False):
    cmd = [sys.executable, str(SCRIPT), str(SCENE), "--out", str(out)] + SHORT
    if mpi:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            pytest.skip("no mpirun")
        cmd = [mpirun, "--oversubscribe", "-n", "2"] + cmd
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200, env=env)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    lines = (out / "energy.csv").read_text().splitlines()
    head = lines[0].split(",")
    return np.array([[float(v) for v in ln.split(",")[:3]] for ln in lines[1:]]), head


def test_extension_script_serial_equals_two_ranks(tmp_path):
    E1, head = _run_script(tmp_path / "serial")
    E2, _ = _run_script(tmp_path / "mpi", mpi=True)
    assert "E_ldg_coupling" in head
    assert E1.shape == E2.shape == (4, 3)
    # matrix-free Newton to its tolerance: the same energies up to the solver tolerance
    assert np.max(np.abs(E1[:, 2] - E2[:, 2])) < 1e-8 * np.max(np.abs(E1[:, 2]))


def test_package_has_no_trace_of_the_extension():
    """An extension needs no edit anywhere else: its term's name and class appear only in
    the script, its scene and the tests."""
    for folder in ("forms", "gauges", "run"):
        for f in (ROOT / folder).rglob("*.py"):
            if "extensions" in f.parts:
                continue
            text = f.read_text()
            assert "ldg_coupling" not in text and "LdGCurvatureCoupling" not in text, f
