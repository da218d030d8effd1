"""What a process does before its first step (run.process.bootstrap): the Open MPI defaults
of a process started without mpirun, and the stand-in for pkg_resources that UFL 2022.2 and
FFCx 0.5 import for their version only. (How long start-up takes is a benchmark,
docs/schemes.md, not a test.)"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import pytest

from run.process import bootstrap

from conftest import ROOT

MCA = ("OMPI_MCA_pml", "OMPI_MCA_ess_singleton_isolated")


@pytest.mark.parametrize("env, expected", [
    ({}, {"OMPI_MCA_pml": "ob1", "OMPI_MCA_ess_singleton_isolated": "1"}),   # singleton
    ({"OMPI_MCA_ess_singleton_isolated": "0"},                                # the user's wins
     {"OMPI_MCA_pml": "ob1", "OMPI_MCA_ess_singleton_isolated": "0"}),
    ({"OMPI_COMM_WORLD_SIZE": "2"}, {}),                                      # under mpirun
    ({"PMI_RANK": "0"}, {}),                                                  # MPICH, srun
])
def test_singleton_mpi_defaults(monkeypatch, env, expected):
    for k in MCA + bootstrap.LAUNCHER_ENV:
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    bootstrap.singleton_mpi_defaults()
    assert {k: os.environ[k] for k in MCA if k in os.environ} == expected


STAND_IN = r"""
import importlib.metadata, sys
sys.path.insert(0, sys.argv[1])
from run.process.bootstrap import process_defaults
process_defaults()
import ufl, ffcx
loaded = [m for m in sys.modules if m.startswith("pkg_resources.")]
stand_in = type(sys.modules["pkg_resources"]).__name__
assert ufl.__version__ == importlib.metadata.version("fenics-ufl"), ufl.__version__
assert ffcx.__version__ == importlib.metadata.version("fenics-ffcx"), ffcx.__version__
import pkg_resources
d = pkg_resources.get_distribution("fenics-ufl")
print(stand_in, len(loaded), d.version == ufl.__version__, bool(d.location),
      type(sys.modules["pkg_resources"]).__name__, pkg_resources.working_set is not None)
"""


def test_pkg_resources_is_loaded_only_when_used():
    """UFL and FFCx get their versions without pkg_resources (Debian 12's import it for that
    alone); the first other use loads the real module, which then answers (in a fresh
    interpreter: the suite's own has UFL imported already)."""
    if importlib.util.find_spec("pkg_resources") is None:
        pytest.skip("pkg_resources is not installed")
    out = subprocess.run([sys.executable, "-c", STAND_IN, str(ROOT)], capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["_PkgResourcesStandIn", "0", "True", "True", "module", "True"], out


def test_the_exit_without_teardown_finalizes_petsc(tmp_path):
    """The entry points leave without the interpreter's teardown (run.process.cli.exit_after)
    but still through PetscFinalize: -log_view's report reaches a pipe, and the exit code is
    the run's."""
    cmd = [sys.executable, "-m", "run", "run/scenes/flat_twist_1d.toml", "--out",
           str(tmp_path / "out"), "--set", "time.t_end=1e-3", "--set", "output.vtk=false",
           "--set", "output.plots=false"]
    r = subprocess.run(cmd + ["-log_view"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "gaugeflow: done" in r.stdout and "Event Stage" in r.stdout, r.stdout[-2000:]
    r = subprocess.run(cmd + ["--set", "time.dt=-1"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "time.dt" in r.stderr, (r.returncode, r.stderr)
