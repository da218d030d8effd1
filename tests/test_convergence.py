"""Verification ladder, item 7 (cheap version of `python3 -m run.bench accuracy`): observed
orders in h and in tau from log-ratios, against references computed here.

h: same prescribed step schedule for runs and reference, so the differences are spatial
errors; energy errors O(h^{2p}); the displacement (the time integral of a velocity that is the
L2 Riesz representative of a first-derivative force) and the field in material coordinates
O(h^2) for P1 and P2. tau: one mesh, all steps scaled by c; every registered scheme its
order (implicit Euler 1, BDF-k k).
"""
from __future__ import annotations


import pytest

from run.bench.accuracy import Case, Config, reference, schedule_overrides
from run.solvers.schemes import SCHEMES

from conftest import rates

CFG = Config(t_end=0.05, snap=(0.016, 0.05), l2_time=0.05)
SCHED = schedule_overrides(1e-4, 1.1, 0.05, "bdf2")


@pytest.fixture(scope="module")
def spatial_ref(tmp_path_factory):
    return reference(CFG, tmp_path_factory.mktemp("ref"), SCHED, 320, "ref", lambda *a: None)


@pytest.mark.parametrize("degree,E_order,levels", [(1, 2.0, (10, 20, 40)),
                                                   (2, 4.0, (20, 40, 80))])
def test_orders_in_h(degree, E_order, levels, spatial_ref, tmp_path):
    errs = [Case(CFG, "1D", degree, ny, SCHED, tmp_path / f"{ny}", ref=spatial_ref)
            .errors(spatial_ref) for ny in levels]
    E = [e["E(0.05)"] for e in errs]
    assert min(rates(E)) > E_order - 0.4, (E, rates(E))
    for k in ("u(0.05)", "q(0.05)"):
        v = [e[k] for e in errs]
        assert min(rates(v)) > 1.7, (k, v, rates(v))
    assert errs[-1]["q(0.05)"] < (1e-3 if degree == 1 else 1e-5)


def tau_schedule(c: float, scheme: str):
    """Steps scaled by c everywhere: geometric growth g^c from a tiny first step gives
    dt(t) ~ c t ln(g), up to dt_max c. The first step is not scaled: BDF-k starts at order 1
    and ramps up, and a start scaled with c would add an O(c^2) error that hides orders above
    2 (BDF5 then shows 2.5)."""
    dt0, g, dmax = TAU_BASE
    return schedule_overrides(dt0, g ** c, dmax * c, scheme)


TAU_BASE = (1e-7, 1.2, 0.2)


@pytest.fixture(scope="module")
def temporal_ref(tmp_path_factory):
    """BDF5 with c = 1/32: its error is (1/32)^5 of the c = 1 run's."""
    return reference(CFG, tmp_path_factory.mktemp("tref"), tau_schedule(1 / 32, "bdf5"), 40,
                     "tref", lambda *a: None)


@pytest.mark.parametrize("scheme", list(SCHEMES), ids=list(SCHEMES))
def test_orders_in_tau(scheme, temporal_ref, tmp_path):
    """Every registered scheme shows its order in tau, from the log-ratios at c = 1/2, 1/4,
    1/8: the field q and the displacement u at t = 0.05, and the energy as the larger of its
    errors at t = 0.016 and 0.05 (an energy error can change sign with c at one time:
    BDF2's at t = 0.05 does). Asserted: every ratio above order - 0.4 and the last (most
    asymptotic) above order - 0.2. Observed: Euler 0.90-1.00, BDF2 1.73-1.99, BDF3
    2.85-3.30, BDF4 3.93-4.13, BDF5 4.85-5.01."""
    order = SCHEMES[scheme].order
    errs = [Case(CFG, "1D", 2, 40, tau_schedule(c, scheme), tmp_path / f"{c}",
                 ref=temporal_ref).errors(temporal_ref) for c in (0.5, 0.25, 0.125)]
    for e in errs:
        e["E"] = max(e["E(0.016)"], e["E(0.05)"])
    for k in ("E", "q(0.05)", "u(0.05)"):
        v = [e[k] for e in errs]
        r = rates(v)
        assert min(r) > order - 0.4 and r[-1] > order - 0.2, (k, v, r)
