"""Shared fixtures. Tests run with the system Python (./run/tests); a subset marked ``mpi``
is run again under ``mpirun -n 2``, so everything here is collective-safe."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from run.process.bootstrap import process_defaults, reproducible_vec_args  # noqa: E402

process_defaults()  # BLAS threads per rank under mpirun, before PETSc loads BLAS

import petsc4py  # noqa: E402

# (as the entry points do; -options_left 0: these are unused where no Vec is made)
petsc4py.init(sys.argv[:1] + reproducible_vec_args([]) + ["-options_left", "0"])

import logging  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mpi4py import MPI  # noqa: E402

import dolfinx  # noqa: E402,F401

logging.disable(logging.INFO)

from run import scene as scene_mod  # noqa: E402

TWIST = ["(1 - sin(pi*y)**2/4)*cos(pi/4*sin(pi*y)**2)",
         "(1 - sin(pi*y)**2/4)*sin(pi/4*sin(pi*y)**2)"]


def make_scene(**sections) -> dict:
    """A validated scene: the flat twist in 1D, coarse and short, updated by ``sections``
    (e.g. make_scene(flow={"gauge": "upper"}, time={"t_end": 0.01}))."""
    data = {
        "surface": {"size": [1.0, 1.0], "cells": [4, 40], "symmetry": "y1"},
        "field": {"initial": list(TWIST)},
        "energy": {"K": 0.1, "omega": 0.5},
        "flow": {"gauge": "material"},
        "time": {"t_end": 0.01, "dt": 1e-3, "adaptive": False},
        "discretization": {"degree": 1},
        "output": {"times": [], "vtk": False, "plots": False, "progress": 1e9},
    }
    for sec, table in sections.items():
        data.setdefault(sec, {}).update(table)
    return scene_mod.validate(data)


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def shared_tmp(tmp_path):
    """A temporary folder that is the same on every MPI rank (rank 0's)."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))


def rates(values):
    """Observed orders log2(e_k / e_{k+1}) of a sequence halving the parameter."""
    v = np.asarray(values, dtype=float)
    return np.log2(v[:-1] / v[1:])


def ldg_extension():
    """The LdG-Helfrich extension script (run/extensions/ldg_helfrich.py) as a module, loaded
    once per process under one name: importing it registers its energy term, which a second
    load would register again."""
    import importlib.util
    name = "gaugeflow_ext_ldg_helfrich"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, ROOT / "run/extensions/ldg_helfrich.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]
