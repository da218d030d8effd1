"""Entry-point plumbing shared by ``python3 -m run``, ``run.batch`` and ``run.bench``.

* The dependencies are Debian packages of the system Python (/usr/bin/python3). If the
  ``python3`` that started us cannot import dolfinx (e.g. a pyenv Python first on PATH), we
  re-execute the same command with /usr/bin/python3, so ``python3 -m run ...`` works either way.
* PETSc options on the command line (``-gf_ts_type bdf``, ``-log_view``) are separated from our
  own arguments and handed to ``petsc4py.init`` before dolfinx is imported.
"""
from __future__ import annotations

import importlib.util
import logging
import os
import sys
import types
from pathlib import Path

SYSTEM_PYTHON = "/usr/bin/python3"
ROOT = Path(__file__).resolve().parents[2]    # the checkout (run/process/bootstrap.py)


def ensure_system_python(module: str | None = None, script: str | None = None):
    """Re-execute ``-m module`` (or the script file) with the system Python when this one
    cannot import dolfinx. (Every entry point calls this first, before mpi4py is imported.)"""
    process_defaults()
    if importlib.util.find_spec("dolfinx") is not None:
        return
    target = ["-m", module] if script is None else [os.path.abspath(script)]
    if os.path.realpath(sys.executable) != os.path.realpath(SYSTEM_PYTHON) and \
            os.path.exists(SYSTEM_PYTHON):
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in
                                             env.get("PYTHONPATH", "").split(os.pathsep) if p])
        os.execve(SYSTEM_PYTHON, [SYSTEM_PYTHON] + target + sys.argv[1:], env)
    sys.stderr.write("gaugeflow: error: dolfinx is not installed for this Python; run "
                     "./run/tests or ./run/demo once (they install the Debian packages), then "
                     f"use {SYSTEM_PYTHON}\n")
    sys.exit(2)


def split_petsc_args(argv: list[str], value_options: set[str]):
    """(our arguments, PETSc arguments). PETSc options start with a single '-' and a letter;
    a following token that is not an option is their value. ``value_options`` are our own
    options that take a value (so their values are never mistaken for PETSc's)."""
    ours, petsc = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in value_options and i + 1 < len(argv):
            ours += [a, argv[i + 1]]
            i += 2
            continue
        if len(a) > 1 and a[0] == "-" and a[1].isalpha() and a not in ("-h",):
            petsc.append(a)
            if i + 1 < len(argv) and not _looks_like_option(argv[i + 1]):
                petsc.append(argv[i + 1])
                i += 1
        else:
            ours.append(a)
        i += 1
    return ours, petsc


def _looks_like_option(a: str) -> bool:
    if not a.startswith("-") or len(a) < 2:
        return False
    try:
        float(a)
        return False  # a negative number is a value
    except ValueError:
        return True


#: set by a launcher (mpirun/mpiexec, srun, PMIx/PMI): the process is not a singleton
LAUNCHER_ENV = ("OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE", "MPI_LOCALNRANKS")


#: the number of ranks on this node, as launchers set it (Open MPI, MPICH's hydra)
LOCAL_SIZE_ENV = ("OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS")


def process_defaults():
    """Environment defaults that must be set before MPI and PETSc (and so BLAS) are loaded,
    and the stand-in for pkg_resources, before UFL is imported."""
    singleton_mpi_defaults()
    blas_thread_defaults()
    lazy_pkg_resources()


class _Distribution:
    """What pkg_resources.get_distribution(name) gives, for its version from
    importlib.metadata; anything else from the real pkg_resources."""

    def __init__(self, name: str):
        from importlib import metadata
        self._name = name
        self.version = metadata.version(name)

    def __getattr__(self, attr):
        return getattr(_real_pkg_resources().get_distribution(self._name), attr)


class _PkgResourcesStandIn(types.ModuleType):
    """pkg_resources until something uses more of it than get_distribution(name).version."""

    def get_distribution(self, name):
        if sys.modules.get("pkg_resources") is not self:
            return _real_pkg_resources().get_distribution(name)
        return _Distribution(name)

    def __getattr__(self, attr):
        return getattr(_real_pkg_resources(), attr)


def _real_pkg_resources():
    if isinstance(sys.modules.get("pkg_resources"), _PkgResourcesStandIn):
        del sys.modules["pkg_resources"]
    import pkg_resources
    return pkg_resources


def lazy_pkg_resources():
    """UFL 2022.2 and FFCx 0.5 (Debian 12) import pkg_resources for their own version only
    (pkg_resources.get_distribution(name).version), and importing it scans every installed
    distribution: about 0.1 s of every run's start. Until something uses more of it (cffi's
    compiler through setuptools, on a form-cache miss), a stand-in answers from
    importlib.metadata; then the real module is loaded and answers everything."""
    if "pkg_resources" in sys.modules:
        return
    spec = importlib.util.find_spec("pkg_resources")
    if spec is None:
        return
    stand_in = _PkgResourcesStandIn("pkg_resources")
    stand_in.__spec__, stand_in.__file__ = spec, spec.origin
    sys.modules["pkg_resources"] = stand_in


def blas_thread_defaults():
    """MUMPS's dense frontal kernels run in the system BLAS; run/setup installs Debian's
    threaded OpenBLAS for it (docs/solvers.md: Debian's reference BLAS makes the 2D LU several
    times slower).
    Its threads share the cores with the MPI ranks: k ranks on a node get (cores / k) threads
    each, at least one, so that ``mpirun -n 2`` on 2 cores does not run 4 busy threads. Only a
    default: a user's OPENBLAS_NUM_THREADS (or OMP_NUM_THREADS) wins; a singleton keeps
    OpenBLAS's own default (all cores it may run on)."""
    if "OPENBLAS_NUM_THREADS" in os.environ or "OMP_NUM_THREADS" in os.environ:
        return
    local = next((os.environ[k] for k in LOCAL_SIZE_ENV if k in os.environ), None)
    if local is None:
        return
    try:
        k = max(1, int(local))
    except ValueError:
        return
    cores = min(len(os.sched_getaffinity(0)), os.cpu_count() or 1)
    os.environ["OPENBLAS_NUM_THREADS"] = str(max(1, cores // k))


def singleton_mpi_defaults():
    """A process started without mpirun is one rank on one node: Open MPI's UCX messaging
    layer (for InfiniBand networks) has nothing to do there, but probing it is half of
    MPI_Init (docs/schemes.md, start-up).
    Only a default: a user's OMPI_MCA_pml wins, and runs under a launcher are left alone."""
    if not any(k in os.environ for k in LAUNCHER_ENV):
        os.environ.setdefault("OMPI_MCA_pml", "ob1")
        os.environ.setdefault("OMPI_MCA_ess_singleton_isolated", "1")


#: PETSc options (global: PETSc reads them without a prefix when it creates a Vec) that
#: make Krylov solves reproducible; see reproducible_vec_args
REPRODUCIBLE_VEC = ("vec_mdot_use_gemv", "vec_maxpy_use_gemv")


def reproducible_vec_args(petsc_args: list[str]) -> list[str]:
    """``-vec_mdot_use_gemv 0 -vec_maxpy_use_gemv 0`` on PETSc 3.21 and later (Debian 13),
    unless the command line sets them. From 3.21 PETSc computes VecMDot (GMRES's
    orthogonalization) by default with one BLAS gemv over the Krylov vectors, and its
    rounding then depends on where malloc put them (whether they are adjacent, and so which
    path is taken or how the gemv sums them; measured here, not traced into PETSc). So a
    restarted run, whose allocations are not the uninterrupted run's, left it by 1 ulp in
    some runs: the LdG extension restarted after 9 steps did so in 5 of 5 runs with the
    zero-skipping Jacobian, and under ``GLIBC_TUNABLES=glibc.malloc.mmap_threshold=4096``
    without it (tests/test_restart.py).
    With the loops only, it is bitwise under every allocation tried. PETSc 3.18 (Debian 12)
    has only the loops."""
    import petsc4py
    if tuple(int(v) for v in petsc4py.__version__.split(".")[:2]) < (3, 21):
        return []
    given = {a.lstrip("-") for a in petsc_args if a.startswith("-")}
    return [a for name in REPRODUCIBLE_VEC if name not in given for a in ("-" + name, "0")]


def init_petsc(prog: str, petsc_args: list[str]):
    process_defaults()
    import petsc4py
    petsc_args = petsc_args + reproducible_vec_args(petsc_args)
    if not any(a.lstrip("-") == "options_left" for a in petsc_args):
        # gaugeflow reports unused options itself, in one line (run.process.petsc_options); PETSc
        # 3.22 would also print its own block at exit, after the error line
        petsc_args = petsc_args + ["-options_left", "0"]
    if "-no_signal_handler" not in petsc_args:
        # signals are gaugeflow's (run.process.signals: a clean stop); PETSc's handlers would abort
        # on SIGTERM/SIGPIPE/SIGUSR1 and, at PetscFinalize, reset SIGINT to its default, so
        # that a late Ctrl-C would kill a run that has already written everything
        petsc_args = petsc_args + ["-no_signal_handler"]
    petsc4py.init([prog] + petsc_args)
    import dolfinx  # noqa: F401  (after petsc4py.init, on purpose)
    # cffi/setuptools reset the root logger to INFO while compiling forms; silence INFO globally
    logging.disable(logging.INFO)
    for name in ("ffcx", "UFL", "ufl", "dolfinx"):
        logging.getLogger(name).setLevel(logging.WARNING)
