"""The linearly implicit schemes (run.solvers.schemes, ``iterations``) on the moving sphere
with a field: their order in tau, their energy law (a consistent pair dissipates at every
step; the measured rate tends to the predicted one at first order in tau) and the one
Jacobian per step they promise. Flat-rectangle orders: tests/test_convergence.py, which loops
over every registered scheme."""
from __future__ import annotations

import numpy as np
import pytest

from run.bench.common import run
from run.solvers.schemes import SCHEMES

from conftest import rates
from test_observers import sphere

LINEAR = [name for name, s in SCHEMES.items() if s.iterations]

#: the FO-Helfrich sphere at refinement 1 (42 vertices), jaumann/jaumann (consistent), area
#: constraint; steps small enough for the initial layer of the scene (its dissipation falls
#: from 238 to 5 by t = 2e-4)
T_END = 2e-4
STEPS = (2e-5, 1e-5, 5e-6)


def _run(folder, scheme, dt):
    sc = sphere("surface.refinement=1", f"time.scheme={scheme}", f"time.dt={dt!r}",
                "time.adaptive=false", f"time.t_end={T_END!r}", "output.times=[]")
    r = run(sc, folder)
    assert r.status == "completed", r.summary.get("stop")
    return r


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Fully implicit BDF2 at a quarter of the smallest step: its error is 1/16 of BDF2's
    there, below what the rates below resolve."""
    r = _run(tmp_path_factory.mktemp("ref"), "bdf2", STEPS[-1] / 4)
    return r.log.rows[-1]["energy"], r.problem.block("u").copy()


@pytest.mark.parametrize("scheme", LINEAR, ids=LINEAR)
def test_order_and_energy_law_on_the_moving_sphere(scheme, reference, tmp_path):
    order = SCHEMES[scheme].order
    E_ref, u_ref = reference
    eE, eu, mismatch = [], [], []
    for dt in STEPS:
        r = _run(tmp_path / f"{dt}", scheme, dt)
        rows = r.log.rows
        E = np.array([row["energy"] for row in rows])
        # consistent pair: the energy falls at every step
        assert np.all(np.diff(E) < 0.0), (dt, np.diff(E).max())
        # m iterations on one Jacobian per step (no failed solve here; TSBDF's start-up
        # takes one solve more; fixed steps do not restart it after the first step)
        c = r.stepper.counters()
        assert c["failed_nonlinear_solves"] == 0
        assert c["newton_iterations"] <= SCHEMES[scheme].iterations * (c["steps"] + 1)
        eE.append(abs(E[-1] - E_ref))
        eu.append(np.abs(r.problem.block("u") - u_ref).max())
        # the measured rate of a step against the prediction over it (the mean of the
        # predicted rates at its two ends), over the same late half of the interval for
        # every step (the first steps sit in the initial layer, at times that shrink with tau)
        mismatch.append(_late_mismatch(rows, T_END / 2))
    assert min(rates(eE)) > order - 0.3, (eE, rates(eE))
    assert min(rates(eu)) > order - 0.3, (eu, rates(eu))
    assert min(rates(mismatch)) > 0.7, (mismatch, rates(mismatch))


def _late_mismatch(rows, t_from):
    return max(abs(row["rate_measured"] - row["rate_predicted_step"])
               for row in rows if row["t"] >= t_from - 1e-12)


@pytest.mark.parametrize("scheme", LINEAR, ids=LINEAR)
def test_energy_law_at_larger_steps_as_the_fully_implicit_scheme(scheme, tmp_path):
    """At steps of 2e-3 the area penalty's second variation matters: one iteration leaves
    its modulus (s E0/Q0, s = 1e6) times it in the residual, and the measured rate missed the
    predicted one by 168 on |rate| ~ 2 (linear-euler with one iteration); with the scheme's
    iterations the mismatch is that of the fully implicit scheme of the same name (0.0912
    against 0.0914 for Euler)."""
    implicit = scheme.removeprefix("linear-")
    m = {}
    for name in (scheme, implicit):
        sc = sphere("surface.refinement=1", f"time.scheme={name}", "time.dt=2e-3",
                    "time.adaptive=false", "time.t_end=0.02", "output.times=[]")
        r = run(sc, tmp_path / name)
        assert r.status == "completed", r.summary.get("stop")
        m[name] = _late_mismatch(r.log.rows, 0.01)
    assert m[scheme] <= 1.5 * m[implicit], m
