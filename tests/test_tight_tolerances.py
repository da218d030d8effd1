"""Tight tolerances (time.rtol = 1e-7, time.atol = 1e-9, the error control left at "auto")
with every time scheme of the registry on the shipped scene families (flat 1D vector, flat 1D
general 2-tensor, flat 2D, the fixed sphere): the run completes and its energy's decrease
agrees with a reference at 1000x tighter tolerances.

The general 2-tensor (P2, 100 cells, upper-upper gauge, a field that is not symmetric) is the
case that stopped at t = 3e-10: every BDF scheme measured mu from its first step, and that
estimate holds the grid-scale part of the interpolated initial data (decay rates ~ h^-4 for
the convected gauges) until dt ~ 1e-11, below dt_min (run.solvers.stepper, _start_up_scheme).
Implicit Euler has no estimate for its first step, whose size the energy change alone set
(run.driver.timeloop). Below Newton's absolute tolerance "auto" measures u and q only
(run.scene.Scene.error_control): test_atol_below_newtons_picks_the_differential_control.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from mpi4py import MPI

from run import scene as scene_mod
from run.driver.run import Run
from run.process.errors import RunStopped
from run.solvers.schemes import SCHEMES

from conftest import ROOT

TIGHT = {"rtol": 1e-7, "atol": 1e-9}
REFERENCE = {"scheme": "bdf5", "rtol": 1e-10, "atol": 1e-10, "error_control": "differential"}
QUIET = {"vtk": False, "plots": False, "progress": 1e9}

# l(y) R(theta(y)): the twist of the vector scene as a rotation, a 2-tensor that is neither
# symmetric nor trace-free
_L, _C, _S = ("(1 - sin(pi*y)**2/4)", "cos(pi/4*sin(pi*y)**2)", "sin(pi/4*sin(pi*y)**2)")
GENERAL_TENSOR = [[f"{_L}*{_C}", f"-{_L}*{_S}"], [f"{_L}*{_S}", f"{_L}*{_C}"]]

#: family -> (scene file, changes, t_end, snapshot); each case a few hundred steps at most
FAMILIES = {
    "flat-1d-vector": ("flat_twist_1d", {"flow": {"gauge": "upper"},
                                         "discretization": {"degree": 2},
                                         "surface": {"cells": [4, 50]}}, 2e-4, 1e-4),
    "flat-1d-tensor": ("flat_qtensor_1d", {"field": {"kind": "tensor",
                                                     "initial": GENERAL_TENSOR},
                                           "flow": {"gauge": "upper-upper"},
                                           "discretization": {"degree": 2}}, 1e-4, 5e-5),
    "flat-2d-vector": ("flat_twist_2d", {"flow": {"gauge": "jaumann"},
                                         "surface": {"cells": [4, 20]}}, 2e-4, 1e-4),
    "fixed-sphere-vector": ("sphere_fo_fixed", {"surface": {"refinement": 2}}, 2e-4, 1e-4),
}


def family_scene(family: str, time: dict):
    name, changes, t_end, snap = FAMILIES[family]
    with open(ROOT / "run/scenes" / f"{name}.toml", "rb") as f:
        data = tomllib.load(f)
    for sec, table in changes.items():
        data.setdefault(sec, {}).update(table)
    if data["field"].get("kind") == "tensor":     # (the Q-tensor scene's director and order)
        data["field"].pop("director", None)
        data["field"].pop("order", None)
    data["time"].update({"t_end": t_end, "dt": min(data["time"]["dt"], snap)}, **time)
    data["output"] = {"times": [0.0, snap, t_end], **QUIET}
    return scene_mod.validate(data)


def energies(sc, out):
    """(status, E at the snapshots, the error control that was used), on every rank."""
    r = Run(sc, out, echo=lambda *a, **k: None)
    try:
        r.execute()
    except RunStopped as e:         # say which stop, with its message, in the assert
        return f"stopped ({e.kind}): {e}", None, sc.error_control
    snaps = sc.output.times
    E = [row["energy"] for row in r.log.rows if min(abs(row["t"] - t) for t in snaps) < 1e-14]
    assert len(E) == len(snaps), (E, snaps)
    return r.status, E, sc.error_control


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    out = Path(MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("refs")), root=0))
    return {f: energies(family_scene(f, REFERENCE), out / f) for f in FAMILIES}


#: cheap cases that run again on 2 ranks
ON_2_RANKS = {("bdf5", "flat-1d-tensor"), ("bdf2", "flat-2d-vector")}


@pytest.mark.parametrize("scheme,family", [
    pytest.param(s, f, id=f"{s}-{f}", marks=[pytest.mark.mpi] if (s, f) in ON_2_RANKS else [])
    for s in SCHEMES for f in FAMILIES])
def test_tight_tolerances_complete_and_are_accurate(scheme, family, references, shared_tmp):
    status, E, control = energies(family_scene(family, {"scheme": scheme, **TIGHT}),
                                  shared_tmp)
    assert control == "all"          # (auto, for these tolerances and the material observer)
    assert status == "completed", status
    ref_status, E_ref, _ = references[family]
    assert ref_status == "completed", ref_status
    # the energy's decrease from t = 0 to each snapshot, relative: BDF 4e-10 - 4e-6,
    # implicit Euler 2e-5 - 7e-5 (with its unchecked first step as it was, 9e-4 - 1e-2)
    err = max(abs((a - E[0]) - (b - E_ref[0])) / abs(b - E_ref[0])
              for a, b in zip(E[1:], E_ref[1:]))
    assert err < 4e-4, (E, E_ref, err)


def test_atol_below_newtons_picks_the_differential_control(tmp_path):
    """time.atol = 1e-11, below Newton's absolute tolerance: "auto" measures u and q only,
    and BDF5 completes, accurate; measuring mu too (its error is then Newton's) holds the
    step near 1e-9 until limits.max_steps stops the run (the paper's 1D scene, P2)."""
    def scene(**time):
        return scene_mod.load(ROOT / "run/scenes/flat_twist_1d.toml", [
            "discretization.degree=2", "time.t_end=0.05", "output.times=[0.0, 0.025, 0.05]",
            "output.vtk=false", "output.plots=false", "limits.max_steps=1000"]
            + [f"time.{k}={v!r}" if not isinstance(v, str) else f"time.{k}={v}"
               for k, v in time.items()])
    tight = {"scheme": "bdf5", "rtol": 1e-11, "atol": 1e-11}
    sc = scene(**tight)
    assert sc.error_control == "differential"
    status, E, _ = energies(sc, tmp_path / "auto")
    assert status == "completed", status
    _, E_ref, _ = energies(scene(**REFERENCE), tmp_path / "ref")
    assert max(abs((a - E[0]) - (b - E_ref[0])) / abs(b - E_ref[0])
               for a, b in zip(E[1:], E_ref[1:])) < 1e-6, (E, E_ref)
    status, _, _ = energies(scene(**tight, error_control="all"), tmp_path / "all")
    assert status.startswith("stopped (max-steps)"), status
