"""Verification ladder, item 7 (cheap version of `python3 -m run.bench accuracy`): observed
orders in h and in tau from log-ratios, against references computed here.

h: same prescribed step schedule for runs and reference, so the differences are spatial
errors; energy errors O(h^{2p}); the displacement (the time integral of a velocity that is the
L2 Riesz representative of a first-derivative force) and the field in material coordinates
O(h^2) for P1 and P2. tau: one mesh, all steps scaled by c; implicit Euler 1, BDF2 2.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from run.bench.accuracy import Case, Config, reference, scaled, schedule_overrides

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


@pytest.mark.parametrize("scheme,order", [("euler", 1.0), ("bdf2", 2.0)])
def test_orders_in_tau(scheme, order, tmp_path):
    base = (4e-4, 1.2, 0.2)
    ref = reference(CFG, tmp_path, schedule_overrides(*scaled(base, 1 / 64), "bdf2"), 40,
                    "tref", lambda *a: None)
    errs = [Case(CFG, "1D", 2, 40, schedule_overrides(*scaled(base, c), scheme),
                 tmp_path / f"{c}", ref=ref).errors(ref) for c in (0.5, 0.25, 0.125)]
    for k in ("E(0.05)", "q(0.05)"):
        v = [e[k] for e in errs]
        assert min(rates(v)) > order - 0.3, (k, v, rates(v))
