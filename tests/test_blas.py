"""The BLAS under MUMPS: run/setup installs Debian's threaded OpenBLAS (the reference BLAS makes
the LU of the 2D scene 5x slower), and under mpirun each rank gets cores / ranks BLAS threads
(run.process.bootstrap.blas_thread_defaults), so that 2 ranks on 2 cores never run 4 busy threads.
The last test is in the mpi subset: on 2 ranks it checks the threads OpenBLAS really uses."""
from __future__ import annotations

import ctypes
import os

import pytest
from mpi4py import MPI

from run.process import bootstrap as _bootstrap
from run.bench.common import loaded_blas

THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS") + _bootstrap.LOCAL_SIZE_ENV


@pytest.mark.parametrize("env, cores, expected", [
    ({}, 2, None),                                                  # singleton: OpenBLAS decides
    ({"OMPI_COMM_WORLD_LOCAL_SIZE": "1"}, 2, "2"),
    ({"OMPI_COMM_WORLD_LOCAL_SIZE": "2"}, 2, "1"),
    ({"MPI_LOCALNRANKS": "2"}, 8, "4"),                             # MPICH's hydra
    ({"OMPI_COMM_WORLD_LOCAL_SIZE": "4"}, 2, "1"),                  # oversubscribed: at least 1
    ({"OMPI_COMM_WORLD_LOCAL_SIZE": "2", "OPENBLAS_NUM_THREADS": "3"}, 2, "3"),  # user wins
    ({"OMPI_COMM_WORLD_LOCAL_SIZE": "2", "OMP_NUM_THREADS": "2"}, 2, None),
    ({"OMPI_COMM_WORLD_LOCAL_SIZE": "x"}, 2, None),                 # unreadable: left alone
])
def test_blas_threads_are_shared_among_the_ranks_of_a_node(monkeypatch, env, cores, expected):
    for k in THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)))
    monkeypatch.setattr(os, "cpu_count", lambda: cores)
    _bootstrap.blas_thread_defaults()
    assert os.environ.get("OPENBLAS_NUM_THREADS") == expected


@pytest.mark.mpi
def test_openblas_runs_at_most_one_thread_per_core():
    path = loaded_blas()
    assert path, "no BLAS library is mapped: PETSc is expected to load one"
    if "/blas/" in path and "openblas" not in path:
        pytest.fail(f"the reference BLAS ({path}) is loaded: ./run/setup installs OpenBLAS")
    if "openblas" not in path:
        pytest.skip(f"an optimized BLAS other than OpenBLAS is chosen here ({path})")
    threads = ctypes.CDLL(path).openblas_get_num_threads()
    local = MPI.COMM_WORLD.Split_type(MPI.COMM_TYPE_SHARED).size
    cores = os.cpu_count()   # of the node (mpirun may also bind each rank to one of them)
    assert threads >= 1
    assert threads * local <= max(cores, local), \
        f"{local} ranks x {threads} OpenBLAS threads on {cores} cores"
