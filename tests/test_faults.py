"""Every bad input and every fault ends cleanly: one line that names the problem, the exit
code of its class, no traceback, nothing lost, nothing written outside the output folder.

Each case runs the real entry point (``python3 -m run``, ``run.batch``, ``run.bench``,
``run.compare``) as a subprocess in an empty working directory and checks: the exit code,
exactly one ``gaugeflow: error|stopped|internal error`` line on stderr containing the case's
words (the key, the bound...), no ``Traceback`` anywhere, summary.json's status and stop
kind where a run started, and that every file that appeared is inside the output folder.
Signal cases interrupt a real running process (``send_signal``) after it has logged steps
and check that energy.csv still holds every accepted step as whole lines.

Exit codes (README, run/cli.py): 1 internal error, 2 bad input, 3 stopped early, 128+n
stopped by signal n. Which guard each case exercises is its ``guard`` entry.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import ROOT

PY = sys.executable
SCENE1 = str(ROOT / "run/scenes/flat_twist_1d.toml")
SCENE2 = str(ROOT / "run/scenes/flat_twist_2d.toml")
FAST = ["--set", "surface.cells=[4,40]", "--set", "time.t_end=0.002", "--set",
        "output.plots=false", "--set", "output.vtk=false"]
# a run that takes steps for a long while (fixed steps of 1e-3 up to t = 10), to be interrupted
LONG = ["--set", "surface.cells=[4,60]", "--set", "time.adaptive=false", "--set",
        "time.dt=1e-3", "--set", "output.plots=false", "--set", "output.times=[0, 0.005]"]
ERROR_PREFIXES = ("gaugeflow: error:", "gaugeflow: stopped:", "gaugeflow: internal error:",
                  "gaugeflow bench: error:")


def env(**extra):
    e = dict(os.environ, PYTHONPATH=str(ROOT), OMPI_ALLOW_RUN_AS_ROOT="1",
             OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    e.update(extra)
    return e


def mpirun():
    m = shutil.which("mpirun")
    if m is None:
        pytest.skip("mpirun not installed")
    return [m, "-n", "2"]


def files_under(d: Path) -> set[Path]:
    return {p for p in d.rglob("*") if p.is_file()}


def readable(d: Path):
    """Everything in an output folder is whole: no temporary files, summary.json loads, every
    .vtu/.pvd is complete XML (a write cut short would not parse)."""
    assert not list(d.glob(".*.tmp"))
    if (d / "summary.json").exists():
        json.loads((d / "summary.json").read_text())
    for f in list(d.glob("*.vtu")) + list(d.glob("*.pvd")):
        ET.parse(f)


@dataclass
class Result:
    code: int
    out: str
    err: str
    cwd: Path

    @property
    def error_lines(self):
        return [line for line in self.err.splitlines() if line.startswith(ERROR_PREFIXES)]

    def summary(self, out="out"):
        return json.loads((self.cwd / out / "summary.json").read_text())

    def rows(self, out="out"):
        text = (self.cwd / out / "energy.csv").read_text()
        assert text.endswith("\n"), "energy.csv ends in the middle of a line"
        return list(csv.DictReader(text.splitlines()))


def run(tmp_path, args, module="run", out="out", nproc=1, extra_env=None, timeout=300,
        before=None) -> Result:
    """Run an entry point in an empty working directory ``tmp_path/cwd``."""
    cwd = tmp_path / "cwd"
    cwd.mkdir(parents=True, exist_ok=True)
    if before:
        before(cwd)
    # a module (python3 -m run) or a script (an extension: python3 run/extensions/x.py)
    entry = [module] if module.endswith(".py") else ["-m", module]
    cmd = [PY] + entry + list(args) + (["--out", out] if out else [])
    if nproc > 1:
        cmd = mpirun() + cmd
    p = subprocess.run(cmd, cwd=cwd, env=env(**(extra_env or {})), capture_output=True,
                       text=True, timeout=timeout)
    return Result(p.returncode, p.stdout, p.stderr, cwd)


def _report(r: Result, status):
    """With GAUGEFLOW_FAULT_REPORT=FILE, append (case, exit code, summary status, the line)
    to FILE: the table in docs/faults.md is made this way."""
    path = os.environ.get("GAUGEFLOW_FAULT_REPORT")
    if path:
        case = os.environ.get("PYTEST_CURRENT_TEST", "?").split("::")[-1].split(" ")[0]
        line = (r.error_lines or [""])[0] or (r.err.strip().splitlines() or [""])[0]
        with open(path, "a") as fh:
            fh.write(json.dumps({"case": case, "code": r.code, "status": status,
                                 "line": line}) + "\n")


def check(r: Result, code, words=(), status=None, stop=None, out="out", mpi=False,
          allow_outside=()):
    _report(r, status)
    assert r.code == code, (r.code, r.out[-2000:], r.err[-2000:])
    assert "Traceback" not in r.out + r.err, r.err[-3000:]
    lines = r.error_lines
    if code == 0:
        assert not lines, r.err
    else:
        assert len(lines) == 1, r.err
        for w in words:
            assert w in lines[0], (w, lines[0])
        assert len(lines[0]) < 1000, len(lines[0])
    if not mpi:
        # nothing but gaugeflow's own lines on stderr (no PETSc blocks, no warnings module)
        stray = [line for line in r.err.splitlines()
                 if line.strip() and not line.startswith(("gaugeflow", "  "))]
        assert not stray, stray
    if status is not None:
        s = r.summary(out)
        assert s["status"] == status, s.get("stop")
        if stop is not None:
            assert s["stop"]["kind"] == stop, s["stop"]
    outside = [p for p in files_under(r.cwd) if out is None or
               (r.cwd / out) not in p.parents and p.name not in allow_outside]
    assert not outside, outside


# -- bad input: scene files, --set values, limits, --out, options ----------------------------------
def _write(name, content, mode="w"):
    def f(cwd):
        with open(cwd / name, mode) as fh:
            fh.write(content)
    return f


@dataclass
class Case:
    id: str
    args: list
    code: int
    words: tuple
    guard: str
    before: object = None
    status: str | None = None
    stop: str | None = None
    allow_outside: tuple = ()
    module: str = "run"
    out: str | None = "out"


NESTED_TOML = "[surface]\nkind = \"periodic-rectangle\"\n[petsc]\nx = " + "[" * 50000 + \
    "]" * 50000 + "\n"
DEEP_EXPR = "(" * 150 + "y" + ")" * 150
LONG_EXPR = "+".join(["sin(2*pi*y)"] * 9000)     # > 100 kB

BAD = [
    Case("non-utf8-scene", ["s.toml"], 2, ("not UTF-8",), "scene.read_text",
         _write("s.toml", b"\xff\xfe[surface]\n", "wb"), allow_outside=("s.toml",)),
    Case("empty-scene", ["s.toml"], 2, ("is empty", "[surface]"), "scene.load: required table",
         _write("s.toml", ""), allow_outside=("s.toml",)),
    Case("scene-is-a-folder", ["."], 2, ("is a folder",), "scene.read_text"),
    Case("scene-dev-zero", ["/dev/zero"], 2, ("not a regular file",), "scene.read_text"),
    Case("scene-too-large", ["s.toml"], 2, ("kB",), "scene.read_text: MAX_SCENE_BYTES",
         _write("s.toml", "# " + "x" * (1 << 21) + "\n"), allow_outside=("s.toml",)),
    Case("malformed-toml", ["s.toml"], 2, ("malformed TOML",), "scene.parse_toml",
         _write("s.toml", "[surface]\ncells = [4, \n"), allow_outside=("s.toml",)),
    Case("toml-nested-too-deeply", ["s.toml"], 2, ("nested too deeply",),
         "scene.parse_toml: RecursionError", _write("s.toml", NESTED_TOML),
         allow_outside=("s.toml",)),
    Case("401-digit-K", [SCENE1, "--set", "energy.K=" + "1" * 401], 2,
         ("energy.K", "64 bits", "401 digits"), "scene._too_big"),
    Case("401-digit-t_end", [SCENE1, "--set", "time.t_end=" + "9" * 401], 2,
         ("time.t_end", "64 bits"), "scene._too_big"),
    Case("inline-table-for-number", [SCENE1, "--set", "energy.K={ value = 0.1 }"], 2,
         ("energy.K = { value = 0.1 }", "must be a number"), "tomltext.show"),
    Case("bool-for-number", [SCENE1, "--set", "energy.K=true"], 2,
         ("energy.K = true:", "must be a number"), "tomltext.show"),
    Case("long-expression-abbreviated", [SCENE1, "--set", f'field.initial=["{LONG_EXPR}", "0"]'],
         2, ("field.initial", "characters"), "expr MAX_LENGTH + tomltext.abbreviate"),
    Case("deep-expression", [SCENE1, "--set", f'field.initial=["{"+".join(["y"] * 400)}", "0"]'],
         2, ("field.initial", "nested too deeply"), "expr._depth"),
    Case("unknown-key-suggests", [SCENE1, "--set", "energy.omga=1"], 2,
         ("energy.omga", "did you mean 'omega'"), "scene.validate"),
    Case("section-not-a-table", ["s.toml"], 2, ("[energy] must be a table",), "scene.validate",
         _write("s.toml", "energy = 5\n[surface]\nkind = \"periodic-rectangle\"\n"),
         allow_outside=("s.toml",)),
    Case("huge-cell-count", [SCENE1, "--set", "surface.cells=[25, 1000000000]"], 2,
         ("surface.cells", "limits.max_unknowns"), "scene._limits: max_unknowns"),
    Case("huge-quadrature-degree", [SCENE1, "--set", "discretization.quadrature_degree=100000"],
         2, ("discretization.quadrature_degree", "limits.max_quadrature_degree"),
         "scene._limits: max_quadrature_degree"),
    Case("too-many-snapshots", [SCENE1, "--set",
                                "output.times=[" + ",".join(f"{i}e-6" for i in range(5000)) + "]"],
         2, ("output.times", "limits.max_snapshots"), "scene._limits: max_snapshots"),
    Case("too-many-fixed-steps", [SCENE1, "--set", "time.adaptive=false", "--set", "time.dt=1e-9",
                                  "--set", "time.dt_min=1e-12"], 2,
         ("limits.max_steps",), "scene._limits: max_steps"),
    Case("lowered-limit-applies", [SCENE1, "--set", "limits.max_unknowns=100"] + FAST, 2,
         ("limits.max_unknowns = 100",), "scene._limits reads [limits]"),
    Case("absurd-size", [SCENE1, "--set", "surface.size=[1e-300, 1]"], 2,
         ("surface.size", "[1e-06, 1e+06]"), "schema._size_check"),
    Case("out-is-a-file", [SCENE1] + FAST, 2, ("--out", "existing file"), "outdir.check_path",
         _write("out", "x"), out="out"),
    Case("out-below-a-file", [SCENE1] + FAST, 2, ("is a file",), "outdir.check_path",
         _write("f", "x"), out="f/out", allow_outside=("f",)),
    Case("out-read-only", [SCENE1] + FAST, 2, ("--out", "cannot create"), "outdir.check_path",
         out="/proc/gaugeflow-out"),
    Case("out-holds-a-previous-run", [SCENE1] + FAST, 2, ("not empty", "--overwrite"),
         "outdir.check_path: refuse non-empty",
         lambda cwd: ((cwd / "out").mkdir(), (cwd / "out" / "surface_0004.vtu").write_text("old"))),
    Case("single-dash-out", [SCENE1, "-out", "x"] + FAST, 2, ("-out", "two dashes"),
         "petsc_options.unprefixed_leftovers"),
    Case("unprefixed-petsc-option", [SCENE1, "-ts_type", "bdf"] + FAST, 2,
         ("-ts_type", "-gf_ts_type"), "petsc_options.unprefixed_leftovers"),
    Case("petsc-unknown-type", [SCENE1, "-gf_ksp_type", "nonsense"] + FAST, 2,
         ("-gf_ksp_type nonsense", "Unable to find requested KSP type"),
         "stepper: PETSc.Error at setFromOptions"),
    Case("petsc-bad-number", [SCENE1, "-gf_snes_rtol", "abc"] + FAST, 2,
         ("-gf_snes_rtol abc", "no numeric value"), "stepper: PETSc.Error at setFromOptions"),
    Case("petsc-explicit-ts", [SCENE1, "-gf_ts_type", "rk"] + FAST, 2,
         ("-gf_ts_type rk", "explicit"), "stepper: PETSc.Error at setFromOptions"),
    Case("petsc-table-unknown-type", [SCENE1, "--set", "petsc.ksp_type=nonsense"] + FAST, 2,
         ("-gf_ksp_type nonsense",), "stepper: blame() covers the [petsc] table"),
    Case("unknown-argument", [SCENE1, "--bogus"], 2, ("unrecognized arguments: --bogus",),
         "cli.ArgumentParser.error"),
    Case("missing-scene-argument", [], 2, ("required: scene",), "cli.ArgumentParser.error"),
    Case("missing-scene-file", ["nope.toml"], 2, ("cannot read scene",), "scene.read_text"),
    Case("not-periodic-initial-field", [SCENE1, "--set", 'field.initial=["y", "0"]'] + FAST, 2,
         ("field.initial", "not periodic"), "compose.set_initial_state",
         status="failed", stop="bad-input"),
    Case("nan-initial-field-no-warning", [SCENE1, "--set", 'field.initial=["log(y - 2)", "0"]']
         + FAST, 2, ("field.initial", "NaN"), "compose.set_initial_state + np.errstate",
         status="failed", stop="bad-input"),
    Case("bench-unknown-benchmark", ["nonsense"], 2, ("invalid choice",),
         "cli.ArgumentParser.error", module="run.bench", out=None),
    Case("bench-docs-read-only", ["hard", "--quick", "--docs", "/proc/gaugeflow-docs", "--work",
                                  "w"], 2, ("--docs", "cannot create"), "outdir.prepare (bench)",
         module="run.bench", out=None, allow_outside=()),
    Case("compare-not-a-run", ["."], 2, ("not a finished gaugeflow run folder",),
         "compare.load", module="run.compare", out=None),
    # --- issue 21: misc (steady stop, stagnation, --out, tangle_tol, overridden TS options) ---
    Case("steady-tol-negative", [SCENE1, "--set", "time.steady_tol=-1e-6"] + FAST, 2,
         ("time.steady_tol = -1e-06", "non-negative"), "schema: time.steady_tol _nonneg"),
    Case("steady-tol-a-string", [SCENE1, "--set", "time.steady_tol=small"] + FAST, 2,
         ("time.steady_tol", "must be a number"), "scene checks: type of time.steady_tol"),
    Case("steady-tol-infinite", [SCENE1, "--set", "time.steady_tol=inf"] + FAST, 2,
         ("time.steady_tol", "finite"), "schema: time.steady_tol _nonneg"),
    Case("max-steps-ahead-negative", [SCENE1, "--set", "limits.max_steps_ahead=-1"] + FAST, 2,
         ("limits.max_steps_ahead = -1", "integer in [0"), "schema: limits.max_steps_ahead"),
    Case("tangle-tol-one", [SCENE1, "--set", "output.tangle_tol=1"] + FAST, 2,
         ("output.tangle_tol", "[0, 1)", "every run at t = 0"), "schema: output.tangle_tol"),
    Case("tangle-tol-huge", [SCENE1, "--set", "output.tangle_tol=1e3"] + FAST, 2,
         ("output.tangle_tol = 1000", "[0, 1)"), "schema: output.tangle_tol"),
    Case("out-empty-run", [SCENE1, "--out", ""] + FAST, 2, ("--out is empty", "default"),
         "outdir.out_argument (run)", out=None),
    Case("out-blank-batch", ["s.toml", "--out", "  "], 2, ("--out is empty",),
         "outdir.out_argument (run.batch)", lambda cwd: sweep(cwd, '[[member]]\nname = "a"\n'),
         module="run.batch", out=None, allow_outside=("s.toml",)),
    Case("out-empty-compare", ["some-run", "--out", ""], 2, ("--out is empty",
                                                              "results/compare"),
         "outdir.out_argument (run.compare)", module="run.compare", out=None),
    Case("compare-out-is-a-batch-folder", ["r", "--out", "b"], 2,
         ("--out b is a batch folder", "energies.png"), "outdir.check_compare_out",
         lambda cwd: _finished_run(cwd / "r", cwd / "b"), module="run.compare", out=None,
         allow_outside=("summary.json", "energy.csv", "checkpoint.npz", "batch.md",
                        "energies.png")),
    Case("compare-out-is-a-run-folder", ["r", "--out", "r"], 2,
         ("--out r is a run folder",), "outdir.check_compare_out",
         lambda cwd: _finished_run(cwd / "r"), module="run.compare", out=None,
         allow_outside=("summary.json", "energy.csv", "checkpoint.npz")),
    Case("petsc-ts-max-time", [SCENE1, "-gf_ts_max_time", "5"] + FAST, 2,
         ("-gf_ts_max_time would have no effect", "set time.t_end"),
         "options.overridden_option (stepper)", status="failed", stop="bad-input"),
    Case("petsc-ts-max-steps", [SCENE1, "-gf_ts_max_steps", "3"] + FAST, 2,
         ("-gf_ts_max_steps", "limits.max_steps"), "options.overridden_option (stepper)",
         status="failed", stop="bad-input"),
    Case("petsc-table-ts-dt", [SCENE1, "--set", "petsc.ts_dt=0.1"] + FAST, 2,
         ("[petsc] ts_dt", "set time.dt"), "options.overridden_option ([petsc] table)",
         status="failed", stop="bad-input"),
    Case("petsc-ts-rtol", [SCENE1, "-gf_ts_rtol", "1e-8"] + FAST, 2,
         ("-gf_ts_rtol", "set time.rtol"), "options.overridden_option (stepper)",
         status="failed", stop="bad-input"),
    Case("petsc-ts-adapt-dt-max", [SCENE1, "-gf_ts_adapt_dt_max", "0.1"] + FAST, 2,
         ("-gf_ts_adapt_dt_max", "set time.dt_max"), "options.overridden_option (stepper)",
         status="failed", stop="bad-input"),
    Case("petsc-ts-exact-final-time", [SCENE1, "-gf_ts_exact_final_time", "matchstep"] + FAST,
         2, ("-gf_ts_exact_final_time", "lands exactly"), "options.overridden_option (stepper)",
         status="failed", stop="bad-input"),
    Case("petsc-convergence-test-linear-scheme", [SCENE1, "--set", "time.scheme=linear-euler",
                                                 "-gf_snes_convergence_test", "skip"] + FAST,
         2, ("-gf_snes_convergence_test", "linearly implicit"),
         "options.OVERRIDDEN_LINEARLY_IMPLICIT (stepper)", status="failed", stop="bad-input"),
    # --- issue 21: checkpoint and restart ---
    Case("restart-no-such-folder", ["--restart", "out"], 2, ("--restart out", "no such folder"),
         "checkpoint.read"),
    Case("restart-folder-without-checkpoint", ["--restart", "out"], 2,
         ("no checkpoint.npz", "run the scene again"), "checkpoint.read",
         lambda cwd: _ckpt_run(cwd, ["--set", "output.checkpoint=false"])),
    Case("restart-empty-folder", ["--restart", "out"], 2, ("no checkpoint.npz", "holds no run"),
         "checkpoint.read", lambda cwd: (cwd / "out").mkdir()),
    Case("restart-corrupt-checkpoint", ["--restart", "out"], 2, ("cannot be read", "damaged"),
         "checkpoint.read: np.load", lambda cwd: _damage(cwd, b"PK\x03\x04" + b"x" * 300)),
    Case("restart-truncated-checkpoint", ["--restart", "out"], 2, ("cannot be read",),
         "checkpoint.read: np.load", lambda cwd: _damage(cwd, None)),
    Case("restart-other-gaugeflow-version", ["--restart", "out"], 2,
         ("written by gaugeflow 0.0.1", "this is"), "checkpoint.check_compatible",
         lambda cwd: _edit_header(cwd, gaugeflow="0.0.1")),
    Case("restart-other-format-version", ["--restart", "out"], 2, ("format version 99",),
         "checkpoint.read", lambda cwd: _edit_header(cwd, format_version=99)),
    Case("restart-changes-a-fixed-key", ["--restart", "out", "--set", "flow.gauge=upper"], 2,
         ("differs from the checkpoint's in flow.gauge", "may change only"),
         "checkpoint.check_compatible", lambda cwd: _ckpt_run(cwd)),
    Case("restart-with-another-scene-file", [SCENE2, "--restart", "out"], 2,
         ("differs from the checkpoint's in", "surface.cells"), "checkpoint.check_compatible",
         lambda cwd: _ckpt_run(cwd)),
    Case("restart-another-mesh", ["--restart", "out"], 2, ("the mesh differs",),
         "restart.Checkpoints.restore_problem: mesh fingerprint", lambda cwd: _mesh_changed(cwd),
         status="failed", stop="bad-input", allow_outside=("s.toml", "m.msh")),
    Case("restart-energy-csv-cut", ["--restart", "out"], 2,
         ("energy.csv does not hold",), "restart.Checkpoints.energy_rows",
         lambda cwd: _cut_energy_csv(cwd), status="failed", stop="bad-input"),
    Case("restart-with-overwrite", ["--restart", "out", "--overwrite"], 2,
         ("give no --out or --overwrite",), "run.__main__: --restart", lambda cwd: _ckpt_run(cwd)),
    Case("restart-batch-no-folder", ["s.toml", "--restart"], 2,
         ("--restart continues the batch", "not a folder"), "batch._main: --restart",
         lambda cwd: sweep(cwd, '[vary]\n"flow.gauge" = ["material"]\n'), module="run.batch",
         out="bo", allow_outside=("s.toml",)),
]


def _finished_run(d: Path, batch: Path | None = None):
    """A finished run in ``d`` (the real entry point), and a batch-like folder ``batch``
    holding its own batch.md and energies.png."""
    p = subprocess.run([PY, "-m", "run", SCENE1, "--out", str(d)] + FAST, cwd=d.parent,
                       env=env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    if batch is not None:
        batch.mkdir()
        (batch / "batch.md").write_text("old")
        (batch / "energies.png").write_text("old")


@pytest.mark.parametrize("case", BAD, ids=[c.id for c in BAD])
def test_bad_input(case, tmp_path):
    t0 = time.perf_counter()
    r = run(tmp_path, case.args, module=case.module, out=case.out, before=case.before)
    out = case.out if case.out and not case.out.startswith("/") else "out"
    check(r, case.code, case.words, case.status, case.stop, out=out,
          allow_outside=case.allow_outside + (("out",) if case.id == "out-is-a-file" else ()))
    if case.id.startswith("huge-"):
        # rejected from the scene alone: nothing was allocated or compiled
        assert time.perf_counter() - t0 < 30
    if case.id == "out-holds-a-previous-run":
        assert (r.cwd / "out" / "surface_0004.vtu").read_text() == "old"   # untouched
    if case.id == "long-expression-abbreviated":
        assert len(r.error_lines[0]) < 400
    if case.id == "nan-initial-field-no-warning":
        assert "RuntimeWarning" not in r.err


def test_overwrite_replaces_only_the_previous_runs_files(tmp_path):
    def before(cwd):
        (cwd / "out").mkdir()
        for name in ("surface_0004.vtu", "surface_last.vtu", "summary.json", "notes.txt"):
            (cwd / "out" / name).write_text("old")
    r = run(tmp_path, [SCENE1, "--overwrite", "--set", "output.vtk=true"] + FAST[:-2],
            before=before)
    check(r, 0, status="completed")
    names = {p.name for p in (r.cwd / "out").iterdir()}
    assert "surface_0004.vtu" not in names and "surface_last.vtu" not in names
    assert (r.cwd / "out" / "notes.txt").read_text() == "old"      # not ours: kept
    assert r.summary()["status"] == "completed"


def test_a_raised_limit_lets_the_run_go(tmp_path):
    args = [SCENE1, "--set", "discretization.quadrature_degree=32"] + FAST
    check(run(tmp_path, args), 2, ("limits.max_quadrature_degree = 30",))
    r = run(tmp_path / "b", args + ["--set", "limits.max_quadrature_degree=40"])
    check(r, 0, status="completed")
    assert r.summary()["quadrature_degree"] == 32


def test_unused_petsc_option_is_reported_not_ignored(tmp_path):
    r = run(tmp_path, [SCENE1, "-gf_snes_rtoll", "1e-3"] + FAST)
    check(r, 0, status="completed")
    assert "not used" in r.err and "-gf_snes_rtoll" in r.err
    assert any("-gf_snes_rtoll" in w for w in r.summary()["warnings"])


def test_closed_stdout_is_not_an_error(tmp_path):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    p = subprocess.Popen([PY, "-m", "run", SCENE1, "--out", "out", "--set", "output.progress=0"]
                         + FAST, cwd=cwd, env=env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.readline()
    p.stdout.close()            # like `| head -1`
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 0, err
    assert "PETSC ERROR" not in err and "Traceback" not in err and "BrokenPipe" not in err
    assert json.loads((cwd / "out" / "summary.json").read_text())["status"] == "completed"


def test_internal_error_goes_to_a_crash_log(tmp_path):
    # a genuine bug, injected from outside the package (the energy assembly raises)
    code = ("import sys; from run import problem; "
            "problem.GradientFlow.energies = lambda self: {}['energy']; "
            "from run.__main__ import main; sys.exit(main(sys.argv[1:]))")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    p = subprocess.run([PY, "-c", code, SCENE1, "--out", "out"] + FAST, cwd=cwd, env=env(),
                       capture_output=True, text=True, timeout=300)
    r = Result(p.returncode, p.stdout, p.stderr, cwd)
    check(r, 1, ("internal error", "KeyError", "crash.log", "bug in gaugeflow"))
    log = (cwd / "out" / "crash.log").read_text()
    assert "Traceback" in log and "energies" in log
    s = r.summary()
    assert s["status"] == "failed" and s["stop"]["kind"] == "internal-error"


# -- batch --------------------------------------------------------------------------------------
def sweep(cwd, text):
    (cwd / "s.toml").write_text(f'scene = "{SCENE1}"\n' + text)


BATCH_BAD = [
    ("member-name-escapes", '[set]\n"time.t_end" = 0.002\n[[member]]\nname = "../../x"\n',
     ("member name", "../../x"), "batch.NAME"),
    ("member-name-absolute", '[[member]]\nname = "/tmp/x"\n', ("member name",), "batch.NAME"),
    ("set-is-not-a-table", "set = 5\n", ("set = 5", "table"), "batch._table"),
    ("unknown-key-in-vary", '[vary]\n"flow.gaug" = ["upper"]\n', ("flow.gaug", "did you mean"),
     "batch.check_members"),
    ("unknown-key-in-set", '[set]\n"energy.Kk" = 1\n', ("energy.Kk",), "batch.check_members"),
    ("bad-value-in-one-member", '[[member]]\nname = "a"\n[[member]]\nname = "b"\n'
     'set = { "energy.K" = -1.0 }\n', ("member 'b'", "energy.K = -1.0"), "batch.check_members"),
    ("too-many-members", "[vary]\n" + "".join(f'"energy.K{i}" = [{", ".join(["1"] * 10)}]\n'
                                               for i in range(7)),
     ("members (at most",), "batch.MAX_MEMBERS"),
]


@pytest.mark.parametrize("name,text,words,guard", BATCH_BAD, ids=[b[0] for b in BATCH_BAD])
def test_bad_sweep_fails_before_any_member_runs(name, text, words, guard, tmp_path):
    r = run(tmp_path, ["s.toml"], module="run.batch", out="a/b/bo",
            before=lambda cwd: sweep(cwd, text))
    check(r, 2, words, out="a/b/bo", allow_outside=("s.toml",))
    assert not (r.cwd / "a").exists()      # nothing was created, nothing ran


def test_missing_scene_and_non_utf8_sweep(tmp_path):
    r = run(tmp_path, ["s.toml"], module="run.batch", out="bo",
            before=_write("s.toml", 'scene = "nope.toml"\n'))
    check(r, 2, ("cannot read scene",), out="bo", allow_outside=("s.toml",))
    r = run(tmp_path, ["t.toml"], module="run.batch", out="bo",
            before=_write("t.toml", b"scene = \xff\n", "wb"))
    check(r, 2, ("not UTF-8",), out="bo", allow_outside=("s.toml", "t.toml"))


def test_batch_refuses_a_folder_that_holds_another_batch(tmp_path):
    def before(cwd):
        sweep(cwd, '[set]\n"time.t_end" = 0.002\n"output.vtk" = false\n')
        (cwd / "bo").mkdir()
        (cwd / "bo" / "batch.csv").write_text("old")
    r = run(tmp_path, ["s.toml"], module="run.batch", out="bo", before=before)
    check(r, 2, ("not empty", "--overwrite"), out="bo", allow_outside=("s.toml",))


# -- signals -------------------------------------------------------------------------------------
def start(tmp_path, args, module="run", out="out", nproc=1, extra_env=None):
    cwd = tmp_path / "cwd"
    cwd.mkdir(exist_ok=True)
    cmd = [PY, "-m", module] + args + ["--out", out]
    if nproc > 1:
        cmd = mpirun() + cmd
    p = subprocess.Popen(cmd, cwd=cwd, env=env(**(extra_env or {})), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    return p, cwd


def wait_rows(csv_path: Path, n: int, p, timeout=240):
    """Wait until energy.csv holds n rows (after its header)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if p.poll() is not None:
            raise AssertionError(f"the run ended before it was interrupted: {p.stderr.read()}")
        try:
            if csv_path.read_text().count("\n") - 1 >= n:
                return
        except OSError:
            pass
        time.sleep(0.05)
    raise AssertionError("the run did not log steps in time")


def finish(p, cwd, timeout=120):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError("the run did not stop after the signal")
    return Result(p.returncode, out, err, cwd)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=["SIGTERM", "SIGINT", "SIGHUP"])
def test_signal_stops_a_run_cleanly(sig, tmp_path):
    p, cwd = start(tmp_path, [SCENE1] + LONG)
    wait_rows(cwd / "out" / "energy.csv", 20, p)
    p.send_signal(sig)
    r = finish(p, cwd)
    check(r, 128 + sig, ("stopped by " + signal.Signals(sig).name,), "stopped", "signal")
    rows, s = r.rows(), r.summary()
    assert len(rows) >= 20 and float(rows[-1]["t"]) == pytest.approx(s["final"]["t"])
    steps = [float(x["t"]) for x in rows]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)
    assert (cwd / "out" / "surface_last.vtu").exists()
    readable(cwd / "out")


def test_signal_during_a_long_step_ends_it_at_once(tmp_path):
    """A step whose Newton iteration never stops (tolerances 0, 50000 iterations: minutes per
    attempt) is abandoned on a signal: the stepper fails the solve in progress on every rank,
    instead of the run waiting for the step to end."""
    p, cwd = start(tmp_path, [SCENE1] + LONG + [
        "-gf_snes_rtol", "0", "-gf_snes_atol", "0", "-gf_snes_stol", "0", "-gf_snes_max_it",
        "50000", "-gf_snes_linesearch_type", "basic"])
    wait_rows(cwd / "out" / "energy.csv", 1, p)
    time.sleep(1.0)          # inside the first step's Newton iteration
    p.send_signal(signal.SIGTERM)
    r = finish(p, cwd, timeout=60)
    check(r, 143, ("SIGTERM",), "stopped", "signal")
    assert len(r.rows()) == 1     # the step in progress was not accepted


def test_second_sigint_during_the_final_writes(tmp_path):
    p, cwd = start(tmp_path, [SCENE2, "--set", "output.plots=true", "--set",
                              "surface.cells=[8,60]"])
    wait_rows(cwd / "out" / "energy.csv", 15, p)
    p.send_signal(signal.SIGINT)
    time.sleep(0.05)
    for _ in range(3):   # again, while it writes the last state and the pictures
        p.send_signal(signal.SIGINT)
        time.sleep(0.1)
    r = finish(p, cwd)
    check(r, 130, ("SIGINT",), "stopped", "signal")
    s = r.summary()
    assert s["final"]["t"] == pytest.approx(float(r.rows()[-1]["t"]))
    readable(cwd / "out")     # no half-written file anywhere
    for png in set(s.get("not_written", [])) & {"energy.png", "field.png"}:
        assert not (cwd / "out" / png).exists()


def test_sigterm_during_form_compilation_and_the_cache_afterwards(tmp_path):
    cache = tmp_path / "jit"
    p, cwd = start(tmp_path, [SCENE1] + FAST, extra_env={"GAUGEFLOW_JIT_CACHE": str(cache)})
    t0 = time.time()
    while not list(cache.glob("*.c")) and time.time() - t0 < 120:
        time.sleep(0.01)
    p.send_signal(signal.SIGTERM)
    r = finish(p, cwd)
    check(r, 143, ("SIGTERM", "during set-up"), "stopped", "signal")
    r2 = run(tmp_path, [SCENE1, "--overwrite"] + FAST,
             extra_env={"GAUGEFLOW_JIT_CACHE": str(cache)}, timeout=600)
    check(r2, 0, status="completed")


def test_killed_compilation_does_not_break_later_runs(tmp_path):
    """SIGKILL while FFCx compiles leaves a .c without its .c.cached in the cache (the state
    that made every later run fail with FFCx's TimeoutError): the next run must recompile."""
    cache = tmp_path / "jit"
    p, cwd = start(tmp_path, [SCENE1] + FAST, extra_env={"GAUGEFLOW_JIT_CACHE": str(cache)})
    stale = []
    t0 = time.time()
    while not stale and time.time() - t0 < 120:
        stale = [c for c in cache.glob("*.c") if not Path(str(c) + ".cached").exists()]
        time.sleep(0.005)
    p.kill()
    p.communicate()
    assert stale and stale[0].exists(), "no compilation was caught in progress"
    assert not Path(str(stale[0]) + ".cached").exists()
    s = json.loads((cwd / "out" / "summary.json").read_text())
    t1 = time.time()
    while s["status"] == "running" and time.time() - t1 < 10:   # the watchdog's update
        time.sleep(0.1)
        s = json.loads((cwd / "out" / "summary.json").read_text())
    assert s["status"] == "stopped" and s["stop"]["kind"] == "killed"
    r2 = run(tmp_path, [SCENE1, "--overwrite"] + FAST,
             extra_env={"GAUGEFLOW_JIT_CACHE": str(cache)}, timeout=600)
    check(r2, 0, status="completed")


def test_sigkill_mid_run_is_recorded_by_the_watchdog(tmp_path):
    p, cwd = start(tmp_path, [SCENE1] + LONG)
    wait_rows(cwd / "out" / "energy.csv", 20, p)
    p.kill()
    p.communicate()
    t0 = time.time()
    s = {"status": "running"}
    while s["status"] == "running" and time.time() - t0 < 10:
        time.sleep(0.1)
        s = json.loads((cwd / "out" / "summary.json").read_text())
    assert s["status"] == "stopped" and s["stop"]["kind"] == "killed", s
    rows = list(csv.DictReader((cwd / "out" / "energy.csv").read_text().splitlines()))
    assert s["stop"]["t"] == pytest.approx(float(rows[-1]["t"]))


def test_sigint_stops_the_whole_batch(tmp_path):
    def before(cwd):
        sweep(cwd, '[set]\n"surface.cells" = [4, 60]\n"time.adaptive" = false\n'
                   '"time.dt" = 1e-3\n"output.plots" = false\n"output.vtk" = false\n'
                   '[vary]\n"flow.gauge" = ["material", "upper", "lower"]\n')
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    before(cwd)
    p = subprocess.Popen([PY, "-m", "run.batch", "s.toml", "--out", "bo", "--set",
                          "time.t_end=0.05"], cwd=cwd, env=env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    wait_rows(cwd / "bo" / "gauge=upper" / "energy.csv", 10, p)
    p.send_signal(signal.SIGINT)
    r = finish(p, cwd)
    check(r, 130, ("batch was stopped by SIGINT",), out="bo", allow_outside=("s.toml",))
    rows = {x["member"]: x["status"] for x in
            csv.DictReader((cwd / "bo" / "batch.csv").read_text().splitlines())}
    assert rows == {"gauge=material": "completed", "gauge=upper": "stopped (signal)",
                    "gauge=lower": "not run"}
    assert json.loads((cwd / "bo" / "gauge=upper" / "summary.json").read_text())["status"] \
        == "stopped"
    assert not (cwd / "bo" / "gauge=lower").exists()


# -- the disk ------------------------------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A real file system that fills up: a tmpfs of a given size (needs root)."""
    mounts = []

    def make(size_kb: int) -> Path:
        d = tmp_path / f"disk{len(mounts)}"
        d.mkdir()
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(d)],
                           capture_output=True)
        if p.returncode != 0:
            pytest.skip("cannot mount a small tmpfs here (needs root)")
        mounts.append(d)
        return d
    yield make
    for d in mounts:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


@pytest.mark.parametrize("size_kb,vtk,what", [(700, True, ".vtu"), (20, False, "energy.csv")],
                         ids=["full-during-snapshot", "full-during-energy-csv"])
def test_full_disk_stops_cleanly_and_keeps_whole_rows(size_kb, vtk, what, tmp_path,
                                                      small_disk):
    disk = small_disk(size_kb)
    r = run(tmp_path, [SCENE1, "--set", f"output.vtk={str(vtk).lower()}", "--set",
                       "output.plots=false"], out=str(disk / "o"))
    assert r.code == 3, r.err
    assert len(r.error_lines) == 1 and "No space left on device" in r.error_lines[0]
    assert what in r.error_lines[0] and "Traceback" not in r.err
    text = (disk / "o" / "energy.csv").read_text()
    assert text.endswith("\n")
    rows = list(csv.DictReader(text.splitlines()))
    assert len(rows) >= 1 and all(len(x) == len(rows[0]) and None not in x.values()
                                  for x in rows)
    s = json.loads((disk / "o" / "summary.json").read_text())
    assert s["status"] == "stopped" and s["stop"]["kind"] == "output-error"
    readable(disk / "o")
    assert not files_under(r.cwd)      # nothing written anywhere else


def test_output_folder_that_disappears(tmp_path):
    p, cwd = start(tmp_path, [SCENE1] + LONG)
    wait_rows(cwd / "out" / "energy.csv", 20, p)
    shutil.rmtree(cwd / "out")
    r = finish(p, cwd)
    check(r, 3, ("disappeared", "written again"), "stopped", "output-error")
    rows, s = r.rows(), r.summary()
    assert len(rows) >= 20 and float(rows[-1]["t"]) == pytest.approx(s["final"]["t"])
    assert s["final"]["t"] < 5    # noticed at the next step, not at t_end = 10
    assert (cwd / "out" / "surface_last.vtu").exists()
    readable(cwd / "out")


@pytest.mark.parametrize("remove_folder, words", [(True, "disappeared"), (False, "replaced")])
def test_folder_removed_file_by_file_is_named_as_the_lost_folder(tmp_path, remove_folder, words):
    """rm -r deletes energy.csv before the folder: a check in between sees the file gone; by the
    time the run stops (settle) the failure must be the folder's, unless the folder is still
    there (then another program removed or replaced the file). Deterministic: no run."""
    from run.outdir import OutputFolder
    out = tmp_path / "out"
    out.mkdir()
    log = out / "energy.csv"
    log.write_text("t,energy\n")
    folder = OutputFolder(out)
    with open(log) as fh:
        log.unlink()                       # the first half of rm -r
        folder.check(log, fh.fileno())
        assert folder.failure is not None and "replaced" in folder.failure.describe()
        if remove_folder:
            out.rmdir()                    # the second half
        folder.settle()
    assert words in folder.failure.describe()


def test_energy_log_replaced_by_another_program(tmp_path):
    """A second run (or anything else) replacing energy.csv is named as such, not as a lost
    folder, and the run's own rows are written again in full."""
    p, cwd = start(tmp_path, [SCENE1] + LONG)
    log = cwd / "out" / "energy.csv"
    wait_rows(log, 20, p)
    other = cwd / "out" / "other.tmp"
    other.write_text("t,energy\n0,1\n")
    os.replace(other, log)
    r = finish(p, cwd)
    check(r, 3, ("energy.csv", "replaced", "written again"), "stopped", "output-error")
    assert "disappeared" not in r.err
    rows, s = r.rows(), r.summary()
    assert len(rows) >= 20 and float(rows[-1]["t"]) == pytest.approx(s["final"]["t"])


# -- the same under mpirun -n 2 ------------------------------------------------------------------
@pytest.mark.parametrize("case", [c for c in BAD if c.id in (
    "unknown-key-suggests", "out-is-a-file", "out-holds-a-previous-run", "petsc-unknown-type",
    "single-dash-out", "not-periodic-initial-field", "huge-cell-count")], ids=lambda c: c.id)
def test_bad_input_under_mpirun(case, tmp_path):
    r = run(tmp_path, case.args, module=case.module, out=case.out, before=case.before, nproc=2)
    check(r, case.code, case.words, case.status, case.stop, mpi=True,
          allow_outside=case.allow_outside + (("out",) if case.id == "out-is-a-file" else ()))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_to_mpirun_stops_both_ranks_cleanly(sig, tmp_path):
    p, cwd = start(tmp_path, [SCENE1] + LONG, nproc=2)
    wait_rows(cwd / "out" / "energy.csv", 20, p)
    p.send_signal(sig)     # mpirun forwards SIGTERM to the ranks, SIGKILL ~1 s later
    try:
        p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError("mpirun did not stop")
    s = json.loads((cwd / "out" / "summary.json").read_text())
    assert s["status"] == "stopped" and s["stop"]["kind"] in ("signal", "killed"), s["stop"]
    text = (cwd / "out" / "energy.csv").read_text()
    assert text.endswith("\n")
    rows = list(csv.DictReader(text.splitlines()))
    assert len(rows) >= 20
    readable(cwd / "out")
    assert not [f for f in files_under(cwd) if (cwd / "out") not in f.parents]


def test_batch_member_name_under_mpirun(tmp_path):
    r = run(tmp_path, ["s.toml"], module="run.batch", out="a/bo", nproc=2,
            before=lambda cwd: sweep(cwd, '[[member]]\nname = "../../x"\n'))
    check(r, 2, ("member name",), out="a/bo", mpi=True, allow_outside=("s.toml",))
    assert not (r.cwd / "a").exists()


# --- issue 21: [terms] and extension coefficients, well-posedness on closed surfaces, small items ---
LDG_SCRIPT = str(ROOT / "run/extensions/ldg_helfrich.py")
LDG_SCENE = str(ROOT / "run/scenes/sphere_ldg_helfrich.toml")
FO_SPHERE = str(ROOT / "run/scenes/sphere_fo_helfrich.toml")
Q_FIXED = str(ROOT / "run/scenes/sphere_qtensor_fixed.toml")
# a coarse, short closed-surface run (the well-posedness cases stop at t = 0)
SMALL_SPHERE = ["--set", "surface.refinement=1", "--set", "time.t_end=2e-3", "--set",
                "output.plots=false", "--set", "output.vtk=false"]
BAD_EXTENSION = (
    "import run\nrun.bootstrap_script(__file__)\nfrom run import api\n\n\n"
    "@api.register_term\nclass Bad(api.EnergyTerm):\n    name = \"bad_term\"\n"
    "    coefficients = (\"W\",)\n    kinds = (\"qtensor\",)\n\n"
    "    def __init__(self, V):\n        super().__init__(V=V)\n\n"
    "    def density(self, geo, q):\n        return 0\n\n\n"
    "if __name__ == \"__main__\":\n    api.main(prog=__file__)\n")


def _ldg(*sets):
    return [LDG_SCENE] + [a for s in sets for a in ("--set", s)] + SMALL_SPHERE


ISSUE21_TERMS = [
    Case("terms-missing-extension-coefficient", _ldg("terms.ldg_coupling={L=0.04}"), 2,
         ("[terms.ldg_coupling] needs the coefficient beta",),
         "scene.terms.term_coefficients: required coefficients", module=LDG_SCRIPT),
    Case("terms-missing-builtin-coefficient", [FO_SPHERE, "--set", "energy.kappa=0", "--set",
                                                "terms.helfrich={H0=1}"], 2,
         ("[terms.helfrich] needs the coefficient kappa",),
         "scene.terms.term_coefficients: required coefficients"),
    Case("terms-negative-bending-rigidity", [FO_SPHERE, "--set", "energy.kappa=0", "--set",
                                              "terms.helfrich.kappa=-1"], 2,
         ("terms.helfrich.kappa = -1.0", "must be a non-negative finite number"),
         "scene.terms.coefficient_key: SCHEMA energy.kappa's check"),
    Case("terms-extension-negative-elastic-constant", _ldg("terms.ldg_coupling.L=-0.04"), 2,
         ("terms.ldg_coupling.L = -0.04", "must be a positive finite number"),
         "scene.terms.coefficient_key: SCHEMA energy.L's check", module=LDG_SCRIPT),
    Case("terms-extension-own-bounds", _ldg("terms.ldg_coupling.beta=1e9"), 2,
         ("terms.ldg_coupling.beta", "must be in [-10, 10]"),
         "scene.terms.coefficient_key: the term's bounds", module=LDG_SCRIPT),
    Case("terms-unknown-coefficient-suggests", _ldg("terms.ldg_coupling.bta=0.2"), 2,
         ("terms.ldg_coupling.bta", "did you mean 'beta'"), "scene.terms.term_coefficients",
         module=LDG_SCRIPT),
    Case("terms-coefficient-wrong-type", _ldg('terms.ldg_coupling.L="x"'), 2,
         ('terms.ldg_coupling.L = "x"', "must be a number"), "scene.checks.check_key",
         module=LDG_SCRIPT),
    Case("terms-given-twice-with-energy", _ldg("terms.helfrich={kappa=0.2}"), 2,
         ("[terms.helfrich] is given twice", "energy.kappa = 0.1 > 0"),
         "scene.terms.terms_checks: _own_columns", module=LDG_SCRIPT),
    Case("terms-given-twice-as-a-reported-part", _ldg("terms.extrinsic={K=0.1}"), 2,
         ("[terms.extrinsic] is given twice", "set energy.L instead"),
         "scene.terms.terms_checks: EnergyTerm.columns", module=LDG_SCRIPT),
    Case("terms-table-twice-in-a-scene-file", ["s.toml"], 2,
         ("s.toml", "Cannot declare ('terms', 'ldg_coupling') twice"),
         "scene.parse_toml (TOML: a table is declared once)",
         _write("s.toml", '[surface]\nkind = "sphere"\n[field]\nkind = "qtensor"\n'
                '[terms.ldg_coupling]\nL = 0.04\nbeta = 0.2\n[terms.ldg_coupling]\nL = 0.1\n'),
         module=LDG_SCRIPT, allow_outside=("s.toml",)),
    Case("terms-geometric-on-fixed-surface", [Q_FIXED, "--set", "terms.surface_tension.sigma=1"],
         2, ("[terms.surface_tension]", "fixed surface"), "scene.terms.terms_checks: motion"),
    Case("extension-bad-definition", [LDG_SCENE], 2,
         ("cannot register", "takes no keyword 'W'"), "api.register_term: check_definition",
         _write("bad_ext.py", BAD_EXTENSION), module="bad_ext.py", allow_outside=("bad_ext.py",)),
    Case("ill-posed-upper-lower-on-the-sphere",
         [FO_SPHERE, "--set", "flow.gauge=upper", "--set", "flow.time_derivative=lower"]
         + SMALL_SPHERE, 3, ("ill-posed at t=0", "(q.n)^2", "(x, y, z)"),
         "checks.WellPosed: SymbolCheck in the tangent plane", status="stopped",
         stop="ill-posed"),
    Case("ill-posed-lower-upper-normal-motion",
         [FO_SPHERE, "--set", "flow.gauge=lower", "--set", "flow.time_derivative=upper",
          "--set", "flow.motion=normal"] + SMALL_SPHERE, 3,
         ("ill-posed at t=0", "tangential mobility", "flow.motion = \"normal\""),
         "checks.WellPosed: FlowModel.tangential_mobility", status="stopped", stop="ill-posed"),
    Case("ill-posed-ldg-upper-upper-lower-lower",
         _ldg("flow.gauge=upper-upper", "flow.time_derivative=lower-lower"), 3,
         ("ill-posed at t=0", "Q-tensors", "c = 1 |q|^2"),
         "checks.WellPosed: QTensor.in_frame + symbol_basis", status="stopped",
         stop="ill-posed", module=LDG_SCRIPT),
    Case("geometry-frozen-on-the-flat-rectangle",
         [SCENE1, "--set", "solver.preconditioner=geometry-frozen", "--set",
          "solver.jacobian=matrix-free"] + FAST, 2,
         ("geometry-frozen", "flat rectangle", 'solver.preconditioner = "exact"'),
         "scene.checks._frozen_preconditioner"),
    Case("geometry-frozen-on-a-fixed-surface",
         [Q_FIXED, "--set", "solver.preconditioner=geometry-frozen"], 2,
         ("nothing to freeze", "fixed surface"), "scene.checks._frozen_preconditioner"),
    Case("zero-field-on-the-sphere", [FO_SPHERE, "--set", 'field.initial=["0", "0", "0"]']
         + SMALL_SPHERE, 2, ("is zero on this surface", "critical point", "field.noise"),
         "initial._tangential_part", status="failed", stop="bad-input"),
    Case("normal-field-on-the-sphere", [FO_SPHERE, "--set", 'field.initial=["x", "y", "z"]']
         + SMALL_SPHERE, 2, ("no tangential part", "round-off", "critical point"),
         "initial._tangential_part: ROUND_OFF", status="failed", stop="bad-input"),
]


@pytest.mark.parametrize("case", ISSUE21_TERMS, ids=[c.id for c in ISSUE21_TERMS])
def test_issue21_terms_well_posedness_and_small_items(case, tmp_path):
    r = run(tmp_path, case.args, module=case.module, out=case.out, before=case.before)
    check(r, case.code, case.words, case.status, case.stop, allow_outside=case.allow_outside)
    if case.stop == "ill-posed":
        assert r.summary()["stop"]["t"] == 0.0 and len(r.rows()) == 1   # stopped at t = 0


def test_issue21_extension_help_describes_the_extension(tmp_path):
    r = run(tmp_path, ["--help"], module=LDG_SCRIPT, out=None)
    check(r, 0, out=None)
    assert "Landau-de Gennes-Helfrich" in r.out and "ldg_helfrich.py" in r.out.splitlines()[0]
    assert "python3 -m run" not in r.out


# --- issue 21: mesh files ---------------------------------------------------------------------
# surface.file gets the checks a scene file gets (run/surfaces/meshcheck.py, gmsh.py): each case
# writes a scene s.toml and its mesh m.msh into the working directory. The cases join BAD below
# (a new name, so test_bad_input's parameters stay as they are) for tests/fault_report.py.
import meshfiles as mf  # noqa: E402
import numpy as np  # noqa: E402

MESH_SCENE = ('[surface]\nkind = "mesh"\nfile = "m.msh"\n[field]\nkind = "none"\n[energy]\n'
              'kappa = 1.0\n[flow]\nmotion = "normal"\n[time]\nt_end = 1e-3\ndt = 1e-4\n'
              '[output]\nplots = false\nvtk = false\n')
MESH_FILES = ("s.toml", "m.msh")
SCENE_MESH = str(ROOT / "run/scenes/mesh_file.toml")
SCENE_TORUS = str(ROOT / "run/scenes/torus_fo_helfrich.toml")
SCENE_MCF = str(ROOT / "run/scenes/sphere_mcf.toml")


def _mesh(content, mode="w", scene=MESH_SCENE):
    """Write s.toml (a moving mesh-file scene) and m.msh (``content``; a callable makes it)."""
    def f(cwd):
        (cwd / "s.toml").write_text(scene)
        if callable(content):
            content(cwd / "m.msh")
        else:
            _write("m.msh", content, mode)(cwd)
    return f


def _msh(points, cells, edit=None):
    text = mf.msh2(points, cells)
    return text if edit is None else text.replace(*edit)


TET = (mf.TET_P, mf.TET_C)
MESH_BAD = [
    Case("mesh-file-is-a-folder", ["s.toml"], 2, ('mesh file "m.msh":', "is a folder"),
         "meshcheck.read_text: fstat", _mesh(lambda p: p.mkdir()), allow_outside=MESH_FILES),
    Case("mesh-file-dev-zero", ["s.toml"], 2, ('mesh file "/dev/zero":', "not a regular file"),
         "meshcheck.read_text: fstat", _write("s.toml", MESH_SCENE.replace("m.msh", "/dev/zero")),
         allow_outside=MESH_FILES),
    Case("mesh-file-fifo-does-not-hang", ["s.toml"], 2, ('mesh file "m.msh":',
                                                         "not a regular file"),
         "meshcheck.read_text: O_NONBLOCK + fstat", _mesh(lambda p: os.mkfifo(p)),
         allow_outside=MESH_FILES),
    Case("mesh-file-missing", ["s.toml"], 2, ('mesh file "m.msh":', "cannot be read",
                                              "No such file"), "meshcheck.read_text",
         _write("s.toml", MESH_SCENE), allow_outside=MESH_FILES),
    Case("mesh-file-over-max-mesh-bytes", [SCENE_MESH, "--set", "limits.max_mesh_bytes=1000"], 2,
         ('mesh file "meshes/capsule.msh":', "77416 bytes", "limits.max_mesh_bytes = 1000"),
         "meshcheck.read_text: limits.max_mesh_bytes"),
    Case("mesh-file-binary-gmsh", ["s.toml"], 2, ("a binary gmsh file", "ASCII"),
         "meshcheck._binary_format", _mesh(b"$MeshFormat\n4.1 1 8\n\x01\x00\x00\x00\n" +
                                           b"\x00" * 200, "wb"), allow_outside=MESH_FILES),
    Case("mesh-file-hdf5", ["s.toml"], 2, ("HDF5", "ASCII gmsh"), "meshcheck._binary_format",
         _mesh(b"\x89HDF\r\n\x1a\n" + b"\x00" * 200, "wb"), allow_outside=MESH_FILES),
    Case("mesh-file-ascii-stl", ["s.toml"], 2, ("an ASCII STL file", "not a gmsh mesh"),
         "meshcheck.other_text_format",
         _mesh("solid s\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n"
               "   vertex 0 1 0\n  endloop\n endfacet\nendsolid s\n"), allow_outside=MESH_FILES),
    Case("mesh-file-truncated", ["s.toml"], 2, ("$Nodes", "no $EndNodes", "cut short"),
         "gmsh.sections", _mesh(_msh(*TET).split("$EndNodes")[0]), allow_outside=MESH_FILES),
    Case("mesh-file-nan-coordinate", ["s.toml"], 2, ('mesh file "m.msh":', "node 3",
                                                     "(nan, 1, -1)", "finite"),
         "meshcheck.check_points", _mesh(_msh(*TET, ("\n3 -1.0 1.0", "\n3 nan 1.0"))),
         allow_outside=MESH_FILES),
    Case("mesh-file-two-coordinates", ["s.toml"], 2, ("line 7", "2 coordinates, not three"),
         "gmsh._nodes2", _mesh(_msh(*TET, ("\n2 1.0 -1.0 -1.0\n", "\n2 1.0 -1.0\n"))),
         allow_outside=MESH_FILES),
    Case("mesh-file-missing-node", ["s.toml"], 2, ("element 2 refers to node 99",
                                                   "$Nodes does not define"),
         "gmsh.cells_of", _mesh(_msh(*TET, ("2 2 2 1 1 1 4 2", "2 2 2 1 1 1 99 2"))),
         allow_outside=MESH_FILES),
    Case("mesh-file-non-integer-index", ["s.toml"], 2, ("line 14", "'4.5' is not an integer"),
         "gmsh._Section.ints", _mesh(_msh(*TET, ("2 2 2 1 1 1 4 2", "2 2 2 1 1 1 4.5 2"))),
         allow_outside=MESH_FILES),
    Case("mesh-file-quadrangles", ["s.toml"], 2, ("gmsh type 3 (4-node quadrangles)", "triangles only"),
         "gmsh.parse: OTHER_SURFACE_ELEMENTS",
         _mesh(_msh(*TET, ("$Elements\n4\n", "$Elements\n5\n5 3 2 1 1 1 2 3 4\n"))),
         allow_outside=MESH_FILES),
    Case("mesh-file-open-surface", ["s.toml"], 2, ("3 edges in one triangle only",
                                                   "not closed", "the edge from node 2 (1, -1, "
                                                   "-1) to node 3 (-1, 1, -1)"),
         "meshcheck._check_closed: boundary edges", _mesh(_msh(mf.TET_P, mf.TET_C[:3])),
         allow_outside=MESH_FILES),
    Case("mesh-file-two-spheres", ["s.toml"], 2, ("2 separate closed surfaces", "element 5",
                                                  "volume constraint"),
         "meshcheck._check_closed: components", _mesh(_msh(*mf.two_tets())),
         allow_outside=MESH_FILES),
    Case("mesh-file-non-manifold-edge", ["s.toml"], 2, ("1 edge in more than two triangles",
                                                        "node 1 (1, 0, 0) to node 3 (0, 1, 0)"),
         "meshcheck._check_closed: edge counts", _mesh(_msh(*mf.fin())), allow_outside=MESH_FILES),
    Case("mesh-file-non-manifold-vertex", ["s.toml"], 2, ("not a manifold at node 1 (1, 1, 1)",
                                                          "2 separate fans"),
         "meshcheck._check_closed: fans", _mesh(_msh(*mf.bowtie())), allow_outside=MESH_FILES),
    Case("mesh-file-flipped-triangle", ["s.toml"], 2, ("not consistently oriented",
                                                       "element 3 is flipped"),
         "meshcheck._check_closed: orientation", _mesh(_msh(mf.OCT_P, mf.flipped(mf.OCT_C, 2))),
         allow_outside=MESH_FILES),
    Case("mesh-file-duplicate-triangle", ["s.toml"], 2, ("element 3 and element 5 are the same "
                                                         "triangle",),
         "meshcheck._check_triangles: duplicates",
         _mesh(_msh(mf.TET_P, np.vstack([mf.TET_C, mf.TET_C[2][[1, 0, 2]]]))),
         allow_outside=MESH_FILES),
    Case("mesh-file-degenerate-triangle", ["s.toml"], 2, ("element 5 is degenerate",
                                                          "uses a node twice"),
         "meshcheck._check_triangles: zero area",
         _mesh(_msh(mf.TET_P, np.vstack([mf.TET_C, [[0, 0, 1]]]))), allow_outside=MESH_FILES),
    Case("mesh-file-huge-scale", ["s.toml"], 2, ("measures 2e+06", "between 0.002 and 2000"),
         "meshcheck.check_scale", _mesh(_msh(1e6 * mf.TET_P, mf.TET_C)),
         allow_outside=MESH_FILES),
    Case("mesh-file-degenerate-at-t0", ["s.toml"], 2, ("already degenerate at t = 0",
                                                       "0.405 degrees", "output.min_angle = 1"),
         "scene.checks._mesh_file: min angle", _mesh(_msh(*mf.sliver_octahedron())),
         allow_outside=MESH_FILES),
    Case("mesh-file-curved-and-refined", [SCENE_MESH, "--set", "surface.file=meshes/capsule_p2.msh",
                                          "--set", "surface.geometry_degree=2", "--set",
                                          "surface.refinement=1"], 2,
         ("surface.refinement = 1 with surface.geometry_degree = 2", "geometry_degree = 1"),
         "registry.mesh_file_keys (was an internal error at the build)"),
    Case("torus-absurd-radii", [SCENE_TORUS, "--set", "surface.radii=[1000, 0.001]"], 2,
         ("surface.radii = [1000, 0.001]", "R/r = 1e+06", "limits.max_unknowns"),
         "registry: SurfaceKind.sized_by (was blamed on surface.refinement)"),
    Case("displaced-sphere-degenerate-at-t0", [SCENE_MCF, "--set",
                                               'surface.displacement=["0", "0", "-0.995*z"]',
                                               "--set", "output.plots=false", "--set",
                                               "output.vtk=false"], 2,
         ("already degenerate at t = 0, before any step", "0.331 degrees",
          "surface.displacement"),
         "driver.checks.MeshQuality at_start", status="failed", stop="bad-input"),
]
BAD = BAD + MESH_BAD     # for tests/fault_report.py's guards (test_bad_input keeps its list)


@pytest.mark.parametrize("case", MESH_BAD, ids=[c.id for c in MESH_BAD])
def test_bad_mesh_file(case, tmp_path):
    t0 = time.perf_counter()
    r = run(tmp_path, case.args, before=case.before, timeout=120)
    check(r, case.code, case.words, case.status, case.stop, allow_outside=case.allow_outside)
    if case.status is None:
        # refused from the scene alone: nothing started, nothing written
        assert not (r.cwd / "out").exists() and time.perf_counter() - t0 < 30


@pytest.mark.parametrize("case", [c for c in MESH_BAD if c.id in (
    "mesh-file-fifo-does-not-hang", "mesh-file-two-spheres", "mesh-file-nan-coordinate",
    "mesh-file-curved-and-refined", "displaced-sphere-degenerate-at-t0")], ids=lambda c: c.id)
def test_bad_mesh_file_under_mpirun(case, tmp_path):
    """Every rank checks the file before MPI starts (or the state at t = 0, collectively):
    each stops by itself, rank 0 prints the one line, nothing hangs."""
    r = run(tmp_path, case.args, before=case.before, nproc=2, timeout=120)
    check(r, case.code, case.words, case.status, case.stop, mpi=True,
          allow_outside=case.allow_outside)


# --- issue 21: misc (steady stop, stagnation, compare, TS scheme, compiler on SIGTERM) ---
def test_steady_stop_ends_a_run_with_a_huge_t_end(tmp_path):
    r = run(tmp_path, [SCENE1, "--set", "surface.cells=[4,40]", "--set", "time.t_end=1e9",
                       "--set", "time.steady_tol=1e-6", "--set", "output.vtk=false",
                       "--set", "output.plots=false"])
    check(r, 0, status="completed")
    s, rows = r.summary(), r.rows()
    assert s["stop"]["kind"] == "steady" and "steady state at t=" in r.out
    assert s["steady"]["t"] == s["stop"]["t"] == s["final"]["t"] == float(rows[-1]["t"]) < 100
    assert s["steady"]["rate"] < 1e-6 and len(rows) < 1000
    assert s["snapshots"][-1]["t"] == s["final"]["t"]


def test_stagnating_steps_stop_with_the_cause(tmp_path):
    """BDF5 at rtol = atol = 1e-12 measuring the algebraic mu ("all"): steps of 1e-7 - 1e-5
    that would take ~4e6 steps to t_end; stopped after two blocks of 2000, saying to measure
    u and q only."""
    r = run(tmp_path, [str(ROOT / "run/scenes/flat_qtensor_1d.toml"), "--set",
                       "surface.cells=[4,40]", "--set", "time.scheme=bdf5", "--set",
                       "time.rtol=1e-12", "--set", "time.atol=1e-12", "--set",
                       "time.error_control=all", "--set", "output.vtk=false", "--set",
                       "output.plots=false"], timeout=600)
    check(r, 3, ("steps stagnate", "not growing", "time.error_control = \"differential\""),
          "stopped", "stagnated")
    s, rows = r.summary(), r.rows()
    assert len(rows) == 4000 and s["final"]["t"] == float(rows[-1]["t"]) == s["stop"]["t"]


def test_a_ts_type_override_is_said_and_recorded(tmp_path):
    r = run(tmp_path, [SCENE1, "-gf_ts_type", "bdf", "-gf_ts_bdf_order", "3"] + FAST)
    check(r, 0, status="completed")
    assert "override time.scheme = \"euler\"" in r.err and "bdf of order 3" in r.err
    s = r.summary()
    assert s["scheme"] == {"ts_type": "bdf", "order": 3, "adapt": "basic",
                           "scene_scheme": "euler", "as_scene": False}
    assert any("override time.scheme" in w for w in s["warnings"])
    r = run(tmp_path / "b", [SCENE1, "--set", "time.scheme=bdf4"] + FAST)
    check(r, 0, status="completed")
    assert r.summary()["scheme"]["order"] == 4 and r.summary()["scheme"]["as_scene"]


def test_compare_writes_to_its_own_default_folder_not_over_a_run(tmp_path):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    _finished_run(cwd / "r1")
    before = {p: p.stat().st_mtime_ns for p in (cwd / "r1").iterdir()}
    r = run(tmp_path, ["r1"], module="run.compare", out=None)
    check(r, 0, out="results/compare",
          allow_outside=("summary.json", "energy.csv", "checkpoint.npz"))
    assert {p.name for p in cwd.iterdir()} == {"r1", "results"}
    assert {p.name for p in (cwd / "results" / "compare").iterdir()} == {"energies.png",
                                                                          "compare.md"}
    assert {p: p.stat().st_mtime_ns for p in (cwd / "r1").iterdir()} == before


def _descendants(pid):
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid=,comm="], capture_output=True,
                         text=True).stdout.split("\n")
    rows = [line.split(None, 2) for line in out if line.strip()]
    found, front = [], [pid]
    while front:
        parent = front.pop()
        for r in rows:
            if int(r[1]) == parent:
                found.append((int(r[0]), r[2]))
                front.append(int(r[0]))
    return found


def _zombie_or_gone(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rfind(")") + 2:][:1] == "Z"


def test_sigterm_during_compilation_ends_the_compiler(tmp_path):
    """The C compiler the JIT runs is ended with the run, which then frees its stdout at
    once. The compiler here is a wrapper (CC, which distutils reads) that first sleeps for a
    minute, a stand-in for the curved surfaces' kernels (minutes of cc1): before, Python killed
    only its direct child and the grandchild went on holding the run's stdout and stderr."""
    cc = tmp_path / "slow-cc"
    cc.write_text('#!/bin/sh\nsleep 60\nexec cc "$@"\n')
    cc.chmod(0o755)
    p, cwd = start(tmp_path, [SCENE1] + FAST, extra_env={
        "GAUGEFLOW_JIT_CACHE": str(tmp_path / "jit"), "CC": str(cc)})
    t0, compilers = time.time(), []
    while not compilers and time.time() - t0 < 120 and p.poll() is None:
        compilers = [pid for pid, name in _descendants(p.pid) if name.startswith("sleep")]
        time.sleep(0.01)
    assert compilers, "no compilation was caught running"
    p.send_signal(signal.SIGTERM)
    t1 = time.time()
    r = finish(p, cwd, timeout=120)
    assert time.time() - t1 < 5, time.time() - t1     # (0.1 s; before: the minute's rest)
    check(r, 143, ("SIGTERM", "during set-up"), "stopped", "signal")
    assert all(_zombie_or_gone(pid) for pid in compilers)


# --- issue 21: checkpoint and restart (the BAD cases' preparations) ---

def _ckpt_run(cwd, extra=()):
    """A finished short run in cwd/out (with its checkpoint.npz, unless extra says not)."""
    p = subprocess.run([PY, "-m", "run", SCENE1] + FAST + list(extra) + ["--out", "out"],
                       cwd=cwd, env=env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr


def _damage(cwd, content):
    _ckpt_run(cwd)
    f = cwd / "out" / "checkpoint.npz"
    if content is None:      # cut in the middle
        content = f.read_bytes()[: f.stat().st_size // 2]
    f.write_bytes(content)


def _edit_header(cwd, **changes):
    import numpy as np
    _ckpt_run(cwd)
    f = cwd / "out" / "checkpoint.npz"
    with np.load(f) as z:
        arrays = {k: z[k] for k in z.files}
    h = json.loads(bytes(arrays["header"]).decode())
    h.update(changes)
    arrays["header"] = np.frombuffer(json.dumps(h).encode(), dtype=np.uint8)
    with open(f, "wb") as fh:
        np.savez(fh, **arrays)


def _mesh_changed(cwd):
    """A mesh-file scene run, then its mesh file moved by one node: the same scene text."""
    shutil.copy(ROOT / "run/scenes/meshes/capsule.msh", cwd / "m.msh")
    (cwd / "s.toml").write_text('[surface]\nkind = "mesh"\nfile = "m.msh"\n[field]\n'
                                'kind = "none"\n[energy]\nkappa = 1.0\n[flow]\n'
                                'motion = "normal"\n[time]\nt_end = 0.0005\ndt = 1e-4\n'
                                '[output]\ntimes = [0.0]\nvtk = false\nplots = false\n')
    p = subprocess.run([PY, "-m", "run", "s.toml", "--out", "out"], cwd=cwd, env=env(),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    lines = (cwd / "m.msh").read_text().splitlines()
    i = lines.index("$Nodes") + 4
    x = lines[i].split()
    lines[i] = " ".join([repr(float(x[0]) * 1.01)] + x[1:])
    (cwd / "m.msh").write_text("\n".join(lines) + "\n")


def _cut_energy_csv(cwd):
    _ckpt_run(cwd)
    f = cwd / "out" / "energy.csv"
    f.write_text("".join(f.read_text().splitlines(keepends=True)[:-1]))



# --- issue 21: checkpoint and restart (a full disk) ---
def test_full_disk_keeps_the_last_whole_checkpoint(tmp_path, small_disk):
    """The disk fills while the run writes periodic checkpoints (output.checkpoint_every = 5):
    the run stops with output-error, no temporary file is left, checkpoint.npz is a whole
    earlier checkpoint (a failed write never replaces it), and the run continues from it
    elsewhere."""
    import numpy as np
    disk = small_disk(150)
    out = disk / "o"
    r = run(tmp_path, [SCENE1] + LONG + ["--set", "output.vtk=false", "--set",
                                         "output.checkpoint_every=5"], out=str(out))
    assert r.code == 3 and "No space left on device" in r.error_lines[0], r.err
    readable(out)
    header = json.loads(bytes(np.load(out / "checkpoint.npz")["header"]).decode())
    rows = len((out / "energy.csv").read_text().splitlines()) - 1
    assert 0 < header["rows"] <= rows
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    t = header["t"]
    r2 = subprocess.run([PY, "-m", "run", "--restart", str(copy), "--set",
                         f"time.t_end={t + 0.005!r}"], cwd=tmp_path, env=env(),
                        capture_output=True, text=True, timeout=300)
    assert r2.returncode == 0, r2.stderr
    assert json.loads((copy / "summary.json").read_text())["status"] == "completed"
