"""Checkpoint and restart (docs/checkpoint.md): a run interrupted -- by SIGTERM through the
command line, by a kill after one of its periodic checkpoints (output.checkpoint_every), by
its wall-clock limit (time.limit) or by limits.max_steps -- and continued with
``--restart OUT`` writes the same energy.csv, snapshots and defects.csv as the run that was
never interrupted: bitwise serially and on the same number of ranks, to round-off from 2
ranks to 1. Every time scheme, with adaptive steps; a flat scene, a moving sphere with a
field (the FO-Helfrich sphere, refinement 1, with the reused preconditioner and the area
constraint) and the LdG extension script. A finished run continues to a later t_end; a
checkpoint of another scene is refused."""
from __future__ import annotations

import filecmp
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from conftest import ROOT

PY = "/usr/bin/python3" if Path("/usr/bin/python3").exists() else sys.executable
QUIET = ["--set", "output.plots=false", "--set", "output.progress=1e9"]
SCENES = {
    "flat": (["-m", "run"], ["run/scenes/flat_twist_1d.toml", "--set", "surface.cells=[4,40]",
                             "--set", "time.t_end=0.3", "--set", "output.times=[0.0,0.1,0.3]",
                             "--set", "time.scheme=bdf2"]),
    "sphere": (["-m", "run"], ["run/scenes/sphere_fo_helfrich.toml", "--set",
                               "surface.refinement=1", "--set", "time.t_end=0.3", "--set",
                               "output.times=[0.0,0.1,0.3]"]),
    "ldg": (["run/extensions/ldg_helfrich.py"],
            ["run/scenes/sphere_ldg_helfrich.toml", "--set", "surface.refinement=1", "--set",
             "time.t_end=2.0", "--set", "output.times=[0.0,1.0,2.0]"]),
}
COMPARED = ("energy.csv", "surface.pvd", "defects.csv")


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT), OMPI_ALLOW_RUN_AS_ROOT="1",
                OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")


def cli(entry, args, ranks=1, env=None, **kw):
    cmd = [PY] + entry + args
    if ranks > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            pytest.skip("no mpirun")
        cmd = [mpirun, "-n", str(ranks)] + cmd
    return subprocess.run(cmd, cwd=ROOT, env=dict(_env(), **(env or {})), capture_output=True,
                          text=True, timeout=600, **kw)


def rows(path: Path) -> int:
    return len(path.read_text().splitlines()) - 1


def same_outputs(a: Path, b: Path, snapshots: bool = True):
    """Bitwise: energy.csv, surface.pvd, defects.csv and (``snapshots``) every .vtu."""
    names = [n for n in COMPARED if (a / n).exists()]
    names += sorted(p.name for p in a.glob("*.vtu")) if snapshots else []
    assert names
    for n in names:
        assert (b / n).exists(), n
        assert filecmp.cmp(a / n, b / n, shallow=False), f"{n} differs"
    assert sorted(p.name for p in a.glob("*.vtu")) == sorted(p.name for p in b.glob("*.vtu"))


def close_energies(a: Path, b: Path, tol: float):
    ea = np.genfromtxt(a / "energy.csv", delimiter=",", names=True)
    eb = np.genfromtxt(b / "energy.csv", delimiter=",", names=True)
    assert len(ea) == len(eb)
    for k in ("t", "dt", "energy", "dissipation"):
        assert np.max(np.abs(ea[k] - eb[k])) <= tol * max(1.0, np.max(np.abs(ea[k]))), k


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run of each scene (computed once, on first use)."""
    done = {}

    def get(name):
        if name not in done:
            entry, args = SCENES[name]
            out = tmp_path_factory.mktemp(f"ref-{name}") / "o"
            r = cli(entry, args + QUIET + ["--out", str(out)])
            assert r.returncode == 0, r.stderr
            done[name] = out
        return done[name]
    return get


def _restart(entry, out: Path, *extra, ranks=1, env=None):
    r = cli(entry, ["--restart", str(out)] + list(extra), ranks=ranks, env=env)
    assert r.returncode == 0, r.stderr
    return r


@pytest.mark.parametrize("name", list(SCENES))
def test_sigterm_then_restart_is_bitwise(name, reference, tmp_path):
    entry, args = SCENES[name]
    ref = reference(name)
    out = tmp_path / "o"
    p = subprocess.Popen([PY] + entry + args + QUIET + ["--out", str(out)], cwd=ROOT,
                         env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    want = rows(ref / "energy.csv") // 3
    while p.poll() is None:
        f = out / "energy.csv"
        if f.exists() and rows(f) >= want:
            p.send_signal(signal.SIGTERM)
            break
        time.sleep(0.002)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "continue with --restart" in err
    header = json.loads(bytes(np.load(out / "checkpoint.npz")["header"]).decode())
    assert 0 < header["rows"] < rows(ref / "energy.csv")
    _restart(entry, out)
    same_outputs(ref, out)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["restarts"][0]["t"] == header["t"]


@pytest.mark.parametrize("layout", ["", "glibc.malloc.mmap_threshold=4096",
                                    "glibc.malloc.top_pad=0"])
def test_restart_is_bitwise_wherever_malloc_puts_the_vectors(layout, reference, tmp_path):
    """A restarted process allocates its vectors elsewhere than the uninterrupted run, and
    the numbers must not depend on that: the LdG extension stopped after 9 steps and
    restarted under another glibc malloc layout (GLIBC_TUNABLES) writes the uninterrupted
    run's files. On PETSc 3.22 (Debian 13) GMRES's VecMDot is by default one BLAS gemv over
    the Krylov vectors, whose rounding depends on where they lie in memory; without run.process.bootstrap.reproducible_vec_args this restart left the reference by
    1 ulp at its first step (with the default layout, and without the zero-skipping
    Jacobian under mmap_threshold=4096)."""
    entry, args = SCENES["ldg"]
    ref = reference("ldg")
    out = tmp_path / "o"
    r = cli(entry, args + QUIET + ["--out", str(out), "--set", "limits.max_steps=9"])
    assert r.returncode == 3, r.stderr
    assert rows(out / "energy.csv") == 10
    _restart(entry, out, "--set", "limits.max_steps=100000",
             env={"GLIBC_TUNABLES": layout} if layout else None)
    same_outputs(ref, out)


@pytest.mark.parametrize("version, given, expected", [
    ("3.18.5", [], []),                                 # (Debian 12: only PETSc's loops)
    ("3.22.4", [], ["-vec_mdot_use_gemv", "0", "-vec_maxpy_use_gemv", "0"]),
    ("3.22.4", ["-vec_mdot_use_gemv", "1"], ["-vec_maxpy_use_gemv", "0"]),   # the user's wins
])
def test_the_krylov_loops_are_chosen_at_start_up(monkeypatch, tmp_path, version, given,
                                                 expected):
    """reproducible_vec_args: PETSc 3.21 and later start without the GEMV path of VecMDot and
    VecMAXPY, unless the command line sets it; this process (tests/conftest.py) and every
    entry point start so, and a command line that sets it is accepted."""
    import petsc4py
    from petsc4py import PETSc
    from run.process.bootstrap import reproducible_vec_args
    if tuple(int(v) for v in petsc4py.__version__.split(".")[:2]) >= (3, 21):
        assert PETSc.Options().getBool("vec_mdot_use_gemv") is False
    monkeypatch.setattr(petsc4py, "__version__", version)
    assert reproducible_vec_args(given) == expected
    if given:
        entry, args = SCENES["flat"]
        r = cli(entry, args + QUIET + ["--set", "time.t_end=0.01", "--out",
                                       str(tmp_path / "o")] + given)
        assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("name", list(SCENES))
def test_kill_after_a_periodic_checkpoint_then_restart_is_bitwise(name, reference, tmp_path):
    """SIGKILL (nothing written at the stop) after the first checkpoint of
    output.checkpoint_every = 4: energy.csv has rows past it, which the restart cuts off."""
    entry, args = SCENES[name]
    ref = reference(name)
    out = tmp_path / "o"
    p = subprocess.Popen([PY] + entry + args + QUIET + ["--out", str(out), "--set",
                         "output.checkpoint_every=4"], cwd=ROOT, env=_env(),
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while p.poll() is None and not (out / "checkpoint.npz").exists():
        time.sleep(0.002)
    p.kill()
    p.wait(timeout=60)
    header = json.loads(bytes(np.load(out / "checkpoint.npz")["header"]).decode())
    assert header["rows"] < rows(ref / "energy.csv")
    assert rows(out / "energy.csv") >= header["rows"]
    _restart(entry, out)
    same_outputs(ref, out)


@pytest.mark.mpi
def test_every_scheme_restarts_bitwise_with_adaptive_steps(tmp_path, comm):
    """In-process (and under mpirun -n 2, on 2 ranks): stopped by limits.max_steps after 9
    steps, continued with a larger limit; TSBDF's history (orders 2-5 ramp up over these
    steps), TSBEULER's error estimate and the linearly implicit schemes."""
    from run.__main__ import main
    tmp = Path(comm.bcast(str(tmp_path), root=0))
    base = ["run/scenes/flat_twist_1d.toml", "--set", "surface.cells=[4,30]", "--set",
            "time.t_end=0.12", "--set", "output.times=[0.0,0.05,0.12]"] + QUIET
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        from run.solvers.schemes import SCHEMES
        # (on 2 ranks, to keep the suite's time: one scheme of each kind)
        for scheme in SCHEMES if comm.size == 1 else ("euler", "bdf3", "linear-bdf2"):
            a, b = tmp / f"{scheme}-a", tmp / f"{scheme}-b"
            args = base + ["--set", f"time.scheme={scheme}"]
            assert main(args + ["--out", str(a)]) == 0
            assert main(args + ["--out", str(b), "--set", "limits.max_steps=9"]) == 3
            assert main(["--restart", str(b), "--set", "limits.max_steps=100000"]) == 0
            failure = None
            if comm.rank == 0:      # (rank 0 looks, every rank fails alike: no rank waits)
                try:
                    assert rows(a / "energy.csv") > 12, scheme
                    if comm.size == 1:
                        same_outputs(a, b)
                    else:
                        # one process on 2 ranks partitions each new mesh anew (another sum
                        # order, another node order in the .vtu): round-off; the CLI test
                        # below, in fresh processes, is bitwise
                        close_energies(a, b, 1e-9)
                except AssertionError as e:
                    failure = f"{scheme}: {e}"
            failure = comm.bcast(failure, root=0)
            assert failure is None, failure
    finally:
        os.chdir(cwd)


def test_time_limit_stops_and_the_restart_is_bitwise(reference, tmp_path):
    entry, args = SCENES["sphere"]
    ref = reference("sphere")
    out = tmp_path / "o"
    r = cli(entry, args + QUIET + ["--out", str(out), "--set", "time.limit=0.01"])
    assert r.returncode == 3 and "time.limit" in r.stderr, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["stop"]["kind"] == "time-limit" and s["checkpoints"]["written"] == 1
    _restart(entry, out, "--set", "time.limit=0")
    same_outputs(ref, out)


def test_two_ranks_then_two_or_one(tmp_path):
    """The flat scene on 2 ranks, stopped by limits.max_steps: continued on 2 ranks it is
    bitwise the uninterrupted 2-rank run; on 1 rank it agrees to round-off."""
    if shutil.which("mpirun") is None or MPI.COMM_WORLD.size > 1:
        pytest.skip("needs mpirun, run serially")
    entry, args = SCENES["flat"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli(entry, args + QUIET + ["--out", str(a)], ranks=2).returncode == 0
    r = cli(entry, args + QUIET + ["--out", str(b), "--set", "limits.max_steps=12"], ranks=2)
    assert r.returncode == 3, r.stderr
    c = tmp_path / "c"
    shutil.copytree(b, c)
    _restart(entry, b, "--set", "limits.max_steps=100000", ranks=2)
    same_outputs(a, b)
    _restart(entry, c, "--set", "limits.max_steps=100000")
    close_energies(a, c, 1e-10)


def test_finished_run_continues_to_a_later_t_end(tmp_path):
    entry, args = SCENES["flat"]
    out = tmp_path / "o"
    assert cli(entry, args + QUIET + ["--out", str(out)]).returncode == 0
    before = (out / "energy.csv").read_text()
    r = _restart(entry, out, "--set", "time.t_end=0.6", "--set", "output.times=[0.0,0.1,0.3,0.6]")
    text = (out / "energy.csv").read_text()
    assert text.startswith(before) and len(text) > len(before)
    t = np.genfromtxt(out / "energy.csv", delimiter=",", names=True)["t"]
    assert np.all(np.diff(t) > 0) and abs(t[-1] - 0.6) < 1e-12
    assert sorted(p.name for p in out.glob("*.vtu"))[-1] == "surface_0003.vtu"
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["scene"]["time"]["t_end"] == 0.6
    assert "done" in r.stdout


def test_a_checkpoint_of_another_scene_is_refused(tmp_path):
    entry, args = SCENES["flat"]
    out = tmp_path / "o"
    assert cli(entry, args + QUIET + ["--out", str(out)]).returncode == 0
    r = cli(entry, ["--restart", str(out), "--set", "flow.gauge=upper"])
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.startswith("gaugeflow:")]
    assert len(lines) == 1 and "flow.gauge" in lines[0] and "Traceback" not in r.stderr
    r = cli(entry, ["run/scenes/flat_twist_2d.toml", "--restart", str(out)])
    assert r.returncode == 2 and "surface." in r.stderr


def test_batch_restart_continues_only_what_did_not_complete(tmp_path):
    """SIGTERM during the second of three members; --restart keeps the first, continues the
    second from its checkpoint (bitwise the uninterrupted batch's) and runs the third."""
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'scene = "{ROOT}/run/scenes/flat_twist_1d.toml"\n'
                     '[set]\n"surface.cells" = [4, 40]\n"time.t_end" = 0.6\n'
                     '"output.times" = [0.0, 0.3, 0.6]\n"output.plots" = false\n'
                     '"output.progress" = 1e9\n'
                     '[vary]\n"time.scheme" = ["euler", "bdf2", "bdf3"]\n')
    ref, out = tmp_path / "ref", tmp_path / "out"
    r = cli(["-m", "run.batch"], [str(sweep), "--out", str(ref)])
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in ref.iterdir() if p.is_dir())
    assert len(names) == 3
    p = subprocess.Popen([PY, "-m", "run.batch", str(sweep), "--out", str(out)], cwd=ROOT,
                         env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    second = out / names[1] / "energy.csv"
    while p.poll() is None:
        if second.exists() and rows(second) >= 10:
            p.send_signal(signal.SIGTERM)
            break
        time.sleep(0.002)
    p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM
    first = (out / names[0] / "summary.json").stat().st_mtime_ns
    r = cli(["-m", "run.batch"], [str(sweep), "--out", str(out), "--restart"])
    assert r.returncode == 0, r.stderr
    assert "completed before" in r.stdout and "continued from its checkpoint" in r.stdout
    assert (out / names[0] / "summary.json").stat().st_mtime_ns == first
    for n in names:
        same_outputs(ref / n, out / n)


def test_steady_stop_after_a_restart_is_where_the_uninterrupted_run_stops(tmp_path):
    """time.steady_tol's window (the quiet steps since t/2) is part of the checkpoint: a run
    stopped by limits.max_steps inside that window and continued stops as steady at the same
    step, with the same energy.csv (a fresh window would need STEPS more quiet steps)."""
    args = ["run/scenes/flat_twist_1d.toml", "--set", "surface.cells=[4,40]", "--set",
            "time.t_end=1e9", "--set", "time.steady_tol=1e-6", "--set", "output.vtk=false",
            "--set", "output.times=[0.0]"] + QUIET
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli(["-m", "run"], args + ["--out", str(a)]).returncode == 0
    sa = json.loads((a / "summary.json").read_text())
    assert sa["stop"]["kind"] == "steady", sa["stop"]
    n = rows(a / "energy.csv") - 1
    r = cli(["-m", "run"], args + ["--out", str(b), "--set", f"limits.max_steps={n - 3}"])
    assert r.returncode == 3, r.stderr
    _restart(["-m", "run"], b, "--set", "limits.max_steps=100000")
    sb = json.loads((b / "summary.json").read_text())
    assert sb["stop"]["kind"] == "steady" and sb["steady"] == sa["steady"], (sa, sb)
    assert filecmp.cmp(a / "energy.csv", b / "energy.csv", shallow=False)
