"""The flows of fields of order 0 and 2: the energy law eq:dissipation_tensor for all 36
tensor pairs (measured against predicted rate, at the order of the scheme), dissipation of
the consistent pairs, the ill-posed pairs stopped at t = 0, the scalar energy law on a
moving surface, the 1D reduction against 2D, serial against 2 ranks, and the Q-tensor on a
fixed sphere relaxing to the tetrahedron of four +1/2 defects."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from gauges import pairs
from run import api
from run.driver.run import Run

from conftest import ROOT, make_scene, rates

ILL_POSED_Q = {("upper-upper", "lower-lower"), ("lower-lower", "upper-upper")}
# the material gauge with a fully upper/lower time derivative: Psi = 0 against the dilation
# term +-(div V) q, whose energy rises (nonlinearly) within ~1e-3 here: a short window
BLOWUP_Q = ILL_POSED_Q | {("material", "upper-upper"), ("material", "lower-lower")}
# on Q-tensors the mixed transports project onto Jaumann (gauges/tensor.py): pairs among
# these three are consistent there
JAUMANN_LIKE = {"upper-lower", "lower-upper", "jaumann"}
DIRECTOR = ["cos(pi/8*sin(pi*y)**2)", "sin(pi/8*sin(pi*y)**2)"]
ORDER = "1 - sin(pi*y)**2/4"


def q_scene(**sections):
    base = {"field": {"kind": "qtensor", "initial": [], "director": list(DIRECTOR),
                      "order": ORDER},
            "energy": {"L": 0.1, "a": -0.5, "c": 1.0}}
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return make_scene(**base)


def mismatch(rows):
    m = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:])
    return m / max(abs(r["rate_predicted"]) for r in rows)


@pytest.mark.parametrize("gauge,td", pairs(2))
def test_energy_law_all_tensor_pairs(gauge, td, shared_tmp):
    """|rate_measured - rate_predicted| falls like tau (implicit Euler) for every pair; the
    consistent pairs dissipate at every step; the extra term <mu, (Phi - Psi) q> is there
    for the inconsistent ones."""
    ill = (gauge, td) in ILL_POSED_Q
    ms, extra = [], []
    t_end, dts = (4e-6, (1e-6, 5e-7, 2.5e-7)) if (gauge, td) in BLOWUP_Q else \
        (5e-3, (2.5e-4, 1.25e-4, 6.25e-5))
    for k, dt in enumerate(dts):
        sc = q_scene(flow={"gauge": gauge, "time_derivative": td, "check_well_posed": not ill},
                     time={"t_end": t_end, "dt": dt})
        r = api.short_run(sc, steps=10 ** 6, out=shared_tmp / f"r{k}")
        rows = r["rows"]
        assert rows[-1]["t"] == pytest.approx(t_end)
        ms.append(mismatch(rows))
        extra.append(max(abs(x["gauge_rate"]) / x["dissipation"] for x in rows))
        if gauge == td:
            E = [x["energy"] for x in rows]
            assert all(b < a for a, b in zip(E, E[1:]))
    if gauge == td:
        assert max(extra) == 0.0
    elif gauge in JAUMANN_LIKE and td in JAUMANN_LIKE:
        assert max(extra) < 1e-12      # the same transport on Q-tensors
    elif gauge == "material" and td in JAUMANN_LIKE:
        # Phi - Psi = Pi_Q(...) = A[V] q - q A[V]: this y1-invariant scene moves without
        # shear under the material gauge (V1 = 0), so A[V] = 0
        assert max(extra) < 1e-8
    else:
        assert max(extra) > 1e-6, "the inconsistent pair must feel its extra term"
    assert ms[-1] < 0.05, ms
    assert min(rates(ms)) > 0.75, (ms, rates(ms))     # pre-asymptotic: 0.80, 0.87 -> 1


@pytest.mark.parametrize("gauge,td", sorted(ILL_POSED_Q))
def test_ill_posed_tensor_pairs_stop_at_t0(gauge, td, tmp_path):
    from run.process.errors import RunStopped
    sc = q_scene(flow={"gauge": gauge, "time_derivative": td})
    r = Run(sc, tmp_path / "r", echo=lambda *a, **k: None)
    with pytest.raises(RunStopped) as e:
        r.execute()
    assert e.value.kind == "ill-posed"
    assert "Q-tensors" in str(e.value)


def test_well_posed_check_is_not_vacuous(tmp_path):
    """With the check off, an ill-posed pair's energy rises within a short time (the blow-up
    the check prevents)."""
    sc = q_scene(flow={"gauge": "upper-upper", "time_derivative": "lower-lower",
                       "check_well_posed": False},
                 time={"t_end": 0.02, "dt": 1e-4, "adaptive": False})
    r = api.short_run(sc, steps=10 ** 6, out=tmp_path / "r")
    E = [x["energy"] for x in r["rows"]]
    assert r["status"] != "completed" or max(E) > E[0] or not np.all(np.isfinite(E))


@pytest.mark.parametrize("motion", ["normal", "full"])
def test_scalar_energy_law_on_a_moving_sphere(motion, tmp_path):
    """Ginzburg-Landau scalar with bending on a moving sphere (normal motion, and motion in
    every direction): dissipative at every step, measured rate -> predicted rate at first
    order in tau (implicit Euler). (Without the area penalty, whose stiff mode is not
    resolved at these steps; "full" starts with a fast tangential transient, dissipation 17
    -> 3 within t = 2e-3, hence its larger mismatch.)"""
    ms = []
    for k, dt in enumerate((2e-4, 1e-4)):
        sc = api.load_scene(ROOT / "run/scenes/sphere_scalar.toml",
                            [f"time.dt={dt}", "time.adaptive=false", "time.t_end=2e-3",
                             "surface.refinement=2", "output.vtk=false",
                             "output.plots=false", "output.times=[]",
                             "solver.jacobian=assembled", "field.noise=0",
                             f"flow.motion={motion}", "constraints.area=false"])
        r = api.short_run(sc, steps=10 ** 6, out=tmp_path / f"r{k}")
        rows = r["rows"]
        E = [x["energy"] for x in rows]
        assert all(b < a for a, b in zip(E, E[1:]))
        assert rows[-1]["t"] == pytest.approx(2e-3)
        ms.append(mismatch(rows))
    assert ms[-1] < (1e-4 if motion == "normal" else 0.1), ms
    assert ms[0] / ms[1] > (1.9 if motion == "normal" else 1.5), ms


def _energies(symmetry, cells, out):
    sc = q_scene(flow={"gauge": "upper-upper"}, surface={"symmetry": symmetry, "cells": cells},
                 time={"t_end": 0.05, "dt": 5e-3})
    r = Run(sc, out, echo=lambda *a, **k: None)
    r.execute()
    return np.array([row["energy"] for row in r.log.rows])


def test_qtensor_1d_reduction_equals_2d(tmp_path):
    E1 = _energies("y1", [4, 20], tmp_path / "a")
    E2 = _energies("none", [3, 20], tmp_path / "b")
    assert len(E1) == len(E2) == 11
    assert np.max(np.abs(E1 - E2)) < 1e-11 * np.max(np.abs(E1))
    assert abs(E1[-1] - E1[0]) > 1e-3 * abs(E1[0])


def test_qtensor_serial_equals_two_ranks(tmp_path):
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        pytest.skip("no mpirun")
    args = ["run/scenes/flat_qtensor_1d.toml", "--set", "surface.symmetry=\"none\"",
            "--set", "surface.cells=[4,40]", "--set", "time.t_end=0.05",
            "--set", "time.adaptive=false", "--set", "time.dt=0.005",
            "--set", "flow.gauge=jaumann", "--set", "output.plots=false"]
    E = {}
    for n in (1, 2):
        out = tmp_path / f"n{n}"
        cmd = [sys.executable, "-m", "run"] + args + ["--out", str(out)]
        if n == 2:
            cmd = [mpirun, "--oversubscribe", "-n", "2"] + cmd
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                   OMPI_MCA_rmaps_base_oversubscribe="1")
        subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, timeout=600, env=env)
        E[n] = np.array([float(line.split(",")[2]) for line in
                         (out / "energy.csv").read_text().splitlines()[1:]])
    assert len(E[1]) == len(E[2]) >= 11
    assert np.max(np.abs(E[1] - E[2])) < 1e-10 * np.max(np.abs(E[1]))


def test_qtensor_on_sphere_relaxes_to_tetrahedral_defects(tmp_path):
    """Four +1/2 defects whose position vectors make arccos(-1/3) = 109.47 degrees pairwise
    (within 2 degrees), total charge 2 (run/scenes/sphere_qtensor_fixed.toml: L = 0.01,
    a' = -1, c = 2, core xi = 0.1, R = 1, 642 vertices, t = 1000)."""
    sc = api.load_scene(ROOT / "run/scenes/sphere_qtensor_fixed.toml",
                        ["output.vtk=false", "output.plots=false", "output.times=[1000.0]",
                         "solver.jacobian=assembled"])
    r = Run(sc, tmp_path / "r", echo=lambda *a, **k: None)
    r.execute()
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    rows = [ln.split(",") for ln in (tmp_path / "r" / "defects.csv").read_text().splitlines()[1:]]
    last = [x for x in rows if float(x[0]) == 1000.0]
    assert len(last) == 4
    assert all(float(x[4]) == 0.5 for x in last)
    P = np.array([[float(v) for v in x[1:4]] for x in last])
    P /= np.linalg.norm(P, axis=1)[:, None]
    ang = [np.degrees(np.arccos(np.clip(P[i] @ P[j], -1, 1)))
           for i in range(4) for j in range(i + 1, 4)]
    assert max(abs(a - np.degrees(np.arccos(-1 / 3))) for a in ang) < 2.0, ang
    assert summary["status"] == "completed"
