"""Bad input gets one clear line naming the key and what is allowed, and a non-zero exit;
a run that stops early keeps what it computed."""
from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from run.__main__ import main
from run.process.errors import RunStopped
from run.output.formats import read_energy_csv

from conftest import ROOT

SCENE = str(ROOT / "run/scenes/flat_twist_1d.toml")
QUICK = ["--set", "surface.cells=[4,40]", "--set", "time.t_end=0.002",
         "--set", "output.plots=false", "--set", "output.vtk=false"]


def cli(capsys, *args, out=None):
    argv = [SCENE, *QUICK, *args] if not (args and args[0].endswith(".toml")) else list(args)
    if out is not None:
        argv += ["--out", str(out)]
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


BAD = [
    (["--set", "flow.gauge=upr"], ["flow.gauge", "material, upper, lower, jaumann"]),
    (["--set", "flow.time_derivative=lie"], ["flow.time_derivative", "jaumann"]),
    (["--set", "energy.omga=1"], ["energy.omga", "did you mean 'omega'", "K, omega"]),
    (["--set", "enrgy.K=1"], ["enrgy", "did you mean 'energy'"]),
    (["--set", "energy.K=0"], ["energy.K", "positive"]),
    (["--set", "energy.K=-0.1"], ["energy.K", "positive"]),
    (["--set", "energy.omega=0"], ["energy.omega", "positive"]),
    (["--set", "flow.mobility=-1"], ["flow.mobility", "positive"]),
    (["--set", "time.dt=0"], ["time.dt", "positive"]),
    (["--set", "time.t_end=-1"], ["time.t_end", "positive"]),
    (["--set", "time.t_end=nan"], ["time.t_end", "positive"]),
    (["--set", "energy.K=abc"], ["energy.K", "must be a number"]),
    (["--set", "surface.cells=[2,2]"], ["surface.cells", "too coarse"]),
    (["--set", "surface.cells=[4,40.5]"], ["surface.cells", "integers"]),
    (["--set", "discretization.degree=3"], ["discretization.degree", "supported: 1, 2"]),
    (["--set", 'field.initial=["cos(2*pi*y", "0"]'], ["field.initial", "cannot parse"]),
    (["--set", "field.initial=[\"__import__('os').system('true')\", \"0\"]"],
     ["field.initial", "not allowed"]),
    (["--set", 'field.initial=["y.real", "0"]'], ["field.initial", "not allowed"]),
    (["--set", 'field.initial=["exp", "0"]'], ["field.initial", "unknown name"]),
    (["--set", 'field.initial=["cosh(y)", "0"]'], ["field.initial", "'cosh' is not allowed"]),
    (["--set", 'field.initial=["x", "0"]'], ["field.initial", "depend on y only"]),
    (["--set", 'field.initial=["1"]'], ["field.initial", "two expressions"]),
    (["--set", 'field.initial=["y", "0"]'], ["field.initial", "not periodic"]),
    (["--set", 'field.initial=["log(y - 2)", "0"]'], ["field.initial", "NaN"]),
    (["--set", 'surface.displacement=["0", "0.3*sin(2*pi*y)"]'],
     ["surface.displacement", "folds the initial surface"]),
    (["--set", "time.scheme=rk4"], ["time.scheme", "euler, bdf2"]),
    (["--set", "noequals"], ["--set", "key=value"]),
]


@pytest.mark.parametrize("args,needles", BAD, ids=[a[-1][:40] for a, _ in BAD])
def test_bad_input_one_line_error(args, needles, capsys, tmp_path):
    code, out, err = cli(capsys, *args, out=tmp_path / "o")
    assert code == 2, (out, err)
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("gaugeflow: error: ")
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert "Traceback" not in err


def test_missing_and_malformed_scene_files(capsys, tmp_path):
    code, _, err = cli(capsys, str(tmp_path / "nope.toml"))
    assert code == 2 and "cannot read scene" in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[surface]\ncells = [4, \n")
    code, _, err = cli(capsys, str(bad))
    assert code == 2 and "malformed TOML" in err


def test_folding_stops_cleanly_and_keeps_results(capsys, tmp_path):
    # A half-turn twist makes the material model fold at t ~ 0.01 (design §1): the run must
    # stop with exit code 3 and a clear message, and keep energy.csv, the last state and plots.
    out = tmp_path / "fold"
    code, stdout, err = cli(
        capsys, SCENE, "--set", "surface.cells=[4,100]", "--set", "time.t_end=0.05",
        "--set", 'field.initial=["cos(pi/2*sin(pi*y)**2)", "sin(pi/2*sin(pi*y)**2)"]',
        out=out)
    assert code == 3, (stdout, err)
    assert "folds" in err and "det(dX/dY)" in err
    e = read_energy_csv(out / "energy.csv")
    assert len(e["t"]) > 10 and 0.005 < e["t"][-1] < 0.02
    assert np.all(np.isfinite(e["energy"])) and np.all(np.diff(e["energy"]) <= 0)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "stopped" and s["stop"]["kind"] == "tangled"
    assert s["final"]["t"] == pytest.approx(e["t"][-1])
    assert (out / "surface_last.vtu").exists() and (out / "energy.png").exists()
    assert (out / "field.png").exists()


def test_repeated_solver_failure_stops_cleanly(capsys, tmp_path):
    # No Newton iteration allowed: every step fails, PETSc retries with smaller steps, then
    # the run stops with a message saying what to try.
    out = tmp_path / "div"
    code, stdout, err = cli(capsys, "--set", "petsc.snes_max_it=0", out=out)
    assert code == 3
    assert "nonlinear solve failed repeatedly" in err and "time.dt" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["stop"]["kind"] == "diverged"
    assert len(read_energy_csv(out / "energy.csv")["t"]) == 1  # the initial row is kept


def test_nan_in_state_is_detected(tmp_path):
    from run.problem import build_problem, set_initial_state
    from conftest import make_scene
    sc = make_scene()
    from run.driver.checks import Diagnosis, StateIsSound, Step
    p = build_problem(sc)
    set_initial_state(p, sc)
    sound = StateIsSound(0.0, True, Diagnosis(sc.flow, sc.consistent, []))
    assert sound.check(Step.measured(p, 0.0, 0.0, 0.0)) is None
    p.y.x.array[3] = np.nan
    stop = sound.check(Step.measured(p, 0.0, 0.5, 0.5))
    assert isinstance(stop, RunStopped)
    assert stop.kind == "nan" and "NaN" in str(stop)


def test_python3_on_path_without_dolfinx_reexecs_the_system_python(tmp_path):
    py = shutil.which("python3")
    probe = subprocess.run([py, "-c", "import dolfinx"], capture_output=True)
    if probe.returncode == 0:
        pytest.skip("the python3 on PATH has dolfinx; nothing to re-execute")
    p = subprocess.run([py, "-m", "run", "--help"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "SCENE" in p.stdout.upper(), p.stderr
