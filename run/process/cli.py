"""What every entry point (``python3 -m run``, ``run.batch``, ``run.bench``, ``run.compare``)
does around its work: one line per outcome, exit codes, and no traceback for the user.

    0    completed
    1    an internal error (a bug in gaugeflow): one line, the traceback in crash.log in the
         output folder (or a temporary file if there is none yet), the path printed
    2    bad input (scene, sweep, --set, --out, PETSc options): one line naming the key
    3    the run stopped early (numerics, a full disk, a lost output folder); everything
         computed so far is kept and the reason is in summary.json
    128+n  stopped by signal n (130 SIGINT, 143 SIGTERM, 129 HUP), results kept as for 3

Under MPI only rank 0 prints; an internal error on any rank aborts all of them.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import traceback
import warnings
from pathlib import Path

from run.process.errors import GaugeflowError, InputError
from run.process import signals


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose errors are one gaugeflow line (exit 2), not a usage block."""

    def error(self, message):
        raise InputError(f"{message} (see {self.prog} --help)")


class Context:
    """What the guard needs to know about the command: where a crash log may go."""

    def __init__(self):
        self.out: Path | None = None
        self.comm = None


def _env_rank() -> int:
    """This process's rank as the MPI launcher tells it (before MPI is initialised: bad input
    is reported before PETSc and MPI start)."""
    for k in ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "MV2_COMM_WORLD_RANK"):
        v = os.environ.get(k)
        if v is not None and v.isdigit():
            return int(v)
    return 0


def _rank(ctx) -> int:
    return ctx.comm.rank if ctx.comm is not None else _env_rank()


def say(ctx, line: str):
    if _rank(ctx) != 0:
        return
    try:
        sys.stderr.write(line.rstrip("\n") + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def crash_log(ctx, exc: BaseException) -> str:
    """Write the traceback where the user's results are (or a temporary file); its path."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    rank = _rank(ctx)
    name = "crash.log" if rank == 0 else f"crash.rank{rank}.log"
    places = []
    if ctx.out is not None and Path(ctx.out).is_dir():
        places.append(Path(ctx.out) / name)
    places.append(Path(tempfile.gettempdir()) / f"gaugeflow-{os.getpid()}-{name}")
    for p in places:
        try:
            p.write_text(text)
            return str(p)
        except OSError:
            continue
    return "(nowhere: no writable place)"


def _where(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in tb if "/run/" in f.filename or "/forms/" in f.filename
            or "/gauges/" in f.filename]
    f = (ours or tb or [None])[-1]
    return f"{Path(f.filename).name}:{f.lineno}" if f else "?"


def _let_rank0_speak(ctx, timeout: float = 5.0):
    """Before a non-zero exit under MPI: the launcher ends the whole job as soon as one rank
    exits with an error, so a rank that is not 0 waits (a non-blocking barrier, at most
    ``timeout`` s: the other ranks may be elsewhere) until rank 0 has printed its line. Seen
    with Open MPI 5: rank 1 exited with 2 first and rank 0's message was lost."""
    import time as _time
    if ctx.comm is None:
        if _env_rank() != 0:
            _time.sleep(1.0)   # before MPI started: no communicator to wait on
        return
    if ctx.comm.size == 1:
        return
    try:
        req = ctx.comm.Ibarrier()
        end = _time.monotonic() + timeout
        while not req.Test() and _time.monotonic() < end:
            _time.sleep(0.01)
    except Exception:   # noqa: BLE001 - best effort on the way out
        pass


def _abort_others(ctx, code: int):
    """Under MPI, make sure no rank is left waiting in a collective."""
    if ctx.comm is not None and ctx.comm.size > 1:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            ctx.comm.Abort(code)


def guarded(body, prog: str = "gaugeflow", script: bool = False) -> int:
    """Run ``body(ctx)`` and turn every outcome into an exit code and at most one line.

    ``script``: the process ends after this, so a late signal (after the final writes) must
    still find gaugeflow's handler (which only records it); called in-process (the tests),
    the previous handlers are put back."""
    ctx = Context()
    warnings.filterwarnings("ignore", category=RuntimeWarning)  # numerics are checked in words
    try:
        return _guarded(body, prog, ctx)
    finally:
        if signals.installed() and not script:
            signals.uninstall()


def _guarded(body, prog, ctx) -> int:
    try:
        code = body(ctx)
        return 0 if code is None else int(code)
    except GaugeflowError as e:
        stopped = e.exit_code != 2 and e.exit_code != 1
        say(ctx, f"{prog}: {'stopped' if stopped else 'error'}: {e}"
             + (f" (results in {ctx.out}/)" if stopped and ctx.out is not None else ""))
        code = e.exit_code
        if not getattr(e, "collective_safe", True) and ctx.comm is not None \
                and ctx.comm.size > 1:
            # stopped during set-up: another rank may be inside a collective; do not wait
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        if code != 0:
            _let_rank0_speak(ctx)
        return code
    except signals.Interrupted as e:
        say(ctx, f"{prog}: stopped by {signals.name(e.signum)} before the run started")
        _let_rank0_speak(ctx, timeout=1.0)
        return signals.exit_code(e.signum)
    except KeyboardInterrupt:
        say(ctx, f"{prog}: interrupted before the run started")
        return signals.exit_code(2)
    except BrokenPipeError:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return 1
    except MemoryError:
        say(ctx, f"{prog}: error: out of memory; use a smaller scene (fewer cells, lower "
             "degree) or raise the memory available to the job")
        _abort_others(ctx, 1)
        return 1
    except Exception as e:
        path = crash_log(ctx, e)
        say(ctx, f"{prog}: internal error: {type(e).__name__}: "
             f"{str(e).splitlines()[0][:200] if str(e) else ''} (at {_where(e)}); this is a "
             f"bug in gaugeflow, not in your input; the traceback is in {path}; please "
             "report it with that file")
        _abort_others(ctx, 1)
        return 1


_stdout_ok = [True]


def quiet_print(*a, **k):
    """print that survives a closed stdout (``... | head``): further output is dropped."""
    if not _stdout_ok[0]:
        return
    try:
        print(*a, **k)
    except (BrokenPipeError, OSError, ValueError):
        _stdout_ok[0] = False


def exit_after(code: int, teardown: bool = False):
    """sys.exit for the entry points: everything is written, so signals that arrive from now
    on are ignored (Python resets the handlers it installed to the defaults while it shuts
    down -- but not ignored ones --, and a late Ctrl-C would then kill the process and
    replace the exit code); and no 'Exception ignored ... BrokenPipeError' at shutdown.

    Unless ``teardown`` (the public API's main, whose caller's code may go on), the process
    then runs its exit handlers (PETSc's and MPI's finalization, logging, temporary files) and
    leaves without the interpreter's own teardown, which frees every module and C++ object
    one by one: ~0.05-0.09 s of a flat run, against 0.6 s in all. Every file of ours is
    closed by then; a thread still running (none of ours) gets the normal shutdown."""
    import signal as _signal
    for s in signals.HANDLED:
        try:
            _signal.signal(s, _signal.SIG_IGN)
        except (OSError, ValueError):
            pass
    try:
        sys.stdout.flush()
    except (BrokenPipeError, OSError, ValueError):
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
    import threading
    if teardown or threading.active_count() > 1:
        sys.exit(code)
    import atexit
    atexit._run_exitfuncs()
    _finalize_petsc_and_mpi()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)       # C stdio (PETSc's -log_view, ...)
    except (OSError, AttributeError):
        pass
    os._exit(int(code or 0))


def _finalize_petsc_and_mpi():
    """What petsc4py's and mpi4py's C-level exit hooks do at the end of the interpreter's
    teardown: PetscFinalize (which prints -log_view, -options_left, ...), then MPI_Finalize
    (a rank that exits without it makes mpirun report an error)."""
    petsc = sys.modules.get("petsc4py.PETSc")
    if petsc is not None and not petsc.Sys.isFinalized():
        petsc._pre_finalize()
        petsc._finalize()
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None and sys.modules["mpi4py"].rc.finalize is not False \
            and mpi.Is_initialized() and not mpi.Is_finalized():
        mpi.Finalize()
