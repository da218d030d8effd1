"""Verification ladder, item 6: the 1D reduction equals the 2D run of the same y1-invariant
scene, and a serial run equals the same run on 2 MPI ranks."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from run.driver.run import Run
from run.output.formats import read_energy_csv

from conftest import ROOT, make_scene, rates


def energies(gauge, symmetry, cells, degree, out, t_end=0.05, dt=5e-3):
    sc = make_scene(flow={"gauge": gauge}, surface={"symmetry": symmetry, "cells": cells},
                    time={"t_end": t_end, "dt": dt}, discretization={"degree": degree})
    r = Run(sc, out, echo=lambda *a, **k: None)
    r.execute()
    return np.array([row["energy"] for row in r.log.rows])


@pytest.mark.parametrize("gauge", ["material", "jaumann"])
def test_1d_reduction_equals_2d_exactly_for_P1(gauge, tmp_path):
    # For P1 on this mesh the y1-invariant 2D discrete problem is the 1D one: all integrands
    # are integrated exactly by both quadratures, so the energies agree to round-off.
    E1 = energies(gauge, "y1", [4, 20], 1, tmp_path / "a")
    E2 = energies(gauge, "none", [3, 20], 1, tmp_path / "b")
    assert len(E1) == len(E2) == 11
    assert np.max(np.abs(E1 - E2)) < 1e-11 * E1[0]
    assert E1[-1] < 0.9 * E1[0]  # something happened


@pytest.mark.parametrize("gauge", ["upper"])
def test_1d_reduction_converges_to_2d_for_P2(gauge, tmp_path):
    # For P2 the 2D solution is not exactly y1-invariant at the quadratic nodes; the
    # difference is a discretization error and falls at least like h^3.
    diffs = []
    for ny in (10, 20, 40):
        E1 = energies(gauge, "y1", [4, ny], 2, tmp_path / f"a{ny}")
        E2 = energies(gauge, "none", [3, ny], 2, tmp_path / f"b{ny}")
        diffs.append(np.max(np.abs(E1 - E2)) / E1[0])
    assert diffs[-1] < 1e-5
    assert min(rates(diffs)) > 2.5, (diffs, rates(diffs))


def _cli(args, out, nproc=1):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    cmd = [sys.executable, "-m", "run"] + args + ["--out", str(out)]
    if nproc > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            pytest.skip("mpirun not installed")
        cmd = [mpirun, "-n", str(nproc)] + cmd
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    return read_energy_csv(out / "energy.csv"), p


@pytest.mark.parametrize("scene,cells", [("flat_twist_1d", "[4,60]"), ("flat_twist_2d", "[6,30]")])
@pytest.mark.parametrize("degree", [1, 2])
def test_serial_equals_two_ranks(scene, cells, degree, tmp_path):
    args = [f"run/scenes/{scene}.toml", "--set", f"surface.cells={cells}",
            "--set", f"discretization.degree={degree}", "--set", "time.t_end=0.05",
            "--set", "time.adaptive=false", "--set", "time.dt=2.5e-3",
            "--set", "flow.gauge=jaumann", "--set", "output.plots=false",
            "--set", "output.times=[0.0, 0.025]"]
    s, _ = _cli(args, tmp_path / "serial")
    p, proc = _cli(args, tmp_path / "mpi", nproc=2)
    assert "2 rank(s)" in proc.stdout
    assert len(s["t"]) == len(p["t"]) == 21
    np.testing.assert_allclose(p["t"], s["t"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(p["energy"], s["energy"], rtol=1e-10)
    np.testing.assert_allclose(p["rate_predicted"], s["rate_predicted"], rtol=1e-8)
    # written once, readable: one header, as many snapshot files as the serial run
    serial_vtu = sorted(f.name for f in (tmp_path / "serial").glob("*.vtu"))
    assert serial_vtu == sorted(f.name for f in (tmp_path / "mpi").glob("*.vtu"))
    assert (tmp_path / "mpi" / "energy.csv").read_text().count("t,dt,energy") == 1
