"""A small C shim that reads and writes the state PETSc TS keeps between steps and has no
public API for: the step counters and flags of the TS itself, TSBDF's history (order k,
number of stored states n, their times and vectors) and TSBEULER's (TSTHETA's) previous
solutions used by its local error estimate.

Why C: TS_BDF and TS_Theta are private structs of PETSc's bdf.c and theta.c (not in any
header), and the counters of struct _p_TS (tsimpl.h) have no setters; restarting with
TSRestartStep would discard the history and change the steps that follow (docs/checkpoint.md).
The layouts below are the prefixes of those structs up to the last field used; the two
struct definitions are textually the same in every PETSc release from 3.18.0 to 3.22.5
(Debian 12 has 3.18.5, Debian 13 3.22.5; the step semantics the rewind relies on were read
in those two), and ``LAYOUTS`` names the versions they were checked for (another version is
refused: the run then has no checkpoints, with a warning that says so). The _p_TS fields
come from the installed private header, so their offsets are the compiler's.

The shim is compiled once per PETSc version with cffi (like FFCx's forms) into the JIT cache
folder (run.process.jitcache, under its lock) and loaded from there afterwards.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path

from run.process.errors import InputError

#: PETSc (major, minor) whose TS_BDF and TS_Theta prefixes are the ones below
LAYOUTS = {(3, 18), (3, 19), (3, 20), (3, 21), (3, 22)}

CDEF = """
int gf_ts_get(intptr_t ts, double *r, long long *i);
int gf_ts_set(intptr_t ts, const double *r, const long long *i);
int gf_bdf_get(intptr_t ts, long long *kn, double *time);
int gf_bdf_set(intptr_t ts, const long long *kn, const double *time);
int gf_bdf_ptrs(intptr_t ts, intptr_t *p, int set);
int gf_bdf_vec(intptr_t ts, int j, intptr_t v, int into_ts);
int gf_theta_vec(intptr_t ts, int which, intptr_t v, int into_ts);
"""

SOURCE = r"""
#include <petsc/private/tsimpl.h>

/* the leading fields of TSBDF's private context (src/ts/impls/bdf/bdf.c) */
typedef struct {
  PetscInt  k, n;
  PetscReal time[8];
  Vec       work[8];
} gf_bdf_head;

/* the leading fields of TSTHETA's private context (src/ts/impls/implicit/theta/theta.c),
   up to the previous solution of its error estimate */
typedef struct {
  PetscReal    stage_time;
  Vec          stages[2];
  Vec          X0, X, Xdot;
  Vec          affine;
  PetscReal    theta, shift;
  PetscInt     order;
  PetscBool    endpoint, extrapolate;
  TSStepStatus status;
  Vec          cost0;
  PetscReal    ptime0, time_step0;
  PetscInt     num_tlm;
  Vec         *v1, *v2, *v3;
  Mat          m1[2];
  Mat          m2;
  Vec          v4;
  Mat          m3, m4, m5;
  Vec         *v5, *v6, *v7, *v8;
  Vec          vec_sol_prev;
} gf_theta_head;

int gf_ts_get(intptr_t p, double *r, long long *i)
{
  TS ts = (TS)p;
  r[0] = ts->ptime; r[1] = ts->time_step; r[2] = ts->ptime_prev;
  r[3] = ts->ptime_prev_rollback;
  i[0] = ts->steps; i[1] = ts->snes_its; i[2] = ts->ksp_its; i[3] = ts->reject;
  i[4] = ts->num_snes_failures; i[5] = ts->steprestart; i[6] = ts->steprollback;
  i[7] = ts->adapt ? ts->adapt->timestepjustdecreased : 0;
  return 0;
}

int gf_ts_set(intptr_t p, const double *r, const long long *i)
{
  TS ts = (TS)p;
  ts->ptime = r[0]; ts->time_step = r[1]; ts->ptime_prev = r[2];
  ts->ptime_prev_rollback = r[3];
  ts->steps = (PetscInt)i[0]; ts->snes_its = (PetscInt)i[1]; ts->ksp_its = (PetscInt)i[2];
  ts->reject = (PetscInt)i[3]; ts->num_snes_failures = (PetscInt)i[4];
  ts->steprestart = i[5] ? PETSC_TRUE : PETSC_FALSE;
  ts->steprollback = i[6] ? PETSC_TRUE : PETSC_FALSE;
  if (ts->adapt) ts->adapt->timestepjustdecreased = (PetscInt)i[7];
  ts->reason = TS_CONVERGED_ITERATING;
  return 0;
}

int gf_bdf_get(intptr_t p, long long *kn, double *time)
{
  gf_bdf_head *b = (gf_bdf_head *)((TS)p)->data;
  kn[0] = b->k; kn[1] = b->n;
  for (int j = 0; j < 8; j++) time[j] = b->time[j];
  return 0;
}

int gf_bdf_set(intptr_t p, const long long *kn, const double *time)
{
  gf_bdf_head *b = (gf_bdf_head *)((TS)p)->data;
  b->k = (PetscInt)kn[0]; b->n = (PetscInt)kn[1];
  for (int j = 0; j < 8; j++) b->time[j] = time[j];
  return 0;
}

/* the order of the history vectors (TSBDF rotates the pointers at every step) */
int gf_bdf_ptrs(intptr_t p, intptr_t *v, int set)
{
  gf_bdf_head *b = (gf_bdf_head *)((TS)p)->data;
  for (int j = 0; j < 8; j++) {
    if (set) b->work[j] = (Vec)v[j];
    else v[j] = (intptr_t)b->work[j];
  }
  return 0;
}

static int copy(Vec from, Vec to)
{
  if (!from || !to) return 1;
  return VecCopy(from, to) ? 2 : 0;
}

int gf_bdf_vec(intptr_t p, int j, intptr_t v, int into_ts)
{
  gf_bdf_head *b = (gf_bdf_head *)((TS)p)->data;
  if (j < 0 || j > 7) return 3;
  return into_ts ? copy((Vec)v, b->work[j]) : copy(b->work[j], (Vec)v);
}

/* which = 0: X0 (the solution at the start of the last step), 1: the one before it */
int gf_theta_vec(intptr_t p, int which, intptr_t v, int into_ts)
{
  gf_theta_head *t = (gf_theta_head *)((TS)p)->data;
  Vec w = which ? t->vec_sol_prev : t->X0;
  return into_ts ? copy((Vec)v, w) : copy(w, (Vec)v);
}
"""


def _petsc_version() -> tuple[int, int, int]:
    from petsc4py import PETSc
    return tuple(PETSc.Sys.getVersion())


def _build_dirs():
    import petsc4py
    cfg = petsc4py.get_config()
    pdir = Path(cfg["PETSC_DIR"]) / cfg.get("PETSC_ARCH", "")
    inc = [str(pdir / "include")]
    try:
        import subprocess
        out = subprocess.run(["mpicc", "-showme:compile"], capture_output=True, text=True,
                             timeout=30).stdout
        inc += [a[2:] for a in out.split() if a.startswith("-I")]
    except (OSError, subprocess.SubprocessError):
        pass
    return inc, [str(pdir / "lib")]


_MODULE = []


def shim():
    """The compiled shim's ``lib`` (built on first use; InputError with one line if it cannot
    be: no C compiler, no PETSc headers, a PETSc version whose layouts were not checked)."""
    if _MODULE:
        return _MODULE[0]
    ver = _petsc_version()
    if ver[:2] not in LAYOUTS:
        raise InputError(f"checkpoints are not available with PETSc {'.'.join(map(str, ver))}: "
                         "the TS history layouts were checked for PETSc 3.18-3.22 only "
                         "(run/solvers/tsshim.py); set output.checkpoint = false to run "
                         "without them")
    from run.process import jitcache
    tag = hashlib.sha256((CDEF + SOURCE + repr(ver)).encode()).hexdigest()[:12]
    name = f"_gf_tsshim_{tag}"
    folder = jitcache.cache_dir().parent / f"tsshim-petsc{'.'.join(map(str, ver))}"
    mod = _find(folder, name)
    if mod is None:
        folder.mkdir(parents=True, exist_ok=True)
        import fcntl
        with open(folder / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            mod = _find(folder, name) or _compile(folder, name)
    _MODULE.append(mod.lib)
    return mod.lib


def _find(folder: Path, name: str):
    for f in folder.glob(f"{name}.*.so") if folder.is_dir() else []:
        spec = importlib.util.spec_from_file_location(name, f)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    return None


def _compile(folder: Path, name: str):
    try:
        import cffi
    except ImportError:
        raise InputError("checkpoints need python3-cffi (apt install python3-cffi), or set "
                         "output.checkpoint = false to run without them") from None
    inc, libdirs = _build_dirs()
    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    ffi.set_source(name, SOURCE, include_dirs=inc, library_dirs=libdirs,
                   runtime_library_dirs=libdirs, libraries=["petsc_real"])
    tmp = folder / f".build-{os.getpid()}"
    try:
        import contextlib
        import io
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            ffi.compile(tmpdir=str(tmp), verbose=False)
    except Exception as e:  # noqa: BLE001 - the compiler's failure, in one line
        raise InputError(f"cannot compile the checkpoint shim (run/solvers/tsshim.py) in "
                         f"{tmp}: {type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''}"
                         "; install a C compiler and PETSc's headers (gcc, petsc-dev), or set "
                         "output.checkpoint = false to run without checkpoints") from None
    for f in tmp.glob(f"{name}.*.so"):
        os.replace(f, folder / f.name)
    import shutil
    shutil.rmtree(tmp, ignore_errors=True)
    mod = _find(folder, name)
    if mod is None:
        raise InputError(f"the checkpoint shim compiled in {tmp} but could not be loaded")
    return mod
