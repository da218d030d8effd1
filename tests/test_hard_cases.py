"""The named hard cases (the suite `python3 -m run.bench hard` runs at full size): each must
complete with the energy law holding or stop cleanly with a reason; ill-posed pairs are
detected at once, and the symbol that detects them agrees with the spectrum under refinement."""
from __future__ import annotations

import numpy as np
import pytest

from gauges.vector import GAUGES
from run.bench.common import run, scene
from run.bench.hard import SINGLE, TANGLE, analyse
from run.problem import build_problem, set_initial_state
from run.driver.stability import SymbolCheck, local_growth_order, spectral_abscissa

ILL_POSED = [("upper", "lower"), ("lower", "upper")]
WELL_POSED_INCONSISTENT = [("lower", "jaumann"), ("jaumann", "lower"), ("jaumann", "material")]


CASES = [(c, g) for c in SINGLE for g in GAUGES] + [(TANGLE, "material")]


@pytest.mark.parametrize("case,gauge", CASES, ids=[f"{c[0]}-{g}" for c, g in CASES])
def test_hard_case_completes_or_stops_cleanly(case, gauge, tmp_path):
    name, what, ov = case
    r = run(scene("flat_twist_1d", ov + [f"flow.gauge={gauge}", "surface.cells=[4, 50]"]),
            tmp_path)
    a = analyse(r)
    assert a["outcome"] in ("completed", "stopped-cleanly"), a
    if a["outcome"] == "completed":
        assert a["t_reached"] == pytest.approx(10.0)
        assert a["monotone"], a["energy_rise"]        # consistent pairs dissipate
        if name.startswith("large fixed steps"):
            # implicit Euler with tau = 10 relaxation times: dissipative but inaccurate, and
            # the run says so (summary.json energy_law, warning line)
            assert r.summary["energy_law"]["energy_balance_error"] > 0.05
        else:
            assert a["energy_balance_error"] < 0.1, a
    else:
        assert r.stop.kind in ("tangled", "dt-underflow", "diverged") and str(r.stop)
    if (name, what, ov) == TANGLE:
        assert r.stop is not None and r.stop.kind == "tangled"
        assert 0.005 < a["t_reached"] < 0.02


@pytest.mark.parametrize("gauge,td", ILL_POSED)
@pytest.mark.parametrize("dim", ["1d", "2d"])
def test_ill_posed_pairs_stop_at_once(gauge, td, dim, tmp_path):
    r = run(scene(f"flat_twist_{dim}", [f"flow.gauge={gauge}", f"flow.time_derivative={td}",
                                        "surface.cells=[4, 20]"]), tmp_path)
    assert r.stop is not None and r.stop.kind == "ill-posed" and r.stop.t == 0.0
    assert "k^4" in str(r.stop) and len(r.log.rows) == 1


@pytest.mark.parametrize("gauge,td", WELL_POSED_INCONSISTENT)
def test_well_posed_inconsistent_pairs_complete_with_the_energy_law(gauge, td, tmp_path):
    r = run(scene("flat_twist_1d", [f"flow.gauge={gauge}", f"flow.time_derivative={td}",
                                    "surface.cells=[4, 50]"]), tmp_path)
    a = analyse(r)
    assert a["outcome"] == "completed", a
    assert a["worst_rate_mismatch"] < 0.05 and a["energy_balance_error"] < 0.05, a
    assert abs(np.array([row["gauge_rate"] for row in r.log.rows])).max() > 0


def sigma(gauge, td, ny):
    sc = scene("flat_twist_1d", [f"flow.gauge={gauge}", f"flow.time_derivative={td}",
                                 f"surface.cells=[4, {ny}]"])
    p = build_problem(sc)
    set_initial_state(p, sc)
    return p, spectral_abscissa(p)


@pytest.mark.parametrize("gauge,td,beta_min,beta_max", [
    ("upper", "lower", 3.0, 5.0),      # principal symbol: growth ~ K k^4 (q.n)^2
    ("upper", "upper", -0.5, 0.5),     # consistent: bounded growth rates
    ("lower", "jaumann", -0.5, 0.5),   # inconsistent but well-posed here
])
def test_symbol_agrees_with_the_spectrum_under_refinement(gauge, td, beta_min, beta_max):
    ns = (10, 20, 40)
    sig, sym = [], []
    for ny in ns:
        p, s = sigma(gauge, td, ny)
        sig.append(s)
        sym.append(SymbolCheck(p).worst()[0])
    beta = local_growth_order(sig, [1 / n for n in ns])
    assert beta_min < beta < beta_max, (sig, beta)
    assert (min(sym) < -0.1) == (beta_min > 1)


@pytest.mark.parametrize("tol", [0.5, 0.05])
def test_tangle_threshold_stops_the_run(tol, tmp_path):
    # The accepted state is checked against output.tangle_tol (not only the Newton iterates
    # against 0): a larger threshold stops the folding run earlier, with every logged state
    # above it and the stop naming the value that crossed it.
    _, _, ov = TANGLE
    r = run(scene("flat_twist_1d", ov + ["surface.cells=[4, 50]", f"output.tangle_tol={tol}"]),
            tmp_path)
    assert r.stop is not None and r.stop.kind == "tangled", r.stop
    assert f"<= {tol:g}" in str(r.stop)
    omins = np.array([row["orientation_min"] for row in r.log.rows])
    assert omins.min() > tol and omins[0] == pytest.approx(1.0)
    assert r.stop.t < 0.009   # before the default threshold 1e-3 is reached (t ~ 0.0089)
