"""What a run writes is complete and readable: energy.csv columns, summary.json, ParaView
files (parsed back), pictures."""
from __future__ import annotations

import base64
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from run.driver.run import Run
from run.output.formats import read_energy_csv

from conftest import make_scene


def read_vtu(path):
    root = ET.parse(path).getroot()
    piece = root.find("UnstructuredGrid/Piece")
    arrays = {}
    for da in root.iter("DataArray"):
        raw = base64.b64decode(da.text)
        n = int(np.frombuffer(raw[:8], np.uint64)[0])
        dt = {"Float64": np.float64, "Int64": np.int64, "UInt8": np.uint8}[da.get("type")]
        a = np.frombuffer(raw[8:8 + n], dt)
        k = int(da.get("NumberOfComponents"))
        arrays[da.get("Name")] = a.reshape(-1, k) if k > 1 else a
    return int(piece.get("NumberOfPoints")), int(piece.get("NumberOfCells")), arrays


@pytest.mark.parametrize("symmetry,cells,degree", [("y1", [5, 20], 2), ("none", [4, 6], 2),
                                                   ("none", [4, 6], 1)])
def test_run_writes_everything(symmetry, cells, degree, tmp_path):
    sc = make_scene(surface={"symmetry": symmetry, "cells": cells},
                    discretization={"degree": degree}, flow={"gauge": "upper"},
                    time={"t_end": 0.02, "dt": 2e-3},
                    output={"times": [0.0, 0.01], "vtk": True, "plots": True})
    out = tmp_path / "o"
    Run(sc, out).execute()
    e = read_energy_csv(out / "energy.csv")
    for col in ("t", "dt", "energy", "dissipation", "rate_predicted", "rate_measured",
                "E_frank_oseen", "E_double_well"):
        assert col in e
    assert len(e["t"]) == 11 and e["t"][-1] == pytest.approx(0.02)
    np.testing.assert_allclose(e["E_frank_oseen"] + e["E_double_well"], e["energy"], rtol=1e-14)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["scene"]["flow"]["gauge"] == "upper"
    assert {"dolfinx", "petsc", "python"} <= set(s["versions"])
    assert s["counters"]["steps"] == 10 and s["counters"]["newton_iterations"] >= 10
    assert s["wall_time_s"]["form_compilation"] >= 0 and s["wall_time_s"]["time_stepping"] > 0
    assert [x["t"] for x in s["snapshots"]] == [0.0, 0.01, 0.02]
    assert s["final"]["energy"] == pytest.approx(e["energy"][-1])
    pvd = ET.parse(out / "surface.pvd").getroot()
    files = [d.get("file") for d in pvd.iter("DataSet")]
    assert len(files) == 3
    npts, ncell, arrays = read_vtu(out / files[-1])
    assert arrays["Points"].shape == (npts, 3) and np.all(arrays["Points"][:, 2] == 0)
    assert arrays["connectivity"].max() < npts and len(arrays["types"]) == ncell
    # X = Y + u on every point, and the field is finite with a sensible length
    np.testing.assert_allclose(arrays["Points"], arrays["Y"] + arrays["displacement"],
                               atol=1e-14)
    assert np.all(np.isfinite(arrays["q"])) and 0.5 < arrays["q_length"].max() < 1.5
    # the reference points cover the rectangle including the seam (duplicated), so a 2D
    # picture has no gap
    Y = arrays["Y"]
    assert Y[:, 0].max() == pytest.approx(1.0) and Y[:, 1].max() == pytest.approx(1.0)
    nsub = 4 if degree == 2 else 1
    if symmetry == "none":
        assert ncell == 2 * cells[0] * cells[1] * nsub
    for png in ("energy.png", "field.png"):
        assert (out / png).stat().st_size > 10_000
