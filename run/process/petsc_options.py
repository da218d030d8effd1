"""PETSc options: our defaults under the solver's prefix, the user's command line, and what
PETSc says when an option is wrong or unused.

Precedence: the command line (``-gf_ts_type bdf``) wins over a scene's ``[petsc]`` table, which
wins over gaugeflow's defaults. Our defaults are set under the prefix only while the objects
read them and are removed afterwards, so runs in one process (a batch) do not leak settings
into each other; the user's own options stay in the database, and PETSc's ``options_left``
bookkeeping (``PetscOptionsLeftGet``) tells which of them no solver ever read.
"""
from __future__ import annotations

import ctypes

from petsc4py import PETSc

# (global options read when a Vec is created, perhaps after the leftover check; set at
# start-up by bootstrap.reproducible_vec_args)
from run.process.bootstrap import REPRODUCIBLE_VEC

PREFIX = "gf_"

#: gaugeflow's own long options; a single-dash spelling of one of them is a typo
OUR_LONG_OPTIONS = ("out", "set", "overwrite", "quick", "docs", "work", "help")
#: global PETSc options that PETSc reads only when it finishes (so unused at start-up)
READ_AT_EXIT = ("options_left", "no_signal_handler", "log_view", "log_summary", "malloc_dump", "malloc_view",
                "memory_view", "objects_dump", "log_trace", "log_all")

DEFAULT_PETSC = {
    "snes_type": "newtonls",
    # backtracking: a Newton step that folds the surface (NaN residual, see the stepper) or
    # does not decrease |F| is shortened instead of failing the whole time step
    "snes_linesearch_type": "bt",
    "snes_rtol": 1e-9,
    "snes_atol": 1e-10,
    "snes_stol": 1e-10,  # stagnation at round-off (e.g. strongly compressed cells) is convergence
    "snes_max_it": 25,
    # Linear solver (docs/performance.md): GMRES preconditioned by an LU factorization
    # (MUMPS) of a Jacobian that is refreshed only every few Newton iterations
    # (solver.reuse_preconditioner), after a failed solve, or when the step changes a lot:
    # the factorization dominates the cost in 2D, and unlike ILU-preconditioned GMRES this
    # stays robust at the large steps of an adaptive run. solver.reuse_preconditioner = 1
    # gives plain LU (KSP preonly).
    "ksp_type": "gmres",
    "ksp_rtol": 1e-8,
    "ksp_max_it": 200,
    "pc_type": "lu",
    "ts_max_snes_failures": -1,
    "ts_max_reject": 12,
    "ts_error_if_step_fails": False,
}

_COMMAND_LINE_OPTIONS: dict | None = None


def command_line_options() -> dict:
    """The PETSc options the user gave (taken before we set any of ours)."""
    global _COMMAND_LINE_OPTIONS
    if _COMMAND_LINE_OPTIONS is None:
        _COMMAND_LINE_OPTIONS = dict(PETSc.Options().getAll())
    return _COMMAND_LINE_OPTIONS


def set_defaults(prefix: str, values: dict, override: dict | None = None) -> list[str]:
    """Our settings under the prefix; ``override`` (a scene's [petsc] table) wins over them,
    and the command line wins over both. Returns the names set (to be cleared afterwards)."""
    user = command_line_options()
    opts = PETSc.Options()
    merged = dict(values)
    merged.update(override or {})
    names = []
    for k, v in merged.items():
        name = prefix + k
        if name in user:
            continue
        opts[name] = v if not isinstance(v, bool) else str(v).lower()
        names.append(name)
    return names


def clear(names):
    """Remove settings once the objects have read them (no leaks into later problems)."""
    opts = PETSc.Options()
    for n in names:
        opts.delValue(n)


def lu_solver_type() -> str | None:
    return "mumps" if PETSc.Sys.hasExternalPackage("mumps") else None


# -- what PETSc says ----------------------------------------------------------------------------
def _libpetsc():
    """The PETSc shared library already loaded by petsc4py (for the two C calls petsc4py does
    not wrap: PetscOptionsLeftGet/Restore)."""
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                path = line.split()[-1]
                if "libpetsc" in path and ".so" in path:
                    return ctypes.CDLL(path)
    except OSError:
        pass
    return None


def options_left() -> dict[str, str] | None:
    """{name: value} of the options in the database that nothing has read so far, or None
    where this cannot be asked (no /proc or no libpetsc found)."""
    lib = _libpetsc()
    if lib is None or not hasattr(lib, "PetscOptionsLeftGet"):
        return None
    Int = ctypes.c_int64 if PETSc.IntType().itemsize == 8 else ctypes.c_int32
    n = Int()
    names = ctypes.POINTER(ctypes.c_char_p)()
    values = ctypes.POINTER(ctypes.c_char_p)()
    if lib.PetscOptionsLeftGet(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values)):
        return None
    try:
        return {names[i].decode(): (values[i].decode() if values[i] else "")
                for i in range(n.value)}
    finally:
        lib.PetscOptionsLeftRestore(None, ctypes.byref(n), ctypes.byref(names),
                                    ctypes.byref(values))


def unprefixed_leftovers(prefix: str = PREFIX) -> list[str]:
    """Command-line options that PETSc did not take at start-up and that are not under our
    prefix: nothing in gaugeflow will ever read them (``-ts_type bdf`` for ``-gf_ts_type``,
    ``-out DIR`` for ``--out DIR``). Each entry is a one-line explanation."""
    left = options_left()
    if left is None:
        return []
    out = []
    for name, value in left.items():
        if name.startswith(prefix) or name in READ_AT_EXIT or name in REPRODUCIBLE_VEC:
            continue
        shown = f"-{name}" + (f" {value}" if value else "")
        if name in OUR_LONG_OPTIONS:
            out.append(f"{shown}: gaugeflow's options take two dashes (--{name})")
        else:
            out.append(f"{shown}: no PETSc object reads this option; the solver's options "
                       f"take the prefix {prefix} (-{prefix}{name})")
    return out


def unused_prefixed(prefix: str = PREFIX) -> list[str]:
    """Options under our prefix that no solver object has read (typos such as
    ``-gf_snes_rtoll``, or options of a type that is not in use)."""
    left = options_left()
    if left is None:
        return []
    return [f"-{k}" + (f" {v}" if v else "") for k, v in left.items() if k.startswith(prefix)]


def error_message(err: PETSc.Error) -> str:
    """PETSc's own specific message of an error (the last line of its traceback text), e.g.
    'Unable to find requested KSP type nonsense'."""
    lines = [line.split("]", 1)[-1].strip() for line in str(err).splitlines()]
    lines = [line for line in lines if line and not line.startswith("error code")
             and "() at " not in line]
    return "; ".join(lines[-2:]) if lines else f"PETSc error code {err.ierr}"


def blame(err: PETSc.Error, given: dict) -> str:
    """Name the option(s) among ``given`` ({name: value}) that a PETSc error is about: an
    option whose value appears in PETSc's message, else all of them."""
    msg = error_message(err)
    words = set(msg.replace(",", " ").replace(":", " ").split())

    def shown(k, v):
        return f"-{k} {v}" if v not in (None, "") else f"-{k} (no value)"
    hit = [shown(k, v) for k, v in given.items() if v not in (None, "") and str(v) in words]
    if not hit:
        hit = [shown(k, v) for k, v in given.items()]
    return ", ".join(hit)
