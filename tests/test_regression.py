"""The flat scenes stay exactly what they were: the demo's energies against values recorded
with the code as it was before the curved-surface and robustness work (commit 1cb70cb,
Debian 12 / DOLFINx 0.5.2; the same commit on Debian 13 / DOLFINx 0.9.0 agrees to 1.5e-12),
to 1e-10 relative, with the same number of adaptive steps.

Any change to the flat model, its discretization, the time loop or the step control shows
here first; a change that is meant to alter these numbers must say so and record new ones.
"""
from __future__ import annotations

import pytest

from run import scene as scene_mod
from run.driver.run import Run

from conftest import ROOT

# gauge, degree -> (E at t = 0, 0.016, 1, 10; accepted steps), ./run/demo's scene
RECORDED_1D = {
    ("material", 1): ([0.14190610775566592, 0.1104055676935438, 0.0019476620904822519,
                       6.629861847004194e-10], 85),
    ("material", 2): ([0.14195608056752265, 0.11045801729347852, 0.00194680529013211,
                       6.627323367408459e-10], 85),
    ("upper", 1): ([0.14190610775566592, 0.07529922410979147, 0.0011354596327469476,
                    4.223185396851517e-10], 97),
    ("upper", 2): ([0.14195608056752265, 0.0753400945006452, 0.0011328375022666216,
                    4.2129517524239033e-10], 96),
    ("lower", 1): ([0.14190610775566592, 0.06612728023585329, 0.0019933868524577326,
                    7.231576718467291e-10], 95),
    ("lower", 2): ([0.14195608056752265, 0.06615480448923158, 0.0019931936969176337,
                    7.231001565239414e-10], 95),
    ("jaumann", 1): ([0.14190610775566592, 0.057316352315013815, 0.0014040443727746151,
                      5.14048822641581e-10], 83),
    ("jaumann", 2): ([0.14195608056752265, 0.05734876456895355, 0.001403453508259789,
                      5.138268400560911e-10], 83),
}
# flat_twist_2d.toml (8 x 100 cells, P1), jaumann, to t = 0.1: E at t = 0, 0.016, 0.1; steps
RECORDED_2D = ([0.14190610775566292, 0.05731635231501249, 0.012352395076685741], 42)


def energies(scene_file, overrides, out):
    sc = scene_mod.load(ROOT / "run/scenes" / scene_file,
                        ["output.vtk=false", "output.plots=false"] + overrides)
    r = Run(sc, out, echo=lambda *a, **k: None)
    r.execute()
    return [s["energy"] for s in r.snapshots.states], r.summary["counters"]["steps"]


@pytest.mark.parametrize("gauge,degree", list(RECORDED_1D), ids=[f"{g}-P{d}" for g, d in
                                                                RECORDED_1D])
def test_demo_energies_are_unchanged(gauge, degree, tmp_path):
    E, steps = energies("flat_twist_1d.toml", [f"flow.gauge={gauge}",
                                               f"discretization.degree={degree}"], tmp_path)
    E_rec, steps_rec = RECORDED_1D[(gauge, degree)]
    assert steps == steps_rec
    assert E == pytest.approx(E_rec, rel=1e-10, abs=0)


def test_2d_scene_is_unchanged(tmp_path):
    E, steps = energies("flat_twist_2d.toml", ["flow.gauge=jaumann", "time.t_end=0.1",
                                               "output.times=[0.0, 0.016, 0.1]"], tmp_path)
    assert steps == RECORDED_2D[1]
    assert E == pytest.approx(RECORDED_2D[0], rel=1e-10, abs=0)
