"""Verification ladder, item 5: the energy law along computed flows (eq:dissipation).

For every one of the 16 gauge x time-derivative pairs the measured rate (E_n - E_{n-1})/tau
must approach the predicted one, -lambda ||grad_L2 E||^2 + <dE/dq, (Phi - Psi)[V] q>, at the
order of the time scheme; the consistent pairs must dissipate at every step.
"""
from __future__ import annotations

import numpy as np
import pytest

from gauges.vector import GAUGES, TIME_DERIVATIVES
from run.driver.run import Run

from conftest import make_scene, rates

PAIRS = [(g, t) for g in GAUGES for t in TIME_DERIVATIVES]
# Pairs whose flow blows up within ~1e-4..3e-3 from this initial state: (upper, lower) and
# (lower, upper) are linearly ill-posed about uniform states (growth ~ K k^4 sin^2 alpha, alpha
# the angle between field and wave vector), the two Jaumann/upper pairs blow up nonlinearly.
# Their energy law is checked on a window well before the blow-up.
BLOWUP = {("upper", "lower"), ("lower", "upper"), ("upper", "jaumann"), ("jaumann", "upper")}


def run_rows(scene, out):
    r = Run(scene, out)
    r.execute()
    return r.log.rows


def mismatch(rows, t_from=0.0):
    """max_n |rate_measured - rate_predicted_step| over the steps ending after t_from,
    relative to max |rate|."""
    m = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:]
            if r["t"] > t_from)
    scale = max(abs(r["rate_predicted"]) for r in rows)
    return m / scale


@pytest.mark.parametrize("gauge,td", PAIRS)
def test_energy_law_all_pairs_first_order(gauge, td, shared_tmp):
    ms, extra = [], []
    t_end, dts = (4e-6, (1e-6, 5e-7, 2.5e-7)) if (gauge, td) in BLOWUP else \
        (5e-3, (2.5e-4, 1.25e-4, 6.25e-5))
    for k, dt in enumerate(dts):
        # the ill-posed pairs are stopped at t = 0 by default; here we want their energy law
        sc = make_scene(flow={"gauge": gauge, "time_derivative": td,
                              "check_well_posed": (gauge, td) not in BLOWUP},
                        time={"t_end": t_end, "dt": dt})
        rows = run_rows(sc, shared_tmp / f"run{k}")
        assert rows[-1]["t"] == pytest.approx(t_end)
        ms.append(mismatch(rows))
        extra.append(max(abs(r["gauge_rate"]) / r["dissipation"] for r in rows))
    if gauge == td:
        assert max(extra) == 0.0  # consistent: the extra term is not even built
    elif (gauge, td) == ("material", "jaumann"):
        # Phi - Psi = A[V]; the material gauge moves this y1-invariant scene without shear
        # (V1 = 0), so A[V] = 0 and the pair behaves consistently here.
        assert max(extra) < 1e-8
    else:
        # the <mu, (Phi - Psi) q> term is a real part of the rate here, so dropping it from
        # the prediction would leave an O(1) mismatch
        assert min(extra) > 1e-3, extra
    assert ms[-1] < 0.05, ms
    # first order; the first refinement may still be pre-asymptotic
    assert min(rates(ms)) > 0.7 and rates(ms)[-1] > 0.8, (ms, rates(ms))


@pytest.mark.parametrize("gauge,td", [("upper", "upper"), ("material", "jaumann")])
def test_energy_law_bdf2_second_order(gauge, td, shared_tmp):
    ms = []
    for k, dt in enumerate((2.5e-4, 1.25e-4, 6.25e-5)):
        sc = make_scene(flow={"gauge": gauge, "time_derivative": td},
                        time={"t_end": 5e-3, "dt": dt, "scheme": "bdf2"})
        # TSBDF starts with a first-order step; judge the steps after the start-up
        ms.append(mismatch(run_rows(sc, shared_tmp / f"run{k}"), t_from=2.5e-3))
    assert min(rates(ms)) > 1.7, (ms, rates(ms))


@pytest.mark.parametrize("gauge", list(GAUGES))
def test_consistent_pairs_dissipate_monotonically(gauge, shared_tmp):
    """Adaptive run to t = 2 (paper's step control): E_n <= E_{n-1} at every accepted step and
    the dissipation is positive."""
    sc = make_scene(flow={"gauge": gauge}, time={"t_end": 2.0, "dt": 1e-4, "adaptive": True},
                    surface={"cells": [4, 50]})
    rows = run_rows(sc, shared_tmp / "run")
    E = np.array([r["energy"] for r in rows])
    assert len(E) > 20
    assert np.all(np.diff(E) <= 1e-14 * E[0]), np.max(np.diff(E))
    assert E[-1] < 0.05 * E[0]
    assert all(r["dissipation"] > 0 for r in rows[:-1])
