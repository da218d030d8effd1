"""The steady-state stop (time.steady_tol, run/driver/steady.py) and the detection of
stagnating steps (run/driver/stagnation.py): the measure and the window on rows and steps
made up here, then the real runs.

What would break them: a steady stop that needs |E| (not max(|E|, |E(0)|)) never comes for
the twist, whose energy relaxes to 0; a window of one step stops at the first quiet step; a
pace check without the "not growing" or dt_max conditions stops converging runs and long
runs to a steady state; a stop that is not written as the run's last row and snapshot leaves
energy.csv and summary.json disagreeing."""
from __future__ import annotations

import csv
import json
import math
from types import SimpleNamespace

from run import scene as scene_mod
from run.driver.checks import Step
from run.driver.run import Run
from run.driver.stagnation import BLOCK, FLOOR_STEPS, Stagnation
from run.driver.steady import STEPS, SteadyWatch, relative_rate
from run.process.errors import RunStopped

from conftest import ROOT, make_scene


def _row(t, E, measured, predicted=None):
    return {"t": t, "energy": E, "rate_measured": measured,
            "rate_predicted": measured if predicted is None else predicted}


def test_relative_rate_scales_by_the_larger_of_E_and_E0():
    assert relative_rate({"t": 0.0, "energy": 1.0}, 1.0) == math.inf     # the initial row
    # an energy relaxing to 0: |dE/dt| / |E| stays 2, against E0 it falls
    assert relative_rate(_row(5.0, 1e-8, -2e-8), 1.0) == 2e-8
    assert relative_rate(_row(5.0, -0.5, -1e-3, -4e-3), 0.1) == 8e-3   # the larger rate
    assert relative_rate(_row(5.0, 0.0, 0.0), 0.0) == 0.0
    assert relative_rate(_row(5.0, 1.0, math.nan), 1.0) == math.inf


def test_steady_watch_needs_the_latest_half_of_the_run_and_ten_steps():
    w = SteadyWatch(1e-6)
    assert w.see({"t": 0.0, "energy": 1.0}, 1.0) is None
    # loud until t = 10, then quiet: not before t = 20 (the window [t/2, t])
    for k in range(1, 11):
        assert w.see(_row(float(k), 1.0, -1.0), 1.0) is None
    t, got = 10.0, None
    while got is None and t < 40:
        t += 0.5
        got = w.see(_row(t, 1.0, -1e-9), 1.0)
    assert got is not None and got.t == 20.0 and got.since == 10.5 and got.steps == 20
    # a loud step starts the count again
    w = SteadyWatch(1e-6)
    for k in range(1, STEPS):
        assert w.see(_row(k * 1e-3, 1.0, -1e-9), 1.0) is None
    assert w.see(_row(STEPS * 1e-3, 1.0, -1.0), 1.0) is None
    assert all(w.see(_row((STEPS + k) * 1e-3, 1.0, -1e-9), 1.0) is None
               for k in range(1, STEPS))


def _steps(dts, t0=0.0):
    t = t0
    for dt in dts:
        yield Step(t, t + dt, dt, 10.0, True, (1.0, ()))
        t += dt


def _time(**k):
    base = dict(t_end=10.0, dt_min=1e-10, dt_max=0.45, rtol=1e-12, atol=1e-12)
    return SimpleNamespace(**{**base, **k})


def _first_stop(check, steps):
    for n, s in enumerate(steps, 1):
        stop = check.check(s)
        if stop is not None:
            return n, stop
    return None, None


def test_stagnation_at_the_floor_and_by_the_pace():
    n, stop = _first_stop(Stagnation(_time(), "all", 100), _steps([5e-10] * 500))
    assert n == FLOOR_STEPS and stop.kind == "stagnated" and "dt_min" in str(stop)
    assert "differential" in str(stop)
    # a constant tiny step: stopped at the end of the second block
    n, stop = _first_stop(Stagnation(_time(), "differential", 100), _steps([2e-6] * 10000))
    assert n == 2 * BLOCK and "limits.max_steps_ahead" in str(stop)
    assert "differential\" (" not in str(stop)        # (that advice is for "all")


def test_no_stagnation_where_the_step_grows_or_is_dt_max_or_the_check_is_off():
    growing = [1e-6 * 1.002 ** k for k in range(10000)]
    assert _first_stop(Stagnation(_time(t_end=1e9), "all", 100), _steps(growing)) == (None, None)
    at_max = [0.45] * 10000                   # a long run to its steady state
    assert _first_stop(Stagnation(_time(t_end=1e9), "all", 100), _steps(at_max)) == (None, None)
    assert _first_stop(Stagnation(_time(), "all", 0), _steps([2e-6] * 10000)) == (None, None)
    # a run that will get there: 4000 steps of 1e-3 to t = 10 at most 100x further
    assert _first_stop(Stagnation(_time(), "all", 100), _steps([1e-3] * 9000)) == (None, None)


def _relaxing(**time):
    return make_scene(time={"adaptive": True, "dt": 1e-3, "t_end": 1e6, **time},
                      output={"times": [0.0, 1.0]})


def test_a_relaxing_scene_stops_steady_well_before_t_end(tmp_path):
    sc = _relaxing(steady_tol=1e-6)
    r = Run(sc, tmp_path, echo=lambda *a, **k: None)
    summary = r.execute()
    assert r.status == "completed" and summary["status"] == "completed"
    st = summary["steady"]
    assert summary["stop"]["kind"] == "steady" and summary["stop"]["t"] == st["t"]
    assert 1.0 < st["t"] < 100.0 and st["tol"] == 1e-6 and st["rate"] < 1e-6
    rows = list(csv.DictReader(open(tmp_path / "energy.csv")))
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["steady"] == st and on_disk["final"]["t"] == st["t"]
    assert float(rows[-1]["t"]) == st["t"] and float(rows[-1]["energy"]) == \
        on_disk["final"]["energy"]
    assert on_disk["snapshots"][-1]["t"] == st["t"]
    E0 = float(rows[0]["energy"])
    quiet = [relative_rate({k: float(v) for k, v in row.items() if v != ""}, E0)
             for row in rows if float(row["t"]) >= st["t"] / 2]
    assert len(quiet) >= STEPS and max(quiet) < 1e-6
    assert sc.time.steady_tol == 1e-6 and on_disk["scene"]["time"]["steady_tol"] == 1e-6


def test_off_by_default_the_run_goes_to_t_end(tmp_path):
    sc = _relaxing(t_end=30.0)
    assert sc.time.steady_tol == 0.0 and scene_mod.validate({"surface": {}}).time.steady_tol == 0
    r = Run(sc, tmp_path, echo=lambda *a, **k: None)
    summary = r.execute()
    assert summary["status"] == "completed" and "stop" not in summary
    assert "steady" not in summary and summary["final"]["t"] == 30.0


def test_bdf5_at_1e_12_completes_with_auto_and_stagnates_with_all(tmp_path):
    """The issue's case: BDF5 at rtol = atol = 1e-12 on the Q-tensor scene. "auto" measures
    u and q (613 steps to t = 10); "all" crawls with steps of 1e-7 - 1e-5 and is stopped as
    stagnated after two blocks instead of taking 4e6 steps."""
    def scene(**time):
        return scene_mod.load(ROOT / "run/scenes/flat_qtensor_1d.toml", [
            "time.scheme=bdf5", "time.rtol=1e-12", "time.atol=1e-12", "output.vtk=false",
            "output.plots=false", "output.progress=1e9"] + [f"time.{k}={v}" for k, v in
                                                             time.items()])
    sc = scene()
    assert sc.error_control == "differential"
    r = Run(sc, tmp_path / "auto", echo=lambda *a, **k: None)
    assert r.execute()["counters"]["steps"] < 2000
    r = Run(scene(error_control="all"), tmp_path / "all", echo=lambda *a, **k: None)
    try:
        r.execute()
        raise AssertionError("not stopped")
    except RunStopped as stop:
        assert stop.kind == "stagnated", stop
    assert len(r.log.rows) == 2 * BLOCK          # (t = 0 and the steps before the last)
    assert r.stop.t == r.log.rows[-1]["t"]
