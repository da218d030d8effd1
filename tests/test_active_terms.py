"""Only the effects a scene calls for are simulated: a flat scene has in-plane unknowns only
(no normal displacement, no curvature unknowns) and its residual contains no gauge or
convective term whose operator is zero. Checked on the assembled residual, not on labels."""
from __future__ import annotations

import json

import numpy as np
import pytest
import ufl
from dolfinx import fem
import dolfinx.fem.petsc as fem_petsc
from petsc4py import PETSc

from gauges.vector import GAUGES
from run.process import compat
from run.problem import build_problem, set_initial_state
from run.driver.run import Run

from conftest import make_scene

pytestmark = pytest.mark.mpi


def block_response(p, wrt, direction_block, rows_block):
    """max |d F_rows / d wrt [e_direction]| with e a generic vector in one block of y."""
    d = fem.Function(p.W)
    rng = np.random.default_rng(3)
    vals = np.zeros(d.x.array.size)
    idx = p.maps[direction_block]
    vals[idx] = rng.standard_normal(idx.size)
    d.x.array[:] = vals
    target = p.y if wrt == "y" else p.ydot
    form = compat.compile_form(ufl.derivative(p.flow.F, target, d))
    b = fem_petsc.assemble_vector(form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    n_owned = p.W.dofmap.index_map.size_local * p.W.dofmap.index_map_bs
    rows = p.maps[rows_block]
    rows = rows[rows < n_owned]
    local = float(np.max(np.abs(b.getArray()[rows]), initial=0.0))
    return p.comm.allreduce(local, op=__import__("mpi4py").MPI.MAX)


@pytest.mark.parametrize("gauge", list(GAUGES))
@pytest.mark.parametrize("td", ["material", "upper"])
def test_gauge_and_convective_terms_only_when_nonzero(gauge, td):
    sc = make_scene(flow={"gauge": gauge, "time_derivative": td},
                    surface={"displacement": ["0.05*sin(2*pi*y)", "0.02*cos(2*pi*y)"]})
    p = build_problem(sc)
    set_initial_state(p, sc)
    p.ydot.x.array[:] = np.random.default_rng(5).standard_normal(p.ydot.x.array.size)
    # the u-rows depend on mu only through the injected gauge term <mu, Psi[W] q>
    du_dmu = block_response(p, "y", "mu", "u")
    # the q-rows depend on the surface velocity only through -Phi[V] q
    dq_dV = block_response(p, "ydot", "u", "q")
    if gauge == "material":
        assert du_dmu == 0.0
    else:
        assert du_dmu > 1e-6
    if td == "material":
        assert dq_dV == 0.0
    else:
        assert dq_dV > 1e-6
    active = " ".join(p.describe()["active_terms"])
    assert ("gauge term" in active) == (gauge != "material")
    assert ("Phi" in active) == (td != "material")


def test_flat_scene_has_in_plane_unknowns_only(shared_tmp, capsys):
    sc = make_scene(flow={"gauge": "upper"}, time={"t_end": 2e-3})
    r = Run(sc, shared_tmp / "o")
    r.execute()
    p = r.problem
    # u, q, mu with two Cartesian components each: nothing normal, nothing curved
    assert p.y.ufl_shape == (6,)
    assert p.flow.blocks.names == ["u", "q", "mu"]
    assert p.geo.codim == 0
    info = p.describe()
    assert [t.name for t in p.energy] == ["frank_oseen", "double_well"]
    out = capsys.readouterr().out
    if p.comm.rank == 0:
        summary = json.loads((shared_tmp / "o" / "summary.json").read_text())
        assert summary["unknowns"] == info["unknowns"]
        assert summary["active_terms"] == info["active_terms"]
        for line in info["unknowns"] + info["active_terms"]:
            assert line in out
        assert "normal" not in out and "curvature" not in out
